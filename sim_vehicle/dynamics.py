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
    rx, rz = state.r_m.tolist()
    vx, vz = state.v_m_s.tolist()
    m = float(state.mass_kg)
    # eq. (1) written out per RK4 stage on plain floats (several times faster than numpy for a
    # 5-element state): r' = v, v' = F/m + g + d, m' = -||F||/c. The disturbance is evaluated
    # once per distinct stage time (the mid-point stages share one, and a sub-step's end is
    # the next one's start).
    model = disturbance.model
    amp, omega = model.amplitude_m_s2, model.frequency_rad_s
    nx, nz = disturbance.noise_m_s2.tolist()
    t = state.t_s
    half = 0.5 * h
    w = h / 6.0
    wave0 = amp * math.sin(omega * t)
    for i in range(mission.substeps):
        fx, fz = rows[i] if m > dry else (0.0, 0.0)
        mdot = -math.hypot(fx, fz) / c
        wave1 = amp * math.sin(omega * (t + half))
        wave2 = amp * math.sin(omega * (t + h))
        dx0, dz0 = wave0 + nx, wave0 + nz
        dx1, dz1 = wave1 + nx, wave1 + nz
        dx2, dz2 = wave2 + nx, wave2 + nz
        # k1 at s
        a1, b1 = fx / m + dx0, fz / m - g + dz0
        # k2 at s + h/2 k1
        vx2, vz2, m2 = vx + half * a1, vz + half * b1, m + half * mdot
        a2, b2 = fx / m2 + dx1, fz / m2 - g + dz1
        # k3 at s + h/2 k2
        vx3, vz3, m3 = vx + half * a2, vz + half * b2, m + half * mdot
        a3, b3 = fx / m3 + dx1, fz / m3 - g + dz1
        # k4 at s + h k3
        vx4, vz4, m4 = vx + h * a3, vz + h * b3, m + h * mdot
        a4, b4 = fx / m4 + dx2, fz / m4 - g + dz2
        rx = rx + w * (vx + 2.0 * vx2 + 2.0 * vx3 + vx4)
        rz = rz + w * (vz + 2.0 * vz2 + 2.0 * vz3 + vz4)
        vx = vx + w * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        vz = vz + w * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        m = max(m + w * (mdot + 2.0 * mdot + 2.0 * mdot + mdot), dry)
        t += h
        wave0 = wave2  # sin(omega t) at the new t
    r = np.array((rx, rz))
    v = np.array((vx, vz))
    return TruthState(t_s=state.t_s + mission.dt_s, r_m=r, v_m_s=v, mass_kg=m)
