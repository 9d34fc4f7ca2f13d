"""Analytic regressor Jacobians and time derivatives agree with central finite differences."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from service.guidance.braking_gate import BrakingGate
from service.guidance.critic import critic_regressor, inverse_saturation
from service.guidance.paper_critic import paper_regressor
from service.guidance.problem import GuidanceProblem, Observation
from service.guidance.zemzev import zero_effort_errors
from sim_vehicle.closed_loop import guidance_problem
from sim_vehicle.scenario import load_scenario

TF = 50.0
R_WEIGHTS = np.array([0.5, 0.8])
Y_C = 0.999


@pytest.fixture(scope="module")
def problem() -> GuidanceProblem:
    scenario = load_scenario()
    return guidance_problem(scenario.vehicle, scenario.mission)


def central_jacobian(f, x: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """d f / d x by central differences, one column per component of x."""
    cols = []
    for j, h in enumerate(steps):
        e = np.zeros_like(x)
        e[j] = h
        cols.append((f(x + e) - f(x - e)) / (2.0 * h))
    return np.stack(cols, axis=-1)


def assert_rows_close(fd: np.ndarray, an: np.ndarray, rtol: float) -> None:
    """Compare row by row, with an absolute floor scaled to each row's largest entry."""
    assert fd.shape == an.shape
    for k, (row_fd, row_an) in enumerate(zip(fd, an, strict=True)):
        scale = max(np.max(np.abs(row_an)), np.max(np.abs(row_fd)), 1e-300)
        np.testing.assert_allclose(row_fd, row_an, rtol=rtol, atol=rtol * scale, err_msg=f"row {k}")


# ---------------------------------------------------------------------------------------------
# Paper regressor (Sec. 4): x = [rx - x*, rz, vx, vz]
# ---------------------------------------------------------------------------------------------

MODERATE_STATES = [
    ([1.3, 2.1, -0.7, 0.9], 20.0),
    ([-4.0, 7.5, 3.2, -2.6], 35.0),
    ([9.1, 1.2, -8.4, 5.5], 5.0),
    ([-2.2, -6.3, 0.4, -9.7], 49.0),
    ([0.6, 3.3, 6.1, 1.7], 0.8),
]


@pytest.mark.parametrize(("x", "t_go"), MODERATE_STATES)
def test_paper_jacobian_matches_finite_differences(x: list[float], t_go: float) -> None:
    x0 = np.array(x)
    _, jac, _ = paper_regressor(x0, t_go, TF)
    steps = 1e-6 * np.maximum(1.0, np.abs(x0))
    fd = central_jacobian(lambda z: paper_regressor(z, t_go, TF)[0], x0, steps)
    assert jac.shape == (8, 4)
    assert_rows_close(fd, jac, rtol=1e-6)


@pytest.mark.parametrize(("x", "t_go"), MODERATE_STATES)
def test_paper_time_derivative_matches_finite_differences(x: list[float], t_go: float) -> None:
    """t_go = tf - t, so dpsi/dt = -dpsi/dt_go."""
    x0 = np.array(x)
    _, _, dpsi_dt = paper_regressor(x0, t_go, TF)
    h = 1e-6 * max(1.0, t_go)
    fd = (paper_regressor(x0, t_go - h, TF)[0] - paper_regressor(x0, t_go + h, TF)[0]) / (2 * h)
    assert_rows_close(fd[:, None], dpsi_dt[:, None], rtol=1e-6)


def test_paper_regressor_values() -> None:
    """psi itself against the Sec. 4 formula, written out independently."""
    x1, x2, x3, x4 = 1.5, -2.0, 0.25, 3.0
    T, tf = 12.0, TF
    psi, _, _ = paper_regressor(np.array([x1, x2, x3, x4]), T, tf)
    expected = [
        x1 * T / tf,
        x2 * x3**2 * T**3 / tf**4,
        x4 * T**4 / tf**3,
        np.sin(x2 * x4) * T**2 / tf**2,
        x3 * T / tf**2,
        x4 * T / tf,
        np.sin(x1) * np.sin(x4) * x2 * x3 * x4 * T,
        x2 * T**2 / tf**2,
    ]
    np.testing.assert_allclose(psi, expected, rtol=1e-14)


def test_paper_jacobian_realistic_state() -> None:
    """A flight-like state: large trigonometric arguments, so a small absolute step and a
    looser tolerance."""
    x0 = np.array([1000.0, 1500.0, 100.0, -75.0])
    t_go = 50.0
    _, jac, dpsi_dt = paper_regressor(x0, t_go, TF)
    fd = central_jacobian(lambda z: paper_regressor(z, t_go, TF)[0], x0, np.full(4, 1e-5))
    assert_rows_close(fd, jac, rtol=1e-4)
    h = 1e-5
    fd_t = (paper_regressor(x0, t_go - h, TF)[0] - paper_regressor(x0, t_go + h, TF)[0]) / (2 * h)
    assert_rows_close(fd_t[:, None], dpsi_dt[:, None], rtol=1e-4)


# ---------------------------------------------------------------------------------------------
# Project critic regressor: x = [rx, rz, vx, vz] at fixed mass
# ---------------------------------------------------------------------------------------------


def _obs(x: np.ndarray, t_s: float, mass: float) -> Observation:
    return Observation(t_s, np.array(x[:2], dtype=float), np.array(x[2:], dtype=float), mass)


# (state, t_go, mass, expected |y| regime per axis: "in" (|y| <= 0.9) or "out" (|y| >= 1.05))
CRITIC_STATES = [
    ([1000.0, 1500.0, 100.0, -75.0], 50.0, 56000.0, ("in", "in")),
    ([-1800.0, 1500.0, 100.0, -75.0], 42.0, 54000.0, ("in", "in")),
    ([120.0, 300.0, -20.0, -40.0], 20.0, 48000.0, ("in", "in")),
    ([800.0, 1500.0, 150.0, -75.0], 6.0, 50000.0, ("out", "out")),
    ([-3000.0, 200.0, 30.0, -90.0], 4.0, 45000.0, ("out", "out")),
    ([5.0, 400.0, 1.0, -20.0], 8.0, 52000.0, ("in", "out")),
    ([2500.0, 40.0, 10.0, 0.0], 9.0, 41000.0, ("out", "in")),
]


def _demand_ratio(obs: Observation, problem: GuidanceProblem, t_go: float) -> np.ndarray:
    zem, zev = zero_effort_errors(obs, problem, t_go)
    demand = 6.0 * zem / t_go**2 - 2.0 * zev / t_go
    return obs.mass_kg * demand / problem.thrust_max_n


def test_critic_states_cover_both_sides_of_the_knee(problem: GuidanceProblem) -> None:
    """The state list really does exercise |y| < y_c and |y| > y_c on each axis."""
    for x, t_go, mass, regime in CRITIC_STATES:
        y = np.abs(_demand_ratio(_obs(np.array(x), 0.0, mass), problem, t_go))
        for axis in range(2):
            if regime[axis] == "in":
                assert y[axis] <= 0.9, (x, t_go, y)
            else:
                assert y[axis] >= 1.05, (x, t_go, y)


Aim = tuple[tuple[float, float, float], float | None]
AIMS: list[Aim] = [((1.0, 0.0, 0.0), None), ((2.5, 5.0, 15.0), None), ((1.0, 0.0, 0.0), 0.6)]
"""(gain schedule, gate time as a fraction of t_go): no schedule; one whose ramp (t_go 5-15 s)
holds three of CRITIC_STATES; and aiming at a braking gate (a fixed one, moving velocity
included) 0.6 t_go ahead."""


def _gate(t_go: float, fraction: float | None) -> BrakingGate | None:
    if fraction is None:
        return None
    return BrakingGate(fraction * t_go, (1.0 - fraction) * t_go, 40.0, 350.0, -12.0, -30.0)


def _ahead(gate: BrakingGate | None, h: float) -> BrakingGate | None:
    """The same (fixed) gate seen ``h`` seconds later."""
    return None if gate is None else replace(gate, t_go_s=gate.t_go_s - h)


@pytest.mark.parametrize("aim", AIMS, ids=["k1", "k2.5", "gate"])
@pytest.mark.parametrize(("x", "t_go", "mass", "regime"), CRITIC_STATES)
def test_critic_jacobian_matches_finite_differences(
    problem: GuidanceProblem,
    x: list[float],
    t_go: float,
    mass: float,
    regime: tuple[str, str],
    aim: Aim,
) -> None:
    x0 = np.array(x)
    t_s = problem.tf_s - t_go
    schedule, gate = aim[0], _gate(t_go, aim[1])
    _, jac, _ = critic_regressor(_obs(x0, t_s, mass), problem, t_go, R_WEIGHTS, Y_C, schedule, gate)

    def psi(z: np.ndarray) -> np.ndarray:
        return critic_regressor(_obs(z, t_s, mass), problem, t_go, R_WEIGHTS, Y_C, schedule, gate)[
            0
        ]

    steps = 1e-6 * np.maximum(1.0, np.abs(x0))
    fd = central_jacobian(psi, x0, steps)
    assert jac.shape == (4, 4)
    assert_rows_close(fd, jac, rtol=1e-6)


@pytest.mark.parametrize("aim", AIMS, ids=["k1", "k2.5", "gate"])
@pytest.mark.parametrize(("x", "t_go", "mass", "regime"), CRITIC_STATES)
def test_critic_time_derivative_matches_finite_differences(
    problem: GuidanceProblem,
    x: list[float],
    t_go: float,
    mass: float,
    regime: tuple[str, str],
    aim: Aim,
) -> None:
    """Moving t by +h moves t_go (and the time to a fixed gate) by -h; the stamp t_s moves
    with it."""
    x0 = np.array(x)
    t_s = problem.tf_s - t_go
    obs = _obs(x0, t_s, mass)
    schedule, gate = aim[0], _gate(t_go, aim[1])
    _, _, dpsi_dt = critic_regressor(obs, problem, t_go, R_WEIGHTS, Y_C, schedule, gate)
    h = 1e-6 * max(1.0, t_go)
    ahead = critic_regressor(
        _obs(x0, t_s + h, mass), problem, t_go - h, R_WEIGHTS, Y_C, schedule, _ahead(gate, h)
    )[0]
    behind = critic_regressor(
        _obs(x0, t_s - h, mass), problem, t_go + h, R_WEIGHTS, Y_C, schedule, _ahead(gate, -h)
    )[0]
    fd = (ahead - behind) / (2.0 * h)
    assert_rows_close(fd[:, None], dpsi_dt[:, None], rtol=1e-6)


def test_critic_regressor_ignores_the_time_stamp(problem: GuidanceProblem) -> None:
    """t_go is the only time input; the observation's stamp does not enter."""
    x0 = np.array([300.0, 900.0, 40.0, -60.0])
    a = critic_regressor(_obs(x0, 0.0, 50000.0), problem, 17.0, R_WEIGHTS, Y_C)
    b = critic_regressor(_obs(x0, 33.0, 50000.0), problem, 17.0, R_WEIGHTS, Y_C)
    for left, right in zip(a, b, strict=True):
        np.testing.assert_array_equal(left, right)


def test_critic_velocity_gradient_gives_the_zemzev_command(problem: GuidanceProblem) -> None:
    """With W = 1 and |y| < y_c, eq. (23) on V = m^2 W^T psi returns the unsaturated
    ZEM/ZEV thrust m a exactly (the point of the inverse-saturation feature)."""
    from service.guidance.saturation import control_from_gradient

    x0 = np.array([-600.0, 1200.0, 80.0, -70.0])
    mass, t_go = 53000.0, 40.0
    obs = _obs(x0, problem.tf_s - t_go, mass)
    _, jac, _ = critic_regressor(obs, problem, t_go, R_WEIGHTS, Y_C)
    dv_dv = mass**2 * (jac[:, 2:].T @ np.ones(4))
    force, _ = control_from_gradient(dv_dv, mass, problem, R_WEIGHTS)
    y = _demand_ratio(obs, problem, t_go)
    assert np.all(np.abs(y) < Y_C)
    np.testing.assert_allclose(force, y * problem.thrust_max_n, rtol=1e-10)


@pytest.mark.parametrize("y_c", [0.9, 0.999])
def test_inverse_saturation_antiderivative_and_slope(y_c: float) -> None:
    """G' = g and g' = dg on both sides of the knee (away from it), g odd, G even."""
    ys = np.array([-3.0, -1.2, -0.5, -0.05, 0.0, 0.3, 0.7, 1.1, 2.5, 40.0])
    ys = ys[np.abs(np.abs(ys) - y_c) > 0.02]
    g, G, dg = inverse_saturation(ys, y_c)
    h = 1e-6
    gp, Gp, _ = inverse_saturation(ys + h, y_c)
    gm, Gm, _ = inverse_saturation(ys - h, y_c)
    np.testing.assert_allclose((Gp - Gm) / (2 * h), g, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose((gp - gm) / (2 * h), dg, rtol=1e-5, atol=1e-9)
    g_neg, G_neg, _ = inverse_saturation(-ys, y_c)
    np.testing.assert_allclose(g_neg, -g, rtol=1e-15)
    np.testing.assert_allclose(G_neg, G, rtol=1e-15)
    inside = np.abs(ys) <= y_c
    np.testing.assert_allclose(g[inside], np.arctanh(ys[inside]), rtol=1e-14)


def test_inverse_saturation_is_continuous_at_the_knee() -> None:
    y_c = 0.999
    eps = 1e-9
    g_lo, G_lo, _ = inverse_saturation(np.array([y_c - eps]), y_c)
    g_hi, G_hi, _ = inverse_saturation(np.array([y_c + eps]), y_c)
    assert abs(g_hi[0] - g_lo[0]) < 1e-5
    assert abs(G_hi[0] - G_lo[0]) < 1e-7


def test_critic_regressor_mass_dependence(
    problem: GuidanceProblem,
) -> None:
    """The saturation rows depend on mass (so 'fixed mass' is a real condition); the
    ZEM-ZEV rows do not."""
    x0 = np.array([800.0, 1500.0, 150.0, -75.0])
    a = critic_regressor(_obs(x0, 0.0, 50000.0), problem, 30.0, R_WEIGHTS, Y_C)[0]
    b = critic_regressor(_obs(x0, 0.0, 45000.0), problem, 30.0, R_WEIGHTS, Y_C)[0]
    assert not np.allclose(a[[0, 2]], b[[0, 2]])
    np.testing.assert_array_equal(a[[1, 3]], b[[1, 3]])  # the ZEM-ZEV rows carry no mass


@pytest.mark.parametrize(
    ("x", "t_go"),
    [
        ([-600.0, 1000.0, 20.0, -33.0], 30.0),
        ([-100.0, 200.0, 10.0, -20.0], 10.0),
        ([-10.0, 30.0, 3.0, -10.0], 3.0),
    ],
)
def test_scheduled_critic_gives_the_scheduled_command(
    problem: GuidanceProblem, x: list[float], t_go: float
) -> None:
    """With W = 1 and |y| < y_c the scheduled critic commands m (k a_zz + (k - 1) g): a gain k
    on the correction of the zero-effort errors, gravity carried as it is."""
    from service.guidance.critic import scheduled_gain
    from service.guidance.saturation import control_from_gradient

    schedule = (2.5, 5.0, 15.0)
    x0 = np.array(x)
    mass = 50000.0
    obs = _obs(x0, problem.tf_s - t_go, mass)
    _, jac, _ = critic_regressor(obs, problem, t_go, R_WEIGHTS, Y_C, schedule)
    dv_dv = mass**2 * (jac[:, 2:].T @ np.ones(4))
    force, _ = control_from_gradient(dv_dv, mass, problem, R_WEIGHTS)
    k, _ = scheduled_gain(t_go, schedule)
    assert k == {30.0: 2.5, 10.0: 1.75, 3.0: 1.0}[t_go]
    gravity = np.array([0.0, -problem.gravity_m_s2])
    y = k * _demand_ratio(obs, problem, t_go) + (k - 1.0) * mass * gravity / problem.thrust_max_n
    assert np.all(np.abs(y) < Y_C)
    np.testing.assert_allclose(force, y * problem.thrust_max_n, rtol=1e-10)
