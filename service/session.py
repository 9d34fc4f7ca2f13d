"""One vehicle's guidance session: its announced problem, its law and the law's state."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocol.messages import Announcement, Setpoint, SetpointKind, VehicleState
from service.announcement import problem_of
from service.guidance import GuidanceLaw
from service.guidance.problem import GuidanceProblem, Observation, StepInfo
from service.input_checks import StateGate


@dataclass
class Session:
    """Guides one vehicle. ``on_state`` never raises: failures become rejection reasons."""

    name: str
    law_name: str
    law: GuidanceLaw
    announcement: Announcement
    gate: StateGate = field(init=False)
    problem: GuidanceProblem = field(init=False)
    law_state: Any = None
    setpoints_sent: int = 0
    last_info: StepInfo | None = None

    def __post_init__(self) -> None:
        self.gate = StateGate(self.announcement)
        self.problem = problem_of(self.announcement)

    def on_state(self, state: VehicleState) -> tuple[Setpoint | None, str | None]:
        """A setpoint answering ``state``, or None and the reason it was rejected."""
        reason = self.gate.check(state)
        if reason is not None:
            return None, reason
        obs = Observation(state.time_s, state.r_m, state.v_m_s, state.mass_kg)
        try:
            if self.law_state is None:
                self.law_state = self.law.reset(self.problem, obs)
            law_state, force, info = self.law.step(self.law_state, obs, self.problem)
            force = np.asarray(force, dtype=float)
            if force.shape != (2,) or not np.all(np.isfinite(force)):
                raise ValueError(f"law returned {force!r}")
        except Exception:  # a law fault must never take the service down
            return None, "law_error"
        self.law_state, self.last_info = law_state, info
        self.setpoints_sent += 1
        return Setpoint(state.time_s, force, SetpointKind.FORCE), None
