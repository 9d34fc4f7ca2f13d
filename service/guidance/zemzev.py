"""Energy-optimal ZEM/ZEV feedback guidance: a = 6 ZEM/T^2 - 2 ZEV/T, clipped to the box."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from service.guidance.problem import (
    Array,
    GuidanceProblem,
    Observation,
    StepInfo,
    time_to_go_s,
)


def zero_effort_errors(
    observation: Observation, problem: GuidanceProblem, t_go_s: float
) -> tuple[Array, Array]:
    """ZEM = r* - (r + v T + g T^2/2) and ZEV = v* - (v + g T), with v* = 0."""
    g = problem.gravity_vector_m_s2
    r, v = observation.r_m, observation.v_m_s
    zem = problem.target_m - (r + v * t_go_s + 0.5 * g * t_go_s**2)
    zev = -(v + g * t_go_s)
    return zem, zev


def zero_effort_components(
    observation: Observation, problem: GuidanceProblem, t_go_s: float
) -> tuple[float, float, float, float]:
    """``zero_effort_errors`` as plain floats (ZEM_x, ZEM_z, ZEV_x, ZEV_z), for the per-step
    laws: same formulas with g = (0, -g0) written out."""
    rx, rz = observation.r_m.tolist()
    vx, vz = observation.v_m_s.tolist()
    gz = -problem.gravity_m_s2
    T = t_go_s
    return (
        problem.target_x_m - (rx + vx * T),
        problem.zf_m - (rz + vz * T + 0.5 * gz * T**2),
        -vx,
        -(vz + gz * T),
    )


@dataclass(frozen=True)
class ZemZevState:
    pass


@dataclass(frozen=True)
class ZemZev:
    """ZEM/ZEV with gravity folded into ZEM and ZEV, so ``a`` is the thrust acceleration."""

    name: ClassVar[str] = "zemzev"
    t_go_floor_s: float = 0.05

    def reset(self, problem: GuidanceProblem, observation: Observation) -> ZemZevState:
        return ZemZevState()

    def step(
        self, state: ZemZevState, observation: Observation, problem: GuidanceProblem
    ) -> tuple[ZemZevState, Array, StepInfo]:
        t_go = time_to_go_s(problem, observation.t_s, self.t_go_floor_s)
        zem, zev = zero_effort_errors(observation, problem, t_go)
        accel = 6.0 * zem / t_go**2 - 2.0 * zev / t_go
        fmax = problem.thrust_max_n
        force = np.clip(observation.mass_kg * accel, -fmax, fmax)
        return state, force, StepInfo()
