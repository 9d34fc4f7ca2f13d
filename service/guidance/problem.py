"""What a guidance law knows: the vehicle's announced limits and mission, and each measured state.

Laws see only what a flight computer has: the measured position, velocity and mass, the known
gravity, the announced limits and their own past commands. The true disturbance is not an input.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class GuidanceProblem:
    """Announced vehicle limits and mission (eqs. 1, 4-7): the law's parameters."""

    fx_max_n: float
    fz_max_n: float
    exhaust_velocity_m_s: float
    dry_mass_kg: float
    gravity_m_s2: float
    tf_s: float
    zf_m: float
    glide_slope_rad: float
    target_x_m: float = 0.0

    @property
    def thrust_max_n(self) -> Array:
        return np.array([self.fx_max_n, self.fz_max_n])

    @property
    def target_m(self) -> Array:
        """r* = [target_x, zf] (Sec. 2.1)."""
        return np.array([self.target_x_m, self.zf_m])

    @property
    def gravity_vector_m_s2(self) -> Array:
        return np.array([0.0, -self.gravity_m_s2])

    @property
    def tan_glide_slope(self) -> float:
        return math.tan(self.glide_slope_rad)


@dataclass(frozen=True)
class Observation:
    """One measured state, stamped with the vehicle's sim time."""

    t_s: float
    r_m: Array
    v_m_s: Array
    mass_kg: float


@dataclass(frozen=True)
class StepInfo:
    """Diagnostics a law returns with each command; no I/O happens in the law itself."""

    weights: Array | None = None
    residual: float | None = None
    disturbance_estimate_m_s2: Array | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def time_to_go_s(problem: GuidanceProblem, t_s: float, floor_s: float) -> float:
    """t_go = tf - t, floored so the time-to-go features stay finite at touchdown."""
    return max(problem.tf_s - t_s, floor_s)


def clip_symmetric(value: float, limit: float) -> float:
    """np.clip(value, -limit, limit) for one float (a NaN stays NaN)."""
    return -limit if value < -limit else (limit if value > limit else value)
