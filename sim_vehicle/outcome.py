"""Scoring a descent: touchdown, crash, glide-slope margin and the ``landed`` verdict.

``landed`` holds when all of these hold:
  * the lander never goes below zf - 0.1 m before tf;
  * at tf, ||r - r*|| <= 1 m and ||v|| <= 1 m/s;
  * the glide-slope margin tan(theta)(rz - zf) - |rx - x*| >= -0.5 m at every sample;
  * every commanded thrust lies inside the box (eqs. 6, 7).
``precise`` is the first two conditions alone (a precision landing, cone and box aside).
``crashed`` means ground contact (rz <= 0) at any sample. A thrust axis counts as saturated
in a sample when its command is within 1 % of its limit.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from sim_vehicle.scenario import Mission, Vehicle

Array = NDArray[np.float64]

FLOOR_TOLERANCE_M = 0.1
MISS_TOLERANCE_M = 1.0
SPEED_TOLERANCE_M_S = 1.0
CONE_TOLERANCE_M = 0.5
SATURATION_FRACTION = 0.99
BOX_TOLERANCE = 1e-6
"""Relative: commands reach the vehicle as float32 (MAVLink), whose rounding can put a command
saturated at a limit up to 6e-8 (half an ulp) above it."""


@dataclass(frozen=True)
class Trajectory:
    """Sampled descent: states at t[k] (k = 0..n) and the command applied over [t[k], t[k+1])."""

    t_s: Array
    r_m: Array
    v_m_s: Array
    mass_kg: Array
    force_n: Array
    weights: Array | None = None


@dataclass(frozen=True)
class Outcome:
    landed: bool
    precise: bool
    crashed: bool
    below_floor: bool
    miss_m: float
    touchdown_speed_m_s: float
    vx_f_m_s: float
    vz_f_m_s: float
    fuel_kg: float
    min_glide_slope_margin_m: float
    cone_violated: bool
    max_abs_fx_n: float
    max_abs_fz_n: float
    box_violated: bool
    fx_saturated_s: float
    fz_saturated_s: float
    t_end_s: float

    def as_dict(self) -> dict[str, float | bool]:
        return asdict(self)


def glide_slope_margins_m(r_m: Array, mission: Mission) -> Array:
    """tan(theta)(rz - zf) - |rx - x*| for each row of ``r_m``."""
    return np.tan(mission.glide_slope_rad) * (r_m[:, 1] - mission.zf_m) - np.abs(
        r_m[:, 0] - mission.target_x_m
    )


def evaluate(trajectory: Trajectory, vehicle: Vehicle, mission: Mission) -> Outcome:
    """Score a trajectory against the ``landed`` definition above."""
    tr = trajectory
    target = np.array([mission.target_x_m, mission.zf_m])
    r_f, v_f = tr.r_m[-1], tr.v_m_s[-1]
    before_tf = tr.t_s < mission.tf_s - 1e-9
    below_floor = bool(np.any(tr.r_m[before_tf, 1] < mission.zf_m - FLOOR_TOLERANCE_M))
    crashed = bool(np.any(tr.r_m[:, 1] <= 0.0))
    reached_tf = tr.t_s[-1] >= mission.tf_s - 1e-9
    miss = float(np.linalg.norm(r_f - target))
    speed = float(np.linalg.norm(v_f))
    margins = glide_slope_margins_m(tr.r_m, mission)
    min_margin = float(margins.min())
    limits = np.array([vehicle.fx_max_n, vehicle.fz_max_n])
    peak = np.abs(tr.force_n).max(axis=0) if len(tr.force_n) else np.zeros(2)
    box_violated = bool(np.any(peak > limits * (1.0 + BOX_TOLERANCE)))
    saturated = np.abs(tr.force_n) >= SATURATION_FRACTION * limits
    dt = np.diff(tr.t_s)
    sat_s = (saturated * dt[: len(saturated), None]).sum(axis=0)
    cone_violated = min_margin < -CONE_TOLERANCE_M
    precise = (
        reached_tf
        and not below_floor
        and not crashed
        and miss <= MISS_TOLERANCE_M
        and speed <= SPEED_TOLERANCE_M_S
    )
    landed = precise and not cone_violated and not box_violated
    return Outcome(
        landed=bool(landed),
        precise=bool(precise),
        crashed=crashed,
        below_floor=below_floor,
        miss_m=miss,
        touchdown_speed_m_s=speed,
        vx_f_m_s=float(v_f[0]),
        vz_f_m_s=float(v_f[1]),
        fuel_kg=float(tr.mass_kg[0] - tr.mass_kg[-1]),
        min_glide_slope_margin_m=min_margin,
        cone_violated=cone_violated,
        max_abs_fx_n=float(peak[0]),
        max_abs_fz_n=float(peak[1]),
        box_violated=box_violated,
        fx_saturated_s=float(sat_s[0]),
        fz_saturated_s=float(sat_s[1]),
        t_end_s=float(tr.t_s[-1]),
    )
