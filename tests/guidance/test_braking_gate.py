"""The braking gate: a coast from the present state reaches it, and its burn lands at tf."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.guidance import make_law
from service.guidance.braking_gate import (
    braking_gate,
    coasting_fraction,
    gate_errors,
    least_gated_fraction,
)
from service.guidance.critic import Critic
from service.guidance.problem import GuidanceProblem, Observation
from sim_vehicle.closed_loop import guidance_problem, ic_rng, observation_of
from sim_vehicle.lander import Lander
from sim_vehicle.scenario import load_scenario

SCENARIO = load_scenario()
PROBLEM: GuidanceProblem = guidance_problem(SCENARIO.vehicle, SCENARIO.mission)
G0 = PROBLEM.gravity_m_s2


@st.composite
def descents(draw: st.DrawFn) -> tuple[Observation, float, float]:
    """A state above the landing height, a time to go and a burn fraction."""
    r = np.array([draw(st.floats(-3e3, 3e3)), draw(st.floats(1.0, 3e3))])
    v = np.array([draw(st.floats(-200.0, 200.0)), draw(st.floats(-150.0, 50.0))])
    mass = draw(st.floats(PROBLEM.dry_mass_kg, SCENARIO.vehicle.wet_mass_kg))
    return Observation(0.0, r, v, mass), draw(st.floats(1.0, 80.0)), draw(st.floats(0.3, 1.0))


@settings(max_examples=300, deadline=None)
@given(case=descents())
def test_a_coast_reaches_the_gate_and_its_burn_lands_at_tf(
    case: tuple[Observation, float, float],
) -> None:
    obs, t_go, kappa = case
    gate = braking_gate(obs, PROBLEM, t_go, kappa)
    if not gate.valid:
        return
    tau, t_gate = gate.burn_s, gate.t_go_s
    assert 0.0 < tau < t_go
    assert math.isclose(t_gate + tau, t_go, rel_tol=1e-12)
    x, z = obs.r_m
    # vertical: free fall from z with the speed v_g + g0 T_g arrives at (z_g, v_g) ...
    v_coast = gate.vz_m_s + G0 * t_gate
    arrive = z + v_coast * t_gate - 0.5 * G0 * t_gate**2
    scale = max(1.0, abs(z), G0 * t_go**2)
    assert abs(arrive - gate.z_m) <= 1e-9 * scale
    # ... and a burn of net n = kappa F_z,max / m - g0 for tau stops at zf
    net = kappa * PROBLEM.fz_max_n / obs.mass_kg - G0
    assert abs(gate.vz_m_s + net * tau) <= 1e-9 * max(1.0, net * tau)
    assert abs(gate.z_m + gate.vz_m_s * tau + 0.5 * net * tau**2 - PROBLEM.zf_m) <= 1e-9 * scale
    # horizontal: the coast speed reaches x_g, and braking it uniformly to rest over tau ends at x*
    assert abs(x + gate.vx_m_s * t_gate - gate.x_m) <= 1e-9 * max(1.0, abs(x))
    assert abs(gate.x_m + 0.5 * gate.vx_m_s * tau - PROBLEM.target_x_m) <= 1e-9 * max(1.0, abs(x))


def test_no_gate_when_the_burn_cannot_stop_the_fall() -> None:
    """From 1500 m with 50 s to go, a burn of 0.55 F_z,max at full mass leaves no coast
    (the root is complex); 0.65 does."""
    obs = Observation(0.0, np.array([0.0, 1500.0]), np.array([0.0, -75.0]), 56000.0)
    assert not braking_gate(obs, PROBLEM, 50.0, 0.55).valid
    assert braking_gate(obs, PROBLEM, 50.0, 0.65).valid


def test_zero_effort_errors_vanish_on_the_coast_to_the_gate() -> None:
    obs = Observation(0.0, np.array([900.0, 1400.0]), np.array([60.0, -70.0]), 54000.0)
    gate = braking_gate(obs, PROBLEM, 45.0, 0.65)
    assert gate.valid
    T = gate.t_go_s
    # the state from which zero thrust arrives at the gate: the gate flown backwards in free fall
    v = np.array([gate.vx_m_s, gate.vz_m_s + G0 * T])
    r = np.array([gate.x_m - v[0] * T, gate.z_m - v[1] * T + 0.5 * G0 * T**2])
    errors = gate_errors(Observation(0.0, r, v, obs.mass_kg), PROBLEM, gate)
    np.testing.assert_allclose(errors, 0.0, atol=1e-9)
    # away from it, ZEV is the velocity offset and ZEM the offset at the gate time
    moved = Observation(0.0, r + np.array([5.0, -3.0]), v + np.array([1.0, 2.0]), obs.mass_kg)
    off = gate_errors(moved, PROBLEM, gate)
    np.testing.assert_allclose(off, [-5.0 - T, 3.0 - 2.0 * T, -1.0, -2.0], atol=1e-9)


@pytest.mark.parametrize(("case_id", "ic"), [(1, 0), (3, 19)])
def test_critic_aims_at_the_gate_then_the_target_and_learns_only_then(
    case_id: int, ic: int
) -> None:
    """The switch to the target happens once and is latched; the weights stay at their start
    while the aim is the moving gate and adapt afterwards."""
    lander = Lander(
        SCENARIO.vehicle,
        SCENARIO.mission,
        SCENARIO.disturbance,
        SCENARIO.case(case_id).initial_states[ic],
        ic_rng(0, case_id, ic),
    )
    law = Critic()
    obs = observation_of(lander.report())
    state = law.reset(PROBLEM, obs)
    phases, weights = [], []
    while not lander.done:
        state, force, info = law.step(state, obs, PROBLEM)
        phases.append(bool(state.braking[0]))  # a batch of one vehicle
        assert info.weights is not None
        weights.append(info.weights)
        lander.step(force, info.weights)
        obs = observation_of(lander.report())
    switch = phases.index(True)
    assert 50 < switch < len(phases) - 50  # a gate phase and a braking phase, both long
    assert all(phases[switch:])  # latched
    np.testing.assert_array_equal(weights[switch], np.ones(4))
    assert not np.array_equal(weights[-1], np.ones(4))


def test_the_gate_and_the_gain_schedule_are_alternatives() -> None:
    from pdg_errors import ConfigError
    from service.guidance import make_law

    with pytest.raises(ConfigError, match="alternatives"):
        make_law("critic", gain_schedule=[4.0, 10.0, 25.0])
    with pytest.raises(ConfigError, match="braking_gate"):
        make_law("critic", braking_gate=1.5)
    scheduled = make_law("critic", braking_gate=None, gain_schedule=[4.0, 10.0, 25.0])
    assert isinstance(scheduled, Critic)
    assert scheduled.braking_gate is None


def _first_step_extra(law: Critic, problem: GuidanceProblem, obs: Observation) -> dict:
    state = law.reset(problem, obs)
    _, force, info = law.step(state, obs, problem)
    assert np.all(np.isfinite(force))
    assert np.all(np.abs(force) <= problem.thrust_max_n)
    return info.extra


@pytest.mark.timeout(30)
def test_the_burn_fraction_comes_from_the_announcement_and_the_first_state() -> None:
    """kappa = kappa_0 + b (1 - kappa_0)^2 above the least gated fraction kappa_0 when the
    lander is faster than a coast into the gate; a vehicle with less thrust burns a larger share
    of its box but keeps the larger part of a smaller margin."""
    law = Critic()
    obs = Observation(0.0, np.array([0.0, 1500.0]), np.array([100.0, -75.0]), 56000.0)
    heavy = GuidanceProblem(**{**PROBLEM.__dict__, "fz_max_n": 0.35e6})
    kappas = []
    for problem in (PROBLEM, heavy):
        least = float(least_gated_fraction(1500.0, 56000.0, problem.tf_s, problem))
        assert math.isnan(float(coasting_fraction(1500.0, -75.0, 56000.0, 50.0, problem)))
        extra = _first_step_extra(law, problem, obs)
        assert not extra["no_gate"]
        kappa = extra["burn_fraction"]
        assert kappa == pytest.approx(least + law.braking_gate * (1.0 - least) ** 2)
        assert least < kappa < 1.0
        kappas.append((least, kappa))
    (paper_least, paper_kappa), (heavy_least, heavy_kappa) = kappas
    assert heavy_kappa > paper_kappa
    assert 1.0 - heavy_kappa < 1.0 - paper_kappa
    assert (heavy_kappa - heavy_least) / (1 - heavy_least) < (paper_kappa - paper_least) / (
        1 - paper_least
    )


@pytest.mark.timeout(30)
def test_a_slow_lander_raises_its_burn_toward_a_coast_only_gate() -> None:
    """Slower than the gate needs (35 s to go from 1.5 km at 20 m/s): the burn is raised toward
    the fraction a coast alone reaches, by at most half of what is left above it."""
    law = Critic()
    problem = GuidanceProblem(**{**PROBLEM.__dict__, "tf_s": 35.0})
    least = float(least_gated_fraction(1500.0, 56000.0, 35.0, problem))
    base = least + law.braking_gate * (1.0 - least) ** 2
    for vz, raised in ((-20.0, True), (-60.0, False)):
        coasting = float(coasting_fraction(1500.0, vz, 56000.0, 35.0, problem))
        assert (coasting > base) is raised
        obs = Observation(0.0, np.array([0.0, 1500.0]), np.array([0.0, vz]), 56000.0)
        kappa = _first_step_extra(law, problem, obs)["burn_fraction"]
        ceiling = base + law.coast_raise * (1.0 - base)
        assert kappa == pytest.approx(min(coasting, ceiling) if raised else base)


@pytest.mark.timeout(30)
def test_no_gate_at_any_thrust_is_reported_and_the_command_stays_in_the_box() -> None:
    """1.5 km with 15 s to go: kappa_0 > 1, no braking gate exists at any thrust; the law aims
    at the target and reports no_gate."""
    short = GuidanceProblem(**{**PROBLEM.__dict__, "tf_s": 15.0})
    obs = Observation(0.0, np.array([0.0, 1500.0]), np.array([100.0, -75.0]), 56000.0)
    assert float(least_gated_fraction(1500.0, 56000.0, 15.0, short)) > 1.0
    extra = _first_step_extra(Critic(), short, obs)
    assert extra["no_gate"]
    assert math.isnan(extra["burn_fraction"])


@pytest.mark.timeout(60)
def test_frozen_weights_stay_at_their_start_and_the_residual_is_still_reported() -> None:
    ic = SCENARIO.case(1).initial_states[0]
    for adapt in (True, False):
        law = make_law("critic", adapt=adapt)
        lander = Lander(
            SCENARIO.vehicle, SCENARIO.mission, SCENARIO.disturbance, ic, ic_rng(0, 1, 0)
        )
        obs = observation_of(lander.report())
        state = law.reset(PROBLEM, obs)
        weights, residuals = [], []
        while not lander.done:
            state, force, info = law.step(state, obs, PROBLEM)
            weights.append(info.weights)
            residuals.append(info.residual)
            lander.step(force, info.weights)
            obs = observation_of(lander.report())
        assert lander.outcome().landed
        assert any(r is not None for r in residuals)
        moved = not all(np.array_equal(w, np.ones(4)) for w in weights)
        assert moved is adapt
