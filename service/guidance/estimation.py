"""Disturbance estimate from what the flight computer has: successive velocities and own commands.

Between two samples, v_k - v_{k-1} = dt (F_{k-1}/m + g + d), so
d_hat = (v_k - v_{k-1})/dt - F_{k-1}/m_mean - g. It is the mean disturbance over the last sample.
"""

from __future__ import annotations

import numpy as np

from service.guidance.problem import Array, GuidanceProblem, Observation


def estimate_disturbance(
    previous: Observation | None,
    current: Observation,
    last_force_n: Array,
    problem: GuidanceProblem,
) -> Array:
    """Return d_hat in m/s^2; zero until two samples with a positive time step are available."""
    if previous is None or current.t_s <= previous.t_s:
        return np.zeros(2)
    dt = current.t_s - previous.t_s
    mass = 0.5 * (current.mass_kg + previous.mass_kg)
    accel = (current.v_m_s - previous.v_m_s) / dt
    return np.asarray(accel - last_force_n / mass - problem.gravity_vector_m_s2, dtype=float)
