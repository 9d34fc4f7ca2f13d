"""Energy-optimal ZEM/ZEV feedback guidance: a = 6 ZEM/T^2 - 2 ZEV/T, clipped to the box."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from service.guidance.batch import ObservationBatch, ProblemBatch, StepInfoBatch
from service.guidance.exact import pow_
from service.guidance.law import OneVehicle
from service.guidance.problem import Array, time_to_go_s


def zero_effort_errors(observation: Any, problem: Any, t_go_s: Any) -> tuple[Array, Array]:
    """ZEM = r* - (r + v T + g T^2/2) and ZEV = v* - (v + g T), with v* = 0: (2,) for one
    vehicle (``Observation``, ``GuidanceProblem``, a float), (N, 2) for the batches."""
    g = problem.gravity_vector_m_s2
    r, v = observation.r_m, observation.v_m_s
    T = np.asarray(t_go_s, dtype=float)[..., None]
    zem = problem.target_m - (r + v * T + 0.5 * g * pow_(T, 2))
    zev = -(v + g * T)
    return zem, zev


@dataclass(frozen=True)
class ZemZevState:
    """ZEM/ZEV keeps no state."""


@dataclass(frozen=True)
class ZemZev(OneVehicle):
    """ZEM/ZEV with gravity folded into ZEM and ZEV, so ``a`` is the thrust acceleration."""

    name: ClassVar[str] = "zemzev"
    commands_in_box: ClassVar[bool] = True
    """The command is clipped to the box."""
    t_go_floor_s: float = 0.05

    def reset_many(self, problems: ProblemBatch, observations: ObservationBatch) -> ZemZevState:
        return ZemZevState()

    def step_many(
        self, state: ZemZevState, observations: ObservationBatch, problems: ProblemBatch
    ) -> tuple[ZemZevState, Array, StepInfoBatch]:
        t_go = time_to_go_s(problems, observations.t_s, self.t_go_floor_s)
        zem, zev = zero_effort_errors(observations, problems, t_go)
        T = t_go[:, None]
        accel = 6.0 * zem / pow_(T, 2) - 2.0 * zev / T
        fmax = problems.thrust_max_n
        force = np.clip(observations.mass_kg[:, None] * accel, -fmax, fmax)
        return state, force, StepInfoBatch()
