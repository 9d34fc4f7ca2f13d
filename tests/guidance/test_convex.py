"""The receding-horizon ``convex`` law: commands inside the box, fallbacks that never raise,
determinism, and one disturbed landing within 2 % of the fuel-optimal reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.guidance import make_law
from service.guidance.convex import Convex, ConvexPlan, ConvexState, ConvexStates
from service.guidance.problem import Observation
from sim_vehicle.closed_loop import fly, guidance_problem, ic_rng
from sim_vehicle.reference import solve_reference
from sim_vehicle.scenario import Scenario, load_scenario

SCENARIO: Scenario = load_scenario()
PROBLEM = guidance_problem(SCENARIO.vehicle, SCENARIO.mission)
TF = PROBLEM.tf_s
WET = SCENARIO.vehicle.wet_mass_kg


def _in_box(force: np.ndarray) -> bool:
    force = np.asarray(force, dtype=float)
    return (
        force.shape == (2,)
        and bool(np.all(np.isfinite(force)))
        and abs(force[0]) <= PROBLEM.fx_max_n
        and abs(force[1]) <= PROBLEM.fz_max_n
    )


def _obs(t: float, r: tuple[float, float], v: tuple[float, float], m: float) -> Observation:
    return Observation(t, np.array(r), np.array(v), m)


STATES = [
    _obs(0.0, (1000.0, 1500.0), (100.0, -75.0), WET),  # a paper IC
    _obs(30.0, (-200.0, 600.0), (20.0, -40.0), 52000.0),
    _obs(TF - 2.5, (3.0, 12.0), (-1.0, -8.0), 51000.0),  # last re-plans
    _obs(TF - 1.0, (0.5, 3.0), (0.2, -3.0), 51000.0),  # terminal ZEM/ZEV
    _obs(TF - 1e-9, (0.0, 0.5), (0.0, 0.0), 51000.0),  # at tf
    _obs(TF, (0.0, 0.5), (0.0, 0.0), 51000.0),
    _obs(5.0, (5000.0, 100.0), (300.0, -200.0), WET),  # far outside the cone
    _obs(10.0, (0.0, 800.0), (0.0, -60.0), PROBLEM.dry_mass_kg),  # no propellant left
]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("obs", STATES, ids=[f"t{o.t_s:g}_x{o.r_m[0]:g}" for o in STATES])
def test_command_is_finite_and_in_box(obs: Observation) -> None:
    law = Convex(nodes=20)
    state = law.reset(PROBLEM, obs)
    state, force, info = law.step(state, obs, PROBLEM)
    assert _in_box(force), force
    assert info.extra["mode"] in {"plan", "previous-plan", "terminal", "zemzev-fallback"}
    # A later sample, which may track the plan or re-plan.
    later = Observation(min(obs.t_s + 0.1, TF), obs.r_m + 0.1 * obs.v_m_s, obs.v_m_s, obs.mass_kg)
    _, force, _ = law.step(state, later, PROBLEM)
    assert _in_box(force), force


@pytest.mark.timeout(60)
def test_bad_input_and_failed_replan_fall_back_without_raising() -> None:
    law = Convex(nodes=20)
    good = STATES[0]
    state = law.reset(PROBLEM, good)
    state, _, info = law.step(state, good, PROBLEM)
    assert info.extra["mode"] == "plan"
    assert info.extra["replanned"]
    assert isinstance(state, ConvexStates)
    assert isinstance(state.rows[0], ConvexState)
    assert state.rows[0].plan is not None

    nan_obs = Observation(0.1, np.array([math.nan, 1500.0]), good.v_m_s, WET)
    same, force, info = law.step(state, nan_obs, PROBLEM)
    assert same.rows[0] is state.rows[0]
    assert info.extra["mode"] == "rejected-input"
    assert _in_box(force)

    # Below the floor and falling: no plan can keep r_z >= z_f, so the re-plan fails and the
    # law keeps flying the previous plan, which still covers this time.
    crashing = _obs(1.0, (0.0, -200.0), (0.0, -100.0), WET - 300.0)
    state, force, info = law.step(state, crashing, PROBLEM)
    assert _in_box(force)
    assert info.extra["replanned"]
    assert info.extra["mode"] == "previous-plan"
    assert info.extra["failures"] == 1
    assert "infeasible" in info.extra["status"]

    # Without any plan the fallback is box-clipped ZEM/ZEV.
    fresh = law.reset(PROBLEM, crashing)
    _, force, info = law.step(fresh, crashing, PROBLEM)
    assert info.extra["mode"] == "zemzev-fallback"
    assert _in_box(force)


@pytest.mark.timeout(60)
def test_step_is_deterministic() -> None:
    law = Convex(nodes=20)
    obs = STATES[1]
    a = law.step(law.reset(PROBLEM, obs), obs, PROBLEM)
    b = law.step(law.reset(PROBLEM, obs), obs, PROBLEM)
    assert np.array_equal(a[1], b[1])
    plan_a, plan_b = a[0].rows[0].plan, b[0].rows[0].plan
    assert plan_a is not None
    assert plan_b is not None
    assert np.array_equal(plan_a.u_m_s2, plan_b.u_m_s2)
    # Everything but the solver's own timing is reproducible.
    assert {k: v for k, v in a[2].extra.items() if k != "solve_s"} == {
        k: v for k, v in b[2].extra.items() if k != "solve_s"
    }


def test_registered_and_validated() -> None:
    assert make_law("convex").name == "convex"
    with pytest.raises(ValueError, match="nodes"):
        Convex(nodes=1)
    with pytest.raises(ValueError, match="fz_headroom"):
        Convex(fz_headroom=1.0)


@pytest.mark.timeout(90)
def test_lands_one_paper_ic_with_disturbance_near_the_fuel_optimum() -> None:
    """Case 2, first IC, seed 0, disturbance on; measured: miss 0.10 m, fuel ratio ~1.006."""
    ic = SCENARIO.case(2).initial_states[0]
    result = fly(
        make_law("convex"),
        SCENARIO.vehicle,
        SCENARIO.mission,
        SCENARIO.disturbance,
        ic,
        ic_rng(0, 2, 0),
    )
    out = result.outcome
    assert out.landed, out
    assert not out.cone_violated
    assert not out.box_violated
    assert out.miss_m < 0.25
    assert out.touchdown_speed_m_s < 1.0
    reference = solve_reference(SCENARIO, ic, nodes=100)
    assert out.fuel_kg / reference.fuel_kg <= 1.02


@pytest.mark.timeout(10)
def test_a_sample_on_a_nodes_start_flies_that_node() -> None:
    """Sample times are decimal: 55.4 - 55.0 is 0.39999... in binary, which must not select the
    node before the one starting at 55.4 s."""
    n = 5
    u = np.arange(2.0 * n).reshape(n, 2)
    plan = ConvexPlan(55.0, 0.4, np.zeros((n + 1, 2)), np.zeros((n + 1, 2)), u, np.zeros((n, 2)),
                      np.zeros(n + 1))  # fmt: skip
    for k, t in enumerate((55.0, 55.4, 55.8, 56.2, 56.6)):
        np.testing.assert_array_equal(
            Convex._track(plan, _obs(t, (0.0, 1.0), (0.0, 0.0), WET)), u[k]
        )
        np.testing.assert_array_equal(
            Convex._track(plan, _obs(t + 0.2, (0.0, 1.0), (0.0, 0.0), WET)), u[k]
        )
    assert (55.4 - 55.0) / 0.4 < 1.0  # the rounding the lookup has to absorb
