"""The step from eq. (14) to eq. (17): at u* = -F tanh(phi),
dV/dx B u* + U(u*) = sum_i F_i,max^2 R_i ln(1 - tanh^2 phi_i)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.guidance.problem import GuidanceProblem
from service.guidance.saturation import (
    control_from_gradient,
    input_cost,
    log_one_minus_tanh_sq,
    minimised_input_term,
)
from sim_vehicle.closed_loop import guidance_problem
from sim_vehicle.scenario import load_scenario

PHI_MAX = 5.0
_SCENARIO = load_scenario()
PROBLEM: GuidanceProblem = guidance_problem(_SCENARIO.vehicle, _SCENARIO.mission)
DRY = PROBLEM.dry_mass_kg
WET = _SCENARIO.vehicle.wet_mass_kg

r_weight = st.floats(0.05, 5.0)
mass = st.floats(DRY, WET)
unit = st.floats(-1.0, 1.0)


def hamiltonian_input_part(dv_dv: np.ndarray, m: float, u: np.ndarray, R: np.ndarray) -> float:
    """dV/dx B u + U(u), with B^T dV/dx = dV/dv / m."""
    return float((dv_dv / m) @ u) + input_cost(u, PROBLEM, R)


def _dv_dv(fx: float, fz: float, R: np.ndarray) -> np.ndarray:
    """dV/dv spanning |phi| <= PHI_MAX at every mass in [dry, wet]."""
    bound = PHI_MAX * 2.0 * R * PROBLEM.thrust_max_n * DRY
    return np.array([fx, fz]) * bound


@settings(max_examples=300, deadline=None)
@given(fx=unit, fz=unit, m=mass, rx=r_weight, rz=r_weight)
def test_minimised_input_term_equals_hamiltonian_at_optimum(
    fx: float, fz: float, m: float, rx: float, rz: float
) -> None:
    R = np.array([rx, rz])
    dv_dv = _dv_dv(fx, fz, R)
    u, phi = control_from_gradient(dv_dv, m, PROBLEM, R)
    assert np.all(np.abs(phi) <= PHI_MAX * (1 + 1e-12))
    direct = float((dv_dv / m) @ u)
    cost = input_cost(u, PROBLEM, R)
    lhs = direct + cost
    rhs = minimised_input_term(phi, PROBLEM, R)
    fmax = PROBLEM.thrust_max_n
    # The two terms nearly cancel, so the tolerance is relative to their size. The closed form
    # is accurate to a few ulps of ln 2 in absolute terms only (it cancels for tiny phi), hence
    # the F^2 R-scaled floor.
    floor = 1e-14 * float(np.sum(fmax**2 * R))
    assert lhs == pytest.approx(rhs, rel=1e-9, abs=1e-9 * (abs(direct) + abs(cost)) + floor)
    # and the closed form written out independently
    closed = float(np.sum(fmax**2 * R * np.log(1.0 - np.tanh(phi) ** 2)))
    assert rhs == pytest.approx(closed, rel=1e-9, abs=floor)
    assert rhs <= 0.0


@settings(max_examples=200, deadline=None)
@given(
    fx=unit,
    fz=unit,
    m=mass,
    rx=r_weight,
    rz=r_weight,
    dx=st.floats(-0.5, 0.5),
    dz=st.floats(-0.5, 0.5),
)
def test_tanh_control_minimises_the_input_hamiltonian(
    fx: float, fz: float, m: float, rx: float, rz: float, dx: float, dz: float
) -> None:
    """u* is the minimiser over the open box: any other admissible u does no better."""
    R = np.array([rx, rz])
    dv_dv = _dv_dv(fx, fz, R)
    u_star, _ = control_from_gradient(dv_dv, m, PROBLEM, R)
    fmax = PROBLEM.thrust_max_n
    other = np.clip(u_star + np.array([dx, dz]) * fmax, -0.999 * fmax, 0.999 * fmax)
    h_star = hamiltonian_input_part(dv_dv, m, u_star, R)
    h_other = hamiltonian_input_part(dv_dv, m, other, R)
    scale = float(np.sum(fmax**2 * R))
    assert h_star <= h_other + 1e-9 * scale


@settings(max_examples=200, deadline=None)
@given(fx=st.floats(-1e12, 1e12), fz=st.floats(-1e12, 1e12), m=mass)
def test_control_from_gradient_is_inside_the_box(fx: float, fz: float, m: float) -> None:
    R = np.array([0.5, 0.8])
    u, phi = control_from_gradient(np.array([fx, fz]), m, PROBLEM, R)
    fmax = PROBLEM.thrust_max_n
    assert np.all(np.isfinite(u))
    assert np.all(np.abs(u) <= fmax)
    np.testing.assert_allclose(phi, np.array([fx, fz]) / m / (2.0 * R * fmax), rtol=1e-15)
    # sign convention of eq. (23): thrust opposes the value gradient
    assert np.all(np.sign(u) * np.sign(phi) <= 0)


def test_input_cost_zero_at_zero_and_positive_elsewhere() -> None:
    R = np.array([0.5, 0.8])
    assert input_cost(np.zeros(2), PROBLEM, R) == 0.0
    fmax = PROBLEM.thrust_max_n
    for frac in (1e-3, 0.3, 0.9, 0.999999):
        for sign in (-1.0, 1.0):
            u = sign * frac * fmax
            assert input_cost(u, PROBLEM, R) > 0.0
    # at the box edge the clamp keeps it large but finite
    edge = input_cost(fmax, PROBLEM, R)
    assert np.isfinite(edge)
    assert edge > input_cost(0.999999 * fmax, PROBLEM, R)


def test_input_cost_small_u_is_quadratic() -> None:
    """U(u) ~ sum R_i u_i^2 for |u| << F: the quadratic cost it saturates."""
    R = np.array([0.5, 0.8])
    u = np.array([3.0e3, -1.0e3])
    assert input_cost(u, PROBLEM, R) == pytest.approx(float(np.sum(R * u**2)), rel=1e-5)


@settings(max_examples=300, deadline=None)
@given(phi=st.floats(-PHI_MAX, PHI_MAX))
def test_log_one_minus_tanh_sq_matches_naive(phi: float) -> None:
    got = float(log_one_minus_tanh_sq(np.array([phi]))[0])
    naive = float(np.log(1.0 - np.tanh(phi) ** 2))
    assert got == pytest.approx(naive, rel=1e-9, abs=1e-15)
    assert got == pytest.approx(-2.0 * float(np.log(np.cosh(phi))), rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("phi", [30.0, 400.0, 1e5, 1e150, 1e300, 8e307])
def test_log_one_minus_tanh_sq_is_finite_for_huge_phi(phi: float) -> None:
    vals = log_one_minus_tanh_sq(np.array([phi, -phi]))
    assert np.all(np.isfinite(vals))
    assert vals[0] == vals[1]
    expected = -2.0 * (phi - np.log(2.0))
    np.testing.assert_allclose(vals, expected, rtol=1e-12)


def test_log_one_minus_tanh_sq_at_zero() -> None:
    assert float(log_one_minus_tanh_sq(np.array([0.0]))[0]) == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("phi", [1e-2, 1e-4, 1e-6, 1e-8, 1e-11])
def test_log_one_minus_tanh_sq_small_phi_absolute_accuracy(phi: float) -> None:
    """For small phi the formula is accurate in absolute, not relative, terms: the exact value
    is -ln(1 + sinh^2 phi) ~ -phi^2."""
    got = float(log_one_minus_tanh_sq(np.array([phi]))[0])
    exact = -float(np.log1p(np.sinh(phi) ** 2))
    assert abs(got - exact) <= 1e-15
    assert got <= 0.0


def test_minimised_input_term_finite_for_huge_phi() -> None:
    R = np.array([0.5, 0.8])
    val = minimised_input_term(np.array([1e200, -1e250]), PROBLEM, R)
    assert np.isfinite(val)
    assert val < 0.0
