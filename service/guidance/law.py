"""The one step interface shared by every guidance law.

A law is a frozen dataclass of gains with pure methods on N vehicles at once
(:mod:`service.guidance.batch`)::

    state = law.reset_many(problems, first_observations)
    state, force_n, info = law.step_many(state, observations, problems)   # force_n: (N, 2)

and the same for one vehicle, through batches of one (:class:`OneVehicle`)::

    state = law.reset(problem, first_observation)
    state, force_n, info = law.step(state, observation, problem)          # force_n: (2,)

A state is a frozen dataclass of arrays with leading dim N, so ``batch.take`` / ``put`` /
``concat`` select and join vehicles; ``step_many`` is deterministic given its inputs, all memory
lives in the returned state, and each row depends on that vehicle's rows alone.
"""

from __future__ import annotations

from typing import Any, ClassVar, Protocol

from service.guidance.batch import (
    BatchLaw,
    ObservationBatch,
    ProblemBatch,
    StepInfoBatch,
    reset_one,
    step_one,
)
from service.guidance.problem import Array, GuidanceProblem, Observation, StepInfo


class GuidanceLaw(Protocol):
    name: ClassVar[str]

    def reset_many(self, problems: ProblemBatch, observations: ObservationBatch) -> Any:
        """Initial law state of N descents that start at ``observations``."""
        ...

    def step_many(
        self, state: Any, observations: ObservationBatch, problems: ProblemBatch
    ) -> tuple[Any, Array, StepInfoBatch]:
        """Next law state, the thrust commands (N, 2) [Fx, Fz] in newtons, and diagnostics."""
        ...

    def reset(self, problem: GuidanceProblem, observation: Observation) -> Any:
        """Initial law state (a batch of one) for a descent that starts at ``observation``."""
        ...

    def step(
        self, state: Any, observation: Observation, problem: GuidanceProblem
    ) -> tuple[Any, Array, StepInfo]:
        """``step_many`` for one vehicle: next state, the command [Fx, Fz] and diagnostics."""
        ...


class OneVehicle:
    """``reset`` / ``step`` of one vehicle: the law's ``reset_many`` / ``step_many`` on
    batches of one, row 0 of the result (the state stays a batch of one)."""

    def reset(self: BatchLaw, problem: GuidanceProblem, observation: Observation) -> Any:
        return reset_one(self, problem, observation)

    def step(
        self: BatchLaw, state: Any, observation: Observation, problem: GuidanceProblem
    ) -> tuple[Any, Array, StepInfo]:
        return step_one(self, state, observation, problem)
