"""Truth dynamics of the lander, eq. (1), with the mass-flow sign corrected.

State s = [rx, rz, vx, vz, m] in the paper's 2-D frame (x downrange, z up, SI units).
The paper prints m_dot = +||F||/c; propellant is consumed, so m_dot = -||F||/c.
Thrust is held over each control sample and integrated with fixed-step RK4.
"""

from __future__ import annotations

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
    s: Array, t_s: float, force_n: Array, c_m_s: float, g_m_s2: float, d: DisturbanceSample
) -> Array:
    """Right-hand side of eq. (1): r' = v, v' = F/m + g + d, m' = -||F||/c."""
    m = s[4]
    accel = force_n / m + np.array([0.0, -g_m_s2]) + d.at(t_s)
    return np.array([s[2], s[3], accel[0], accel[1], -np.hypot(force_n[0], force_n[1]) / c_m_s])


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
    h = mission.dt_s / mission.substeps
    c = vehicle.exhaust_velocity_m_s
    g = mission.gravity_m_s2
    dry = vehicle.dry_mass_kg
    s = state.as_vector()
    t = state.t_s
    for i in range(mission.substeps):
        f = forces[i] if s[4] > dry else np.zeros(2)
        k1 = _derivative(s, t, f, c, g, disturbance)
        k2 = _derivative(s + 0.5 * h * k1, t + 0.5 * h, f, c, g, disturbance)
        k3 = _derivative(s + 0.5 * h * k2, t + 0.5 * h, f, c, g, disturbance)
        k4 = _derivative(s + h * k3, t + h, f, c, g, disturbance)
        s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        s[4] = max(s[4], dry)
        t += h
    return TruthState(t_s=state.t_s + mission.dt_s, r_m=s[0:2], v_m_s=s[2:4], mass_kg=float(s[4]))
