"""Truth dynamics of the lander, eq. (1), with the mass-flow sign corrected.

State s = [rx, rz, vx, vz, m] in the paper's 2-D frame (x downrange, z up, SI units).
The paper prints m_dot = +||F||/c; propellant is consumed, so m_dot = -||F||/c.
Thrust is held over each control sample and integrated with fixed-step RK4.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_vehicle.disturbance import DisturbanceSample
from sim_vehicle.scenario import Mission, Vehicle

Array = NDArray[np.float64]


@dataclass(frozen=True)
class TruthState:
    """Truth state of the lander at sim time ``t_s``."""

    t_s: float
    r_m: Array
    v_m_s: Array
    mass_kg: float

    def as_vector(self) -> Array:
        return np.array([*self.r_m, *self.v_m_s, self.mass_kg])


def clip_to_box(force_n: Array, vehicle: Vehicle) -> Array:
    """Apply the thrust box |Fx| <= Fx,max, |Fz| <= Fz,max (eqs. 6, 7)."""
    limits = np.array([vehicle.fx_max_n, vehicle.fz_max_n])
    return np.clip(force_n, -limits, limits)


def _derivative(
    s: tuple[float, ...],
    t_s: float,
    fx: float,
    fz: float,
    c_m_s: float,
    g_m_s2: float,
    d: DisturbanceSample,
) -> tuple[float, float, float, float, float]:
    """Right-hand side of eq. (1): r' = v, v' = F/m + g + d, m' = -||F||/c.

    Scalar arithmetic: for a 5-element state it is several times faster than numpy.
    """
    dx, dz = d.at_scalar(t_s)
    m = s[4]
    return (s[2], s[3], fx / m + dx, fz / m - g_m_s2 + dz, -math.hypot(fx, fz) / c_m_s)


def propagate(
    state: TruthState,
    force_n: Array,
    vehicle: Vehicle,
    mission: Mission,
    disturbance: DisturbanceSample,
) -> TruthState:
    """Advance one control sample of ``mission.dt_s`` with thrust held (zero-order hold).

    ``force_n`` is one [Fx, Fz] for the whole sample, or one row per RK4 sub-step when a new
    setpoint arrives part-way through the sample (realtime mode). The force is clipped to the
    box. The engine cuts off for any sub-step that starts with no propellant left, and the mass
    never drops below the dry mass.
    """
    forces = clip_to_box(np.asarray(force_n, dtype=float), vehicle)
    if forces.ndim == 1:
        forces = np.broadcast_to(forces, (mission.substeps, 2))
    rows = forces.tolist()
    h = mission.dt_s / mission.substeps
    c = vehicle.exhaust_velocity_m_s
    g = mission.gravity_m_s2
    dry = vehicle.dry_mass_kg
    s: tuple[float, ...] = (*state.r_m.tolist(), *state.v_m_s.tolist(), float(state.mass_kg))
    t = state.t_s
    for i in range(mission.substeps):
        fx, fz = rows[i] if s[4] > dry else (0.0, 0.0)
        k1 = _derivative(s, t, fx, fz, c, g, disturbance)
        k2 = _derivative(_axpy(s, 0.5 * h, k1), t + 0.5 * h, fx, fz, c, g, disturbance)
        k3 = _derivative(_axpy(s, 0.5 * h, k2), t + 0.5 * h, fx, fz, c, g, disturbance)
        k4 = _derivative(_axpy(s, h, k3), t + h, fx, fz, c, g, disturbance)
        w = h / 6.0
        s = tuple(
            si + w * (a + 2.0 * b + 2.0 * cc + e)
            for si, a, b, cc, e in zip(s, k1, k2, k3, k4, strict=True)
        )
        s = (*s[:4], max(s[4], dry))
        t += h
    r = np.array(s[0:2])
    v = np.array(s[2:4])
    return TruthState(t_s=state.t_s + mission.dt_s, r_m=r, v_m_s=v, mass_kg=s[4])


def _axpy(s: tuple[float, ...], a: float, k: tuple[float, ...]) -> tuple[float, ...]:
    return (s[0] + a * k[0], s[1] + a * k[1], s[2] + a * k[2], s[3] + a * k[3], s[4] + a * k[4])
