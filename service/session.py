"""One vehicle's guidance session: its announcement, its state gate and the law group that
flies it."""

from __future__ import annotations

from dataclasses import dataclass, field

from protocol.messages import Announcement, VehicleState
from service.announcement import problem_of
from service.guidance.problem import GuidanceProblem
from service.input_checks import StateGate
from service.law_group import LawGroup


@dataclass
class Session:
    """Admits one vehicle's states to its law group; ``admit`` never raises."""

    name: str
    law_name: str
    group: LawGroup
    announcement: Announcement
    gate: StateGate = field(init=False)
    problem: GuidanceProblem = field(init=False)

    def __post_init__(self) -> None:
        self.gate = StateGate(self.announcement)
        self.problem = problem_of(self.announcement)
        self.group.admit(self.name, self.problem)

    def admit(self, state: VehicleState) -> str | None:
        """None when ``state`` may go to the law, else the reason it is rejected. An admitted
        state's stamp is spent even if the law then fails on it."""
        return self.gate.check(state)
