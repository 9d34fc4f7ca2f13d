"""The fuel-optimal reference: optimal status, agreement with FINDINGS, losslessness, and an
open-loop re-flight of its thrust that lands. Few nodes keep it fast; 100 nodes (0.5 s each)
give case-2 fuel within 0.01 % of the 500-node optimum."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from service.guidance import fuel_optimal
from service.guidance.fuel_optimal import (
    FuelOptimalResult,
    SolverUnavailableError,
    phi,
    solve_fuel_optimal,
)
from sim_vehicle.closed_loop import guidance_problem
from sim_vehicle.reference import resimulate, solve_reference, thrust_per_sample
from sim_vehicle.scenario import InitialState, Scenario, load_scenario

SCENARIO: Scenario = load_scenario()
PROBLEM = guidance_problem(SCENARIO.vehicle, SCENARIO.mission)
NODES = 100
CASE2_IC0 = SCENARIO.case(2).initial_states[0]
FINDINGS_CASE2_IC0_KG = 4266.0  # FINDINGS.md section 4, 500 nodes
FINDINGS_CASE1_IC0_KG = 4278.0


@pytest.fixture(scope="module")
def case2_ic0() -> FuelOptimalResult:
    return solve_reference(SCENARIO, CASE2_IC0, nodes=NODES, lower_bound=True)


@pytest.mark.timeout(60)
def test_reference_is_optimal_and_matches_findings(case2_ic0: FuelOptimalResult) -> None:
    res = case2_ic0
    assert res.status == "optimal"
    assert res.nodes == NODES
    assert res.iterations == 3
    assert abs(res.fuel_kg - FINDINGS_CASE2_IC0_KG) / FINDINGS_CASE2_IC0_KG < 0.01
    # The linearisation has converged: the last two iterates agree to well under a kilogram.
    assert abs(res.fuel_history_kg[-1] - res.fuel_history_kg[-2]) < 0.1
    # The certified lower bound sits below the optimum and close to it.
    assert res.lower_bound_kg is not None
    assert res.lower_bound_kg <= res.fuel_kg + 1e-6
    assert res.fuel_kg - res.lower_bound_kg < 5.0


@pytest.mark.timeout(60)
def test_convexification_is_lossless_and_thrust_in_box(case2_ic0: FuelOptimalResult) -> None:
    res = case2_ic0
    assert res.slack_max_m_s2 < 1e-5  # sigma = ||u|| at the optimum
    assert np.all(np.abs(res.thrust_n) <= PROBLEM.thrust_max_n)
    margins = PROBLEM.tan_glide_slope * (res.r_m[:, 1] - PROBLEM.zf_m) - np.abs(res.r_m[:, 0])
    assert margins.min() > -1e-4
    assert res.mass_kg[0] == pytest.approx(SCENARIO.vehicle.wet_mass_kg)
    assert res.mass_kg[0] - res.mass_kg[-1] == pytest.approx(res.fuel_kg)
    assert np.allclose(res.r_m[-1], PROBLEM.target_m, atol=1e-4)
    assert np.allclose(res.v_m_s[-1], 0.0, atol=1e-4)


@pytest.mark.timeout(60)
def test_open_loop_thrust_lands(case2_ic0: FuelOptimalResult) -> None:
    """Held per 0.1 s sample through the RK4 truth model, disturbance off.

    Measured: miss 0.016 m at 100 nodes, 0.0007 m at 500 (one node per sample); the speed
    error is ~1e-8 m/s, as the rocket equation makes the velocity update exact.
    """
    outcome = resimulate(case2_ic0, SCENARIO, CASE2_IC0)
    assert outcome.landed
    assert outcome.miss_m < 0.05
    assert outcome.touchdown_speed_m_s < 0.05
    assert outcome.fuel_kg == pytest.approx(case2_ic0.fuel_kg, rel=1e-3)


@pytest.mark.timeout(60)
def test_case1_fuel_within_one_percent_of_findings() -> None:
    ic = SCENARIO.case(1).initial_states[0]
    res = solve_reference(SCENARIO, ic, nodes=NODES)
    assert res.solved
    assert abs(res.fuel_kg - FINDINGS_CASE1_IC0_KG) / FINDINGS_CASE1_IC0_KG < 0.01


@pytest.mark.timeout(60)
def test_infeasible_start_is_a_status_not_an_error() -> None:
    """Outside the glide slope at 200 m up, falling fast: no descent can reach the target."""
    ic = InitialState(rx_m=3000.0, rz_m=200.0, vx_m_s=0.0, vz_m_s=-150.0)
    res = solve_reference(SCENARIO, ic, nodes=20, iterations=1)
    assert not res.solved
    assert "infeasible" in res.status
    assert math.isnan(res.fuel_kg)


def test_thrust_per_sample_conserves_impulse() -> None:
    nodes, steps, dt = 4, 10, 0.5
    thrust = np.array([[1.0, 2.0], [3.0, 4.0], [-1.0, 0.0], [0.0, 5.0]])
    res = FuelOptimalResult(
        "optimal", 1.0, np.linspace(0.0, steps * dt, nodes + 1), thrust,
        np.zeros((nodes + 1, 2)), np.zeros((nodes + 1, 2)), np.ones(nodes + 1),
        0.0, nodes, 1, (1.0,), 0.0,
    )  # fmt: skip
    per_sample = thrust_per_sample(res, dt, steps)
    assert per_sample.shape == (steps, 2)
    assert np.allclose(per_sample.sum(axis=0) * dt, (thrust * 1.25).sum(axis=0))
    assert np.allclose(per_sample[0], thrust[0])  # samples inside one node copy it
    assert np.allclose(per_sample[2], 0.5 * (thrust[0] + thrust[1]))  # a straddling sample


def test_phi_is_the_held_thrust_factor() -> None:
    x = np.array([0.0, 1e-12, 1e-3, 0.5])
    expected = np.array([1.0, 1.0, -math.expm1(-1e-3) / 1e-3, (1 - math.exp(-0.5)) / 0.5])
    assert np.allclose(phi(x), expected, rtol=1e-12)


def test_missing_cvxpy_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    """The module imports without cvxpy; using it names the extra to install."""
    monkeypatch.setitem(sys.modules, "cvxpy", None)
    with pytest.raises(SolverUnavailableError, match="pdg\\[convex\\]"):
        fuel_optimal.FuelOptimalSocp(10)
    with pytest.raises(ImportError):
        solve_fuel_optimal(PROBLEM, np.zeros(2), np.zeros(2), 50000.0, nodes=10)
