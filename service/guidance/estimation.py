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

from service.guidance.batch import ObservationBatch, ProblemBatch
from service.guidance.exact import clip_symmetric
from service.guidance.problem import Array, GuidanceProblem, Mask, Observation

DISTURBANCE_BOUND_M_S2 = 2.0
"""The largest disturbance the estimate reports, per axis [m/s^2]: over twice the largest
estimated in lockstep flights of the paper's scenario (0.91 m/s^2 over the 60 ICs, seeds 0 and
1: a 0.5 m/s^2 wave plus N(0, 0.1) noise), which the clip therefore never touches, and above
the campaign's widest dispersion (a 0.75 m/s^2 wave, sigma 0.15)."""


def estimate_disturbance_many(
    previous: ObservationBatch,
    has_previous: Mask,
    current: ObservationBatch,
    last_force_n: Array,
    problems: ProblemBatch,
) -> Array:
    """d_hat (N, 2) in m/s^2; zero for a vehicle without a previous sample (``has_previous``
    False) or whose time step is not positive."""
    with np.errstate(all="ignore"):
        dt = current.t_s - previous.t_s
        mass = 0.5 * (current.mass_kg + previous.mass_kg)
        v, v_before, force = (
            np.ascontiguousarray(a.T) for a in (current.v_m_s, previous.v_m_s, last_force_n)
        )
        d = (v - v_before) / dt - force / mass  # axis first: the loops run along the vehicles
        d[1] += problems.gravity_m_s2  # g = (0, -g0): subtracting it adds g0 vertically
    bound = DISTURBANCE_BOUND_M_S2
    use = has_previous & ~(current.t_s <= previous.t_s)  # a NaN time step gives NaN
    return np.ascontiguousarray(np.where(use, clip_symmetric(d, bound), 0.0).T)


_HALF = np.array(0.5)


def disturbance_unchecked(
    previous: ObservationBatch,
    has_previous: Mask,
    current: ObservationBatch,
    last_force_n: Array,
    gravity_m_s2: Array,
) -> tuple[Array, Array]:
    """(:func:`estimate_disturbance_many`, the time step (N,)) for a caller that has
    floating-point errors ignored already."""
    n = len(current)
    dt = current.t_s - previous.t_s
    mass = _HALF * (current.mass_kg + previous.mass_kg)
    d_hat = np.empty((n, 2))
    d = d_hat.T  # axis first: the loops run along the vehicles
    np.subtract(current.v_m_s.T, previous.v_m_s.T, out=d)
    d /= dt
    d -= last_force_n.T / mass
    d[1] += gravity_m_s2  # g = (0, -g0): subtracting it adds g0 vertically
    # clipped to +-bound (np.maximum / np.minimum: the bound is not a zero; NaN stays)
    np.maximum(d, -DISTURBANCE_BOUND_M_S2, out=d)
    np.minimum(d, DISTURBANCE_BOUND_M_S2, out=d)
    use = has_previous & ~(current.t_s <= previous.t_s)  # a NaN time step gives NaN
    if np.count_nonzero(use) < n:
        d[...] = np.where(use, d, 0.0)
    return d_hat, dt


def estimate_disturbance(
    previous: Observation | None,
    current: Observation,
    last_force_n: Array,
    problem: GuidanceProblem,
) -> Array:
    """:func:`estimate_disturbance_many` for one vehicle: d_hat (2,)."""
    before = ObservationBatch.of([current if previous is None else previous])
    return estimate_disturbance_many(
        before,
        np.array([previous is not None]),
        ObservationBatch.of([current]),
        np.asarray(last_force_n, dtype=float).reshape(1, 2),
        ProblemBatch.of([problem]),
    )[0]
