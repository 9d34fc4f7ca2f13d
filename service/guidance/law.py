"""The one step interface shared by every guidance law.

A law is a frozen dataclass of gains with two pure methods::

    state = law.reset(problem, first_observation)
    state, force_n, info = law.step(state, observation, problem)

``step`` is deterministic given its inputs; all memory lives in the returned state.
"""

from __future__ import annotations

from typing import Any, ClassVar, Protocol

from service.guidance.problem import Array, GuidanceProblem, Observation, StepInfo


class GuidanceLaw(Protocol):
    name: ClassVar[str]

    def reset(self, problem: GuidanceProblem, observation: Observation) -> Any:
        """Initial law state for a descent that starts at ``observation``."""
        ...

    def step(
        self, state: Any, observation: Observation, problem: GuidanceProblem
    ) -> tuple[Any, Array, StepInfo]:
        """Next law state, the thrust command [Fx, Fz] in newtons, and diagnostics."""
        ...
