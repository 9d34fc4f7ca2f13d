"""A law group: its members reset on their first state, stepped together in one ``step_many``
over the rows that have a state, each row's state carried to its next step, and a law that
fails one row failing that row alone."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import pytest

from service.announcement import problem_of
from service.guidance import make_law
from service.guidance.batch import ObservationBatch, ProblemBatch, StepInfoBatch
from service.guidance.problem import Observation
from service.law_group import LawGroup
from service.session import Session
from sim_vehicle.announcement import announcement_of
from sim_vehicle.scenario import load_scenario

pytestmark = pytest.mark.timeout(30)

SCENARIO = load_scenario()
ANNOUNCEMENT = announcement_of(SCENARIO.vehicle, SCENARIO.mission)
PROBLEM = problem_of(ANNOUNCEMENT)


@dataclass(frozen=True)
class Count:
    steps: np.ndarray  # (N,)


@dataclass(frozen=True)
class Counting:
    """A law whose state counts each row's steps. ``force`` is what every row returns; a row
    whose observation time is ``fail_at_t_s`` raises, and ``fail_on_reset`` fails resets."""

    name: ClassVar[str] = "counting"
    force: Any = (1.0, 2.0)
    fail_on_reset: bool = False
    fail_at_t_s: float | None = None
    calls: list[tuple[str, tuple[float, ...]]] = field(default_factory=list)

    def reset_many(self, problems: ProblemBatch, observations: ObservationBatch) -> Count:
        self.calls.append(("reset", tuple(observations.t_s.tolist())))
        if self.fail_on_reset:
            raise RuntimeError("cannot start")
        return Count(np.zeros(len(observations.t_s), dtype=int))

    def step_many(
        self, state: Count, observations: ObservationBatch, problems: ProblemBatch
    ) -> tuple[Count, Any, StepInfoBatch]:
        self.calls.append(("step", tuple(observations.t_s.tolist())))
        if self.fail_at_t_s in observations.t_s.tolist():
            raise ZeroDivisionError("law fault")
        n = len(observations.t_s)
        force = np.array([self.force] * n, dtype=object if isinstance(self.force, str) else None)
        steps = state.steps + 1
        return Count(steps), force, StepInfoBatch(residual=steps.astype(float))


def observations(*times: float, rx: float = 0.0) -> ObservationBatch:
    n = len(times)
    return ObservationBatch(
        np.array(times, dtype=float),
        np.tile([rx, 1500.0], (n, 1)),
        np.tile([100.0, -75.0], (n, 1)),
        np.full(n, 56000.0),
    )


def group_of(law: Any, *names: str) -> LawGroup:
    group = LawGroup(law)
    for name in names:
        group.admit(name, PROBLEM)
    return group


def test_a_session_admits_its_vehicle_to_the_group_with_the_announced_problem() -> None:
    law = Counting()
    group = LawGroup(law)
    session = Session("lander-1", law.name, group, ANNOUNCEMENT)
    assert session.problem == PROBLEM
    assert session.gate.announcement == ANNOUNCEMENT
    step = group.step(["lander-1"], observations(0.0))
    assert step.ok.tolist() == [True]
    assert len(group) == 1


def test_members_are_reset_once_then_stepped_together_with_their_own_counts() -> None:
    law = Counting()
    group = group_of(law, "a", "b", "c")
    first = group.step(["a", "b"], observations(0.0, 0.0))
    assert first.residual.tolist() == [1.0, 1.0]
    second = group.step(["c", "a"], observations(0.1, 0.1))
    assert second.residual.tolist() == [1.0, 2.0]  # c is new, a steps on from its own state
    third = group.step(["b", "c", "a"], observations(0.2, 0.2, 0.2))
    assert third.residual.tolist() == [2.0, 2.0, 3.0]
    np.testing.assert_array_equal(third.force_n, [[1.0, 2.0]] * 3)
    assert law.calls == [
        ("reset", (0.0, 0.0)),
        ("step", (0.0, 0.0)),
        ("reset", (0.1,)),
        ("step", (0.1, 0.1)),
        ("step", (0.2, 0.2, 0.2)),
    ]


def test_a_reannounced_member_starts_again_in_its_own_slot() -> None:
    group = group_of(Counting(), "a", "b")
    group.step(["a", "b"], observations(0.0, 0.0))
    group.step(["a", "b"], observations(0.1, 0.1))
    group.admit("a", PROBLEM)
    step = group.step(["a", "b"], observations(0.2, 0.2))
    assert step.residual.tolist() == [1.0, 3.0]
    assert len(group) == 2


@pytest.mark.parametrize(
    "force",
    [(np.nan, 0.0), (0.0, np.inf), (1.0, 2.0, 3.0), (1.0,), "thrust"],
    ids=["nan", "inf", "three-axes", "one-axis", "not-a-number"],
)
def test_a_law_returning_a_bad_force_fails_its_rows(force: Any) -> None:
    group = group_of(Counting(force=force), "a", "b")
    step = group.step(["a", "b"], observations(0.0, 0.0))
    assert step.ok.tolist() == [False, False]


def test_a_row_that_raises_fails_alone_and_keeps_its_state() -> None:
    law = Counting(fail_at_t_s=0.2)
    group = group_of(law, "a", "b", "c")
    group.step(["a", "b", "c"], observations(0.1, 0.1, 0.1))
    obs = ObservationBatch(
        np.array([0.25, 0.2, 0.25]),
        np.tile([0.0, 1500.0], (3, 1)),
        np.tile([100.0, -75.0], (3, 1)),
        np.full(3, 56000.0),
    )
    step = group.step(["a", "b", "c"], obs)
    assert step.ok.tolist() == [True, False, True]
    assert step.residual[[0, 2]].tolist() == [2.0, 2.0]
    after = group.step(["b"], observations(0.3))
    assert after.residual.tolist() == [2.0]  # b's failed step left its state as it was


def test_a_law_that_fails_to_start_is_reset_on_the_next_state() -> None:
    law = Counting(fail_on_reset=True)
    group = group_of(law, "a")
    assert group.step(["a"], observations(0.0)).ok.tolist() == [False]
    assert group.step(["a"], observations(0.1)).ok.tolist() == [False]
    assert law.calls == [("reset", (0.0,)), ("reset", (0.1,))]
    assert len(group) == 0


@pytest.mark.parametrize("law_name", ["zemzev", "critic-cone"])
def test_a_real_law_answers_each_member_as_it_does_when_stepped_alone(law_name: str) -> None:
    names = ["a", "b", "c"]
    group = group_of(make_law(law_name), *names)
    direct = make_law(law_name)
    alone: dict[str, Any] = {}
    rng = np.random.default_rng(7)
    for k in range(24):
        moving = [n for n in names if rng.random() < 0.8]  # not every vehicle every tick
        if not moving:
            continue
        rng.shuffle(moving)  # nor in the order they joined
        rows = [
            Observation(
                0.1 * k,
                np.array([-2000.0 + 300.0 * names.index(n) + 10.0 * k, 1500.0 - 7.0 * k]),
                np.array([100.0 - names.index(n), -75.0]),
                56000.0 - 20.0 * k,
            )
            for n in moving
        ]
        step = group.step(moving, ObservationBatch.of(rows))
        for name, obs, force in zip(moving, rows, step.force_n, strict=True):
            if name not in alone:
                alone[name] = direct.reset(PROBLEM, obs)
            alone[name], expected, _ = direct.step(alone[name], obs, PROBLEM)
            np.testing.assert_array_equal(force, expected)
    assert step.ok.all()
