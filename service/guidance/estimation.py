"""Disturbance estimate from what the flight computer has: successive velocities and own commands.

Between two samples, v_k - v_{k-1} = dt (F_{k-1}/m + g + d), so
d_hat = (v_k - v_{k-1})/dt - F_{k-1}/m_mean - g. It is the mean disturbance over the last sample.
"""

from __future__ import annotations

import numpy as np

from service.guidance.problem import Array, GuidanceProblem, Observation


def disturbance_components(
    previous: Observation | None,
    current: Observation,
    last_force_n: Array,
    problem: GuidanceProblem,
) -> tuple[float, float]:
    """``estimate_disturbance`` as plain floats (d_x, d_z), for the per-step laws."""
    if previous is None or current.t_s <= previous.t_s:
        return 0.0, 0.0
    dt = current.t_s - previous.t_s
    mass = 0.5 * (current.mass_kg + previous.mass_kg)
    vx, vz = current.v_m_s.tolist()
    vx_prev, vz_prev = previous.v_m_s.tolist()
    fx, fz = last_force_n.tolist()
    # g = (0, -g0): subtracting it adds g0 on the vertical axis
    return (
        (vx - vx_prev) / dt - fx / mass,
        (vz - vz_prev) / dt - fz / mass + problem.gravity_m_s2,
    )


def estimate_disturbance(
    previous: Observation | None,
    current: Observation,
    last_force_n: Array,
    problem: GuidanceProblem,
) -> Array:
    """Return d_hat in m/s^2; zero until two samples with a positive time step are available."""
    return np.array(disturbance_components(previous, current, last_force_n, problem))
