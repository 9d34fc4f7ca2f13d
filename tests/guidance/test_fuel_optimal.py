"""The fuel-optimal reference: optimal status, agreement with FINDINGS, losslessness, and an
open-loop re-flight of its thrust that lands. Few nodes keep it fast; 100 nodes (0.5 s each)
give case-2 fuel within 0.01 % of the 500-node optimum."""

from __future__ import annotations

import math
import sys
from dataclasses import replace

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


# The solve maps the numbers to Clarabel's data itself, from cvxpy's compiled problem; these
# check it against cvxpy on the same compiled problem, bit for bit.


def _plan_inputs(nodes: int, ic: InitialState, rng: np.random.Generator) -> fuel_optimal.PlanInputs:
    """Inputs like the convex law's: a disturbance, cone margins, headroom and penalties."""
    m0 = SCENARIO.vehicle.wet_mass_kg
    z_ref = fuel_optimal.initial_log_mass_guess(nodes)
    a, b = fuel_optimal.tangent_box(PROBLEM.thrust_max_n, m0, z_ref[:-1])
    return fuel_optimal.PlanInputs(
        np.array([ic.rx_m, ic.rz_m]),
        np.array([ic.vx_m_s, ic.vz_m_s]),
        m0,
        PROBLEM.tf_s / nodes,
        a,
        b,
        np.full(nodes + 1, math.log(PROBLEM.dry_mass_kg / m0)),
        rng.uniform(0.0, 5.0, nodes),
        accel_m_s2=rng.normal(0.0, 0.3, (nodes, 2)),
        miss_penalty_kg_per_m=20.0,
        miss_penalty_kg_per_m_s=30.0,
        headroom_z_m_s2=np.full(nodes, 1.0),
        headroom_penalty_kg_per_m_s=10.0,
    )


def _set_cvxpy_parameters(socp: fuel_optimal.FuelOptimalSocp, pv: np.ndarray) -> None:
    """The compiled problem's Parameters set to what parameter vector ``pv`` holds."""
    params = socp._p
    for param in params.values():  # those the problem does not use
        param.value = np.ones(param.shape)
    for slot in socp._data.slots:
        param = params[slot.name]
        param.value = np.reshape(pv[slot.start : slot.stop], param.shape, order="F")


@pytest.mark.timeout(60)
@pytest.mark.parametrize("soft", [False, True])
def test_solver_data_are_cvxpys_bit_for_bit(soft: bool) -> None:
    """Random parameters, zeros among them (explicit zeros in A): same layout, same bits."""
    socp = fuel_optimal.FuelOptimalSocp(6, soft=soft)
    rng = np.random.default_rng(3)
    for _ in range(5):
        pv = rng.uniform(-2.0, 2.0, socp._data.size)
        for slot in socp._data.slots:
            if socp._p[slot.name].is_nonneg():
                pv[slot.start : slot.stop] = np.abs(pv[slot.start : slot.stop])
        pv[rng.random(pv.size) < 0.2] = 0.0
        pv[socp._data.constant] = 1.0
        q, b = socp._data.update(pv)
        _set_cvxpy_parameters(socp, pv)
        data, _, _ = socp._problem.get_problem_data(fuel_optimal._cvxpy().CLARABEL)
        A, A_ref = socp._data.A, data["A"].tocsc()
        assert np.array_equal(A.indptr, A_ref.indptr)
        assert np.array_equal(A.indices, A_ref.indices)
        for mine, ref in ((A.data, A_ref.data), (b, data["b"]), (q, data["c"])):
            assert mine.shape == ref.shape
            assert np.array_equal(mine, ref)
            assert np.array_equal(np.signbit(mine), np.signbit(ref))


@pytest.mark.timeout(120)
@pytest.mark.parametrize("soft", [False, True])
def test_solution_is_cvxpys_bit_for_bit(soft: bool) -> None:
    nodes = 20
    socp = fuel_optimal.FuelOptimalSocp(nodes, soft=soft)
    cvx = fuel_optimal._cvxpy()
    rng = np.random.default_rng(5)
    ics = [SCENARIO.case(c).initial_states[0] for c in (1, 2, 3)]
    ics.append(InitialState(rx_m=3000.0, rz_m=200.0, vx_m_s=0.0, vz_m_s=-150.0))  # infeasible
    statuses = set()
    for ic in ics:
        inputs = _plan_inputs(nodes, ic, rng)
        if not soft:  # the reference's inputs: no disturbance, no margins
            inputs = replace(inputs, accel_m_s2=np.zeros(2), cone_margin_m=np.zeros(nodes))
        mine = socp.solve(PROBLEM, inputs)
        _set_cvxpy_parameters(socp, socp._parameter_vector(PROBLEM, inputs))
        socp._problem.solve(solver=cvx.CLARABEL, warm_start=False)
        assert mine.status == socp._problem.status
        statuses.add(mine.status)
        if not mine.solved:
            assert np.all(np.isnan(mine.z))
            continue
        L, T, Z = (
            fuel_optimal.LENGTH_SCALE_M,
            fuel_optimal.TIME_SCALE_S,
            fuel_optimal.LOG_MASS_SCALE,
        )
        r, v, z, u, s = (np.asarray(var.value) for var in socp._variables)
        assert np.array_equal(mine.r_m, r * L)
        assert np.array_equal(mine.v_m_s, v * (L / T))
        assert np.array_equal(mine.z, z * Z)
        assert np.array_equal(mine.u_m_s2, u * (L / T**2))
        assert np.array_equal(mine.sigma_m_s2, s * (L / T**2))
    assert "optimal" in statuses
    assert soft or "infeasible" in statuses  # the soft problem is feasible from anywhere


def test_bad_inputs_are_statuses_with_cvxpys_messages() -> None:
    nodes = 8
    socp = fuel_optimal.FuelOptimalSocp(nodes)
    base = _plan_inputs(nodes, CASE2_IC0, np.random.default_rng(0))
    cases = {
        "Parameter value must be real.": replace(base, r0_m=np.array([np.nan, 1500.0])),
        "Invalid dimensions (3,) for Parameter value.": replace(base, r0_m=np.ones(3)),
        "Parameter value must be nonnegative.": replace(base, interval_s=-1.0),
        "parameter w_r is not finite": replace(base, miss_penalty_kg_per_m=math.inf),
        "parameter bx is not finite": replace(base, box_b=np.full((2, nodes), math.inf)),
    }
    for message, inputs in cases.items():
        res = socp.solve(PROBLEM, inputs)
        assert res.status == f"invalid_input: {message}"
        assert not res.solved
        assert np.all(np.isnan(res.r_m))
    # A nonneg Parameter takes a value a hair below zero, as cvxpy's does, but no more.
    for below, accepted in ((1e-9, True), (1e-6, False)):
        box_a = base.box_a.copy()
        box_a[0, 0] = -below  # ax = box_a[0] * 0.01 in the scaled units
        status = socp.solve(PROBLEM, replace(base, box_a=box_a)).status
        assert status.startswith("invalid_input") != accepted, status


def test_solver_failures_are_statuses(monkeypatch: pytest.MonkeyPatch) -> None:
    socp = fuel_optimal.FuelOptimalSocp(4)
    inputs = _plan_inputs(4, CASE2_IC0, np.random.default_rng(0))

    class Failed:
        status = "NumericalError"
        solve_time = 0.5
        x = None

    class Solver:
        def __init__(self, *args: object) -> None:
            pass

        def solve(self) -> Failed:
            return Failed()

    monkeypatch.setattr(socp, "_solver", Solver)
    assert socp.solve(PROBLEM, inputs).status == "solver_error: SolverError"
    Failed.status = "MaxIterations"
    res = socp.solve(PROBLEM, inputs)
    assert (res.status, res.solve_s) == ("user_limit", 0.5)

    def raising(*args: object) -> None:
        raise ValueError("bad data")

    monkeypatch.setattr(socp, "_solver", raising)
    assert socp.solve(PROBLEM, inputs).status == "solver_error: ValueError"
