"""The cone filter's projection: inside the box, on the constraint where it can be met, the
best corner where it cannot; one vehicle's answer is its row of any batch."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from service.guidance import make_law
from service.guidance.batch import ObservationBatch, ProblemBatch
from service.guidance.cone_filter import ConeFilter, project_to_box_halfplane
from service.guidance.problem import GuidanceProblem, Observation
from sim_vehicle.closed_loop import fly, guidance_problem, ic_rng
from sim_vehicle.scenario import load_scenario

_SCENARIO = load_scenario()
PROBLEM: GuidanceProblem = guidance_problem(_SCENARIO.vehicle, _SCENARIO.mission)
FMAX = PROBLEM.thrust_max_n

observations = st.builds(
    lambda t, rx, rz, vx, vz, m: Observation(t, np.array([rx, rz]), np.array([vx, vz]), m),
    st.floats(0.0, PROBLEM.tf_s),
    st.floats(-3e3, 3e3),
    st.floats(-50.0, 3e3),
    st.floats(-300.0, 300.0),
    st.floats(-300.0, 300.0),
    st.floats(PROBLEM.dry_mass_kg, _SCENARIO.vehicle.wet_mass_kg),
)
forces = st.tuples(st.floats(-4e6, 4e6), st.floats(-4e6, 4e6)).map(np.array)
disturbances = st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0)).map(np.array)


@settings(max_examples=300, deadline=None)
@given(obs=observations, d=disturbances, u0=forces, slack=st.sampled_from([0.25, 0.0, 50.0]))
def test_projection_is_in_the_box_and_meets_the_constraint_or_gives_the_corner(
    obs: Observation, d: np.ndarray, u0: np.ndarray, slack: float
) -> None:
    cone = ConeFilter(slack_m=slack)
    c, b, _ = cone.constraint(obs, PROBLEM, d)
    for target in (b, 0.5 * b, -b, float(np.dot(c, np.clip(u0, -FMAX, FMAX)))):
        (u,), (feasible,) = project_to_box_halfplane(
            u0[None], c[None], np.array([target]), FMAX[None]
        )
        assert np.all(np.abs(u) <= FMAX)
        if feasible:
            assert float(np.dot(c, u)) >= target - 1e-9 * (abs(target) + float(np.abs(c) @ FMAX))
        else:
            np.testing.assert_array_equal(u, np.sign(c * FMAX) * FMAX)
    guarded, changed = cone.guard(u0, obs, PROBLEM, d)
    (u,), _ = project_to_box_halfplane(u0[None], c[None], np.array([b]), FMAX[None])
    np.testing.assert_array_equal(guarded, u)
    assert changed == bool(np.any(u != u0))


@settings(max_examples=50, deadline=None)
@given(rows=st.lists(st.tuples(observations, disturbances, forces), min_size=2, max_size=12))
def test_each_row_of_a_batch_is_the_vehicle_alone(rows: list) -> None:
    cone = ConeFilter()
    obs = ObservationBatch.of([o for o, _, _ in rows])
    problems = ProblemBatch.of([PROBLEM] * len(rows))
    d = np.array([x for _, x, _ in rows])
    u0 = np.clip(np.array([u for _, _, u in rows]), -FMAX, FMAX)
    c, b, h = cone.constraint_many(obs, problems, d)
    u, feasible = project_to_box_halfplane(u0, c, b, problems.thrust_max_n)
    for i, (o, di, ui) in enumerate(rows):
        ci, bi, hi = cone.constraint(o, PROBLEM, di)
        np.testing.assert_array_equal(ci, c[i])
        assert (bi, hi) == (b[i], h[i])
        (alone,), (ok,) = project_to_box_halfplane(
            np.clip(ui, -FMAX, FMAX)[None], ci[None], np.array([bi]), FMAX[None]
        )
        np.testing.assert_array_equal(alone, u[i])
        assert ok == feasible[i]


def _after_hold(h: float, h_dot: float, x: float, dt: float, a_b: float, slack: float) -> tuple:
    """(h + slack, h2) after the acceleration x along grad h is held for dt."""
    margin = h + h_dot * dt + 0.5 * x * dt * dt + slack
    return margin, h_dot + x * dt + np.sqrt(2.0 * a_b * max(margin, 0.0))


@settings(max_examples=400, deadline=None)
@given(
    h=st.floats(-0.2, 500.0),
    h_dot=st.floats(-100.0, 100.0),
    a_b=st.floats(0.05, 60.0),
    dt=st.floats(0.01, 0.5),
)
def test_the_held_command_is_the_least_that_keeps_the_barrier_after_the_hold(
    h: float, h_dot: float, a_b: float, dt: float
) -> None:
    cone = ConeFilter()
    root = np.sqrt(2.0 * a_b * max(h + cone.slack_m, 0.0))
    (x,) = cone._held_required(
        np.array([h]), np.array([h_dot]), np.array([a_b]), np.array([root]), np.array([dt])
    )
    target = (1.0 - cone.alpha_per_s * dt) * (h_dot + root)
    scale = 1e-7 * (1.0 + abs(h_dot) + abs(x) * dt + root)
    margin, h2 = _after_hold(h, h_dot, x, dt, a_b, cone.slack_m)
    assert margin >= -1e-9 * (1.0 + abs(h) + abs(h_dot) * dt)
    assert h2 >= target - scale
    less = x - 1e-4 * (1.0 + abs(x))
    margin, h2 = _after_hold(h, h_dot, less, dt, a_b, cone.slack_m)
    assert margin < 0.0 or h2 < target


@settings(max_examples=200, deadline=None)
@given(obs=observations, d=disturbances)
def test_the_held_form_tends_to_the_continuous_one(obs: Observation, d: np.ndarray) -> None:
    """Where the lander approaches the cone's edge (hdot < 0); receding, the continuous form
    leaves out the (helping) derivative of the braking term, the held form does not."""
    cone = ConeFilter()
    c, b, _ = cone.constraint(obs, PROBLEM, d)
    assume(float(np.dot(c, obs.v_m_s)) < 0.0)
    c_held, b_held, _ = cone.constraint(obs, PROBLEM, d, hold_s=1e-7)
    np.testing.assert_array_equal(c, c_held)
    scale = float(obs.mass_kg) * (1.0 + abs(b) / float(obs.mass_kg))
    assert abs(b_held - b) <= 1e-3 * scale


@pytest.mark.timeout(60)
def test_the_cone_rider_stays_inside_the_landed_tolerance_with_the_held_barrier() -> None:
    """Case 1 IC 19 rides the cone's edge from 5 s on; the held barrier keeps it within the
    filter's slack, where the continuous form (``zero_order_hold`` False) overshoots it."""
    margins = {}
    for held in (True, False):
        law = make_law("critic-cone", cone={"zero_order_hold": held})
        ic = _SCENARIO.case(1).initial_states[19]
        result = fly(law, _SCENARIO.vehicle, _SCENARIO.mission, _SCENARIO.disturbance, ic,
                     ic_rng(0, 1, 19))  # fmt: skip
        margins[held] = result.outcome.min_glide_slope_margin_m
        assert result.outcome.precise
    assert margins[True] >= -ConeFilter().slack_m - 0.01
    assert margins[False] < margins[True]
