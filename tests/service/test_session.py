"""One vehicle's guidance session: the gate before the law, the law's state carried from step
to step, setpoints that echo their state's stamp, and a failing law that never raises."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import pytest

from protocol.messages import SetpointKind, VehicleState
from service.announcement import problem_of
from service.guidance import make_law
from service.guidance.problem import GuidanceProblem, Observation, StepInfo
from service.session import Session
from sim_vehicle.announcement import announcement_of
from sim_vehicle.scenario import load_scenario

pytestmark = pytest.mark.timeout(30)

SCENARIO = load_scenario()
ANNOUNCEMENT = announcement_of(SCENARIO.vehicle, SCENARIO.mission)


def state(t_s: float, rx: float = 0.0, mass_kg: float = 56000.0) -> VehicleState:
    return VehicleState(t_s, np.array([rx, 1500.0]), np.array([100.0, -75.0]), mass_kg, 16000.0)


@dataclass(frozen=True)
class Counting:
    """A law whose state counts its steps; ``force`` (or an exception) is what it returns."""

    name: ClassVar[str] = "counting"
    force: Any = (1.0, 2.0)
    fail_on_reset: bool = False
    fail_at_t_s: float | None = None
    seen: list[tuple[str, float]] = field(default_factory=list)

    def reset(self, problem: GuidanceProblem, observation: Observation) -> int:
        self.seen.append(("reset", observation.t_s))
        if self.fail_on_reset:
            raise RuntimeError("cannot start")
        return 0

    def step(
        self, state: int, observation: Observation, problem: GuidanceProblem
    ) -> tuple[int, Any, StepInfo]:
        self.seen.append(("step", observation.t_s))
        if observation.t_s == self.fail_at_t_s:
            raise ZeroDivisionError("law fault")
        return state + 1, self.force, StepInfo(residual=float(state + 1))


def session(law: Any) -> Session:
    return Session("lander-1", law.name, law, ANNOUNCEMENT)


def test_the_session_s_problem_is_the_announced_one() -> None:
    s = session(Counting())
    assert s.problem == problem_of(ANNOUNCEMENT)
    assert s.gate.announcement == ANNOUNCEMENT
    assert (s.law_state, s.setpoints_sent, s.last_info) == (None, 0, None)


def test_each_accepted_state_gets_a_force_setpoint_with_its_stamp() -> None:
    law = Counting()
    s = session(law)
    for k, t in enumerate((0.0, 0.1, 0.2)):
        setpoint, reason = s.on_state(state(t))
        assert reason is None
        assert setpoint is not None
        assert setpoint.time_s == t
        assert setpoint.kind is SetpointKind.FORCE
        np.testing.assert_array_equal(setpoint.value, [1.0, 2.0])
        assert s.setpoints_sent == k + 1
        assert s.law_state == k + 1  # the state the law returned is the one it gets next
        assert s.last_info is not None
        assert s.last_info.residual == k + 1
    assert law.seen == [("reset", 0.0), ("step", 0.0), ("step", 0.1), ("step", 0.2)]


def test_a_rejected_state_never_reaches_the_law() -> None:
    law = Counting()
    s = session(law)
    assert s.on_state(state(0.5)) != (None, None)
    for bad, reason in (
        (state(0.5), "duplicate"),
        (state(0.4), "out_of_order"),
        (state(0.6, rx=np.nan), "non_finite"),
        (state(0.6, mass_kg=-1.0), "envelope"),
    ):
        assert s.on_state(bad) == (None, reason)
    assert law.seen == [("reset", 0.5), ("step", 0.5)]
    assert s.setpoints_sent == 1
    assert s.law_state == 1


def test_states_before_the_first_fit_one_do_not_reset_the_law() -> None:
    law = Counting()
    s = session(law)
    assert s.on_state(state(-1.0)) == (None, "envelope")
    assert s.law_state is None
    setpoint, _ = s.on_state(state(0.3))
    assert setpoint is not None
    assert law.seen == [("reset", 0.3), ("step", 0.3)]


@pytest.mark.parametrize(
    "force",
    [(np.nan, 0.0), (0.0, np.inf), (1.0, 2.0, 3.0), (1.0,), "thrust"],
    ids=["nan", "inf", "three-axes", "one-axis", "not-a-number"],
)
def test_a_law_returning_a_bad_force_is_a_law_error(force: Any) -> None:
    s = session(Counting(force=force))
    assert s.on_state(state(0.0)) == (None, "law_error")
    assert s.setpoints_sent == 0
    assert s.last_info is None


def test_a_law_that_raises_is_a_law_error_and_the_session_goes_on() -> None:
    law = Counting(fail_at_t_s=0.2)
    s = session(law)
    assert s.on_state(state(0.1))[1] is None
    info = s.last_info
    assert s.on_state(state(0.2)) == (None, "law_error")
    assert (s.law_state, s.setpoints_sent, s.last_info) == (1, 1, info)  # kept as they were
    assert s.on_state(state(0.2)) == (None, "duplicate")  # the failed state's stamp is spent
    setpoint, reason = s.on_state(state(0.3))
    assert reason is None
    assert setpoint is not None
    assert setpoint.time_s == 0.3
    assert s.law_state == 2


def test_a_law_that_fails_to_start_is_reset_on_the_next_state() -> None:
    law = Counting(fail_on_reset=True)
    s = session(law)
    assert s.on_state(state(0.0)) == (None, "law_error")
    assert s.law_state is None
    assert s.on_state(state(0.1)) == (None, "law_error")
    assert law.seen == [("reset", 0.0), ("reset", 0.1)]


def test_a_real_law_answers_as_it_does_when_stepped_directly() -> None:
    s = session(make_law("zemzev"))
    direct = make_law("zemzev")
    problem = problem_of(ANNOUNCEMENT)
    law_state = None
    for k in range(5):
        st = state(0.1 * k, rx=-2000.0 + 10.0 * k, mass_kg=56000.0 - 20.0 * k)
        obs = Observation(st.time_s, st.r_m, st.v_m_s, st.mass_kg)
        if law_state is None:
            law_state = direct.reset(problem, obs)
        law_state, force, _ = direct.step(law_state, obs, problem)
        setpoint, reason = s.on_state(st)
        assert reason is None
        assert setpoint is not None
        np.testing.assert_array_equal(setpoint.value, force)
        assert np.all(np.abs(setpoint.value) <= [problem.fx_max_n, problem.fz_max_n])
    assert s.setpoints_sent == 5
