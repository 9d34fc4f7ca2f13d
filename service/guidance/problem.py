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
Mask = NDArray[np.bool_]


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


def time_to_go_s(problem: Any, t_s: Any, floor_s: float) -> Any:
    """t_go = tf - t, floored so the time-to-go features stay finite at touchdown: Python's
    ``max`` per element (a ``GuidanceProblem`` and a float, or the batches' arrays)."""
    t_go = problem.tf_s - t_s
    if isinstance(t_go, np.ndarray) and floor_s != 0.0 and floor_s == floor_s:
        # np.maximum is that comparison for a floor that is not a zero (whose sign is where
        # the two differ) and not NaN; a NaN t_go stays NaN either way
        return np.maximum(t_go, floor_s)
    return np.where(floor_s > t_go, floor_s, t_go)
