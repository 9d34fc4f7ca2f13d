"""Disturbance estimate from what the flight computer has: successive velocities and own commands.

Between two samples, v_k - v_{k-1} = dt (F_{k-1}/m + g + d), so
d_hat = (v_k - v_{k-1})/dt - F_{k-1}/m_mean - g. It is the mean disturbance over the last sample
when the vehicle flew the command F_{k-1}. Over a real link it sometimes did not: a setpoint that
arrives late leaves part of the sample flown with the previous one, and the difference shows up
as an apparent disturbance of dF/m, over 10 m/s^2 where the command turns at the cone's edge.
Fed to the glide-slope filter, such an estimate relaxes the barrier just when it binds. Each
component is therefore clipped to +-``DISTURBANCE_BOUND_M_S2``.
"""

from __future__ import annotations

import numpy as np

from service.guidance.problem import Array, GuidanceProblem, Observation, clip_symmetric

DISTURBANCE_BOUND_M_S2 = 2.0
"""The largest disturbance the estimate reports, per axis [m/s^2]: over twice the largest
estimated in lockstep flights of the paper's scenario (0.91 m/s^2 over the 60 ICs, seeds 0 and
1: a 0.5 m/s^2 wave plus N(0, 0.1) noise), which the clip therefore never touches, and above
the campaign's widest dispersion (a 0.75 m/s^2 wave, sigma 0.15)."""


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
    dx = (vx - vx_prev) / dt - fx / mass
    dz = (vz - vz_prev) / dt - fz / mass + problem.gravity_m_s2
    bound = DISTURBANCE_BOUND_M_S2
    return clip_symmetric(dx, bound), clip_symmetric(dz, bound)  # NaN stays NaN


def estimate_disturbance(
    previous: Observation | None,
    current: Observation,
    last_force_n: Array,
    problem: GuidanceProblem,
) -> Array:
    """Return d_hat in m/s^2; zero until two samples with a positive time step are available."""
    return np.array(disturbance_components(previous, current, last_force_n, problem))
