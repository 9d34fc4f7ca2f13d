"""The plain-float guidance kernels are bit-identical to the straightforward array formulation.

``critic``, ``critic-cone`` and their helpers run their per-step arithmetic on Python floats and
call numpy only where its own result has to be reproduced (transcendentals, BLAS products, the
eigen-decomposition). Equality here is exact, not approximate: behind the cone filter the
estimate d_hat feeds each command back into the next, which amplifies a difference in the last
bit of one command into a visibly different descent. The references below are the array forms
the laws were first written in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.guidance.adaptive import AdaptiveState, adapt
from service.guidance.braking_gate import BrakingGate
from service.guidance.cone_filter import (
    ConeFilter,
    CriticCone,
    _dot2_at_least,
    project_to_box_halfplane,
)
from service.guidance.constraints import glide_slope_margin_m, state_barrier
from service.guidance.critic import Critic, CriticState, critic_regressor, inverse_saturation
from service.guidance.estimation import DISTURBANCE_BOUND_M_S2, estimate_disturbance
from service.guidance.problem import GuidanceProblem, Observation, StepInfo, time_to_go_s
from service.guidance.saturation import control_from_gradient, input_cost
from service.guidance.zemzev import zero_effort_errors
from sim_vehicle.closed_loop import guidance_problem, ic_rng, observation_of
from sim_vehicle.lander import Lander
from sim_vehicle.scenario import load_scenario

SCENARIO = load_scenario()
PROBLEM: GuidanceProblem = guidance_problem(SCENARIO.vehicle, SCENARIO.mission)
DRY, WET = PROBLEM.dry_mass_kg, SCENARIO.vehicle.wet_mass_kg
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")  # overflow at absurd inputs

# ---------------------------------------------------------------------------------------------
# reference array forms
# ---------------------------------------------------------------------------------------------


def ref_adapt(
    state: AdaptiveState,
    xi: np.ndarray,
    theta: float,
    dt_s: float,
    cl: float,
    gain: np.ndarray,
    integrator: str = "implicit-euler",
) -> AdaptiveState:
    if dt_s <= 0.0 or not (np.all(np.isfinite(xi)) and math.isfinite(theta)):
        return state
    decay = math.exp(-cl * dt_s)
    blend = (1.0 - decay) / cl
    eta1 = decay * state.eta1 + blend * np.outer(xi, xi)
    eta2 = decay * state.eta2 + blend * xi * theta
    w = state.weights
    with np.errstate(all="ignore"):
        if integrator == "implicit-euler":
            s = np.sqrt(gain)
            lam, vec = np.linalg.eigh(dt_s * (s[:, None] * eta1 * s[None, :]))
            rhs = (w - dt_s * gain * eta2) / s
            w_next = s * (vec @ ((vec.T @ rhs) / (1.0 + np.maximum(lam, 0.0))))
        else:
            w_next = w - dt_s * gain * (eta1 @ w + eta2)
    finite = np.all(np.isfinite(eta1)) and np.all(np.isfinite(eta2))
    if not (finite and np.all(np.isfinite(w_next))):
        return state
    return AdaptiveState(eta1, eta2, w_next)


def ref_control(
    dv_dv: np.ndarray, m: float, r_weights: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    fmax = PROBLEM.thrust_max_n
    phi = (dv_dv / m) / (2.0 * r_weights * fmax)
    return -fmax * np.tanh(phi), phi


def ref_input_cost(u: np.ndarray, r_weights: np.ndarray) -> float:
    fmax = PROBLEM.thrust_max_n
    s = np.clip(u / fmax, -1.0 + 1e-12, 1.0 - 1e-12)
    return float(np.sum(r_weights * fmax**2 * (2.0 * s * np.arctanh(s) + np.log1p(-(s**2)))))


def ref_disturbance(
    previous: Observation | None, current: Observation, last_force_n: np.ndarray
) -> np.ndarray:
    if previous is None or current.t_s <= previous.t_s:
        return np.zeros(2)
    dt = current.t_s - previous.t_s
    mass = 0.5 * (current.mass_kg + previous.mass_kg)
    accel = (current.v_m_s - previous.v_m_s) / dt
    d_hat = np.asarray(accel - last_force_n / mass - PROBLEM.gravity_vector_m_s2, dtype=float)
    return np.clip(d_hat, -DISTURBANCE_BOUND_M_S2, DISTURBANCE_BOUND_M_S2)


def ref_barrier(r_m: np.ndarray, sigma1: float, sigma2: float, floor_m: float) -> float:
    cone = max(glide_slope_margin_m(r_m, PROBLEM), floor_m)
    height = max(float(r_m[1]) - PROBLEM.zf_m, floor_m)
    return sigma1 / cone + sigma2 / height


def ref_gain(t_go: float, schedule: tuple[float, float, float]) -> tuple[float, float]:
    k0, t_lo, t_hi = schedule
    if k0 == 1.0 or t_go <= t_lo:
        return 1.0, 0.0
    if t_go >= t_hi:
        return k0, 0.0
    return 1.0 + (k0 - 1.0) / (t_hi - t_lo) * (t_go - t_lo), -(k0 - 1.0) / (t_hi - t_lo)


def ref_regressor(
    obs: Observation,
    t_go_s: float,
    r_weights: np.ndarray,
    y_c: float,
    schedule: tuple[float, float, float] = (1.0, 0.0, 0.0),
    gate: BrakingGate | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    g_vec, m, fmax = PROBLEM.gravity_vector_m_s2, obs.mass_kg, PROBLEM.thrust_max_n
    if gate is None:
        T, v_aim = t_go_s, np.zeros(2)
        zem, zev = zero_effort_errors(obs, PROBLEM, T)
    else:
        T, v_aim = gate.t_go_s, np.array([gate.vx_m_s, gate.vz_m_s])
        zem = np.array([gate.x_m, gate.z_m]) - (obs.r_m + obs.v_m_s * T + 0.5 * g_vec * T**2)
        zev = v_aim - (obs.v_m_s + g_vec * T)
    k, dk = ref_gain(t_go_s, schedule)
    a_zz = 6.0 * zem / T**2 - 2.0 * zev / T
    demand = a_zz if k == 1.0 else k * a_zz + (k - 1.0) * g_vec
    d_demand_dt = 12.0 * zem / T**3 - 8.0 * zev / T**2 - 2.0 * g_vec / T + 6.0 * v_aim / T**2
    g, G, _ = inverse_saturation(m * demand / fmax, y_c)
    q = zem - T * zev
    psi, jac, dpsi_dt = np.zeros(4), np.zeros((4, 4)), np.zeros(4)
    for i in range(2):
        R, F = r_weights[i], fmax[i]
        a, h = 2 * i, 2 * i + 1
        scale = R * F**2 / (2.0 * m**2)
        psi[a] = scale * T * G[i]
        dpsi_dy = scale * T * g[i]
        jac[a, i] = dpsi_dy * (m / F) * (-6.0 / T**2)
        jac[a, 2 + i] = dpsi_dy * (m / F) * (-4.0 / T)
        dpsi_dt[a] = -scale * G[i] + dpsi_dy * (m / F) * d_demand_dt[i]
        if k != 1.0 or dk != 0.0:  # the scheduled demand, and psi_a / k
            rate = k * d_demand_dt[i] + dk * (a_zz[i] + g_vec[i])
            dpsi_dt[a] = (-scale * G[i] + dpsi_dy * (m / F) * rate) / k - dk * psi[a] / k**2
            psi[a] = psi[a] / k
        psi[h] = 3.0 * R * q[i] ** 2 / T**3
        jac[h, i] = -6.0 * R * q[i] / T**3
        dpsi_dt[h] = (
            3.0
            * R
            * (
                -2.0 * q[i] * g_vec[i] * T / T**3
                + 3.0 * q[i] ** 2 / T**4
                + 2.0 * q[i] * v_aim[i] / T**3
            )
        )
    return psi, jac, dpsi_dt


def ref_constraint(
    cone: ConeFilter, obs: Observation, d_hat: np.ndarray
) -> tuple[np.ndarray, float, float]:
    t = PROBLEM.tan_glide_slope
    dx = float(obs.r_m[0]) - PROBLEM.target_x_m
    s = math.copysign(1.0, dx) if dx != 0.0 else math.copysign(1.0, float(obs.v_m_s[0]))
    c = np.array([-s, t])
    m = obs.mass_kg
    h = glide_slope_margin_m(obs.r_m, PROBLEM)
    h_dot = t * float(obs.v_m_s[1]) - s * float(obs.v_m_s[0])
    drift = t * (float(d_hat[1]) - PROBLEM.gravity_m_s2) - s * float(d_hat[0])
    best = float(np.abs(c) @ PROBLEM.thrust_max_n) / m + drift
    a_b = max(cone.braking_fraction * best, 1e-6)
    root = math.sqrt(2.0 * a_b * max(h + cone.slack_m, 0.0))
    required = -cone.alpha_per_s * (h_dot + root)
    if root > 1e-9 and h_dot < 0.0:
        required -= a_b * h_dot / root
    return c, m * (required - drift), h


def ref_project(
    u0: np.ndarray, c: np.ndarray, b: float, fmax: np.ndarray
) -> tuple[np.ndarray, bool]:
    u0 = np.clip(u0, -fmax, fmax)
    if float(c @ u0) >= b:
        return u0, True
    a = c * fmax
    y0 = u0 / fmax
    candidates = [y0 + (b - float(a @ y0)) / float(a @ a) * a]
    for i in range(2):
        j = 1 - i
        if abs(a[j]) > 1e-300:
            for edge in (-1.0, 1.0):
                y = np.empty(2)
                y[i] = edge
                y[j] = (b - a[i] * edge) / a[j]
                candidates.append(y)
    best: np.ndarray | None = None
    for y in candidates:
        if np.all(np.abs(y) <= 1.0 + 1e-12) and (
            best is None or np.sum((y - y0) ** 2) < np.sum((best - y0) ** 2)
        ):
            best = y
    if best is None:
        return np.sign(a) * fmax, False
    return np.clip(best, -1.0, 1.0) * fmax, True


@dataclass(frozen=True)
class RefCritic(Critic):
    """``Critic`` as first written, on arrays."""

    name: ClassVar[str] = "ref-critic"

    def step(
        self, state: CriticState, observation: Observation, problem: GuidanceProblem
    ) -> tuple[CriticState, np.ndarray, StepInfo]:
        R = np.array(self.r_weights)
        d_hat = ref_disturbance(state.previous, observation, state.last_force_n)
        adaptive, residual, previous = state.adaptive, None, state.previous
        t_go = time_to_go_s(problem, observation.t_s, self.t_go_floor_s)
        gate = self.gate_for(state, observation, problem, t_go)
        learning = self.braking_gate is None or state.braking  # the aim is fixed
        if previous is not None and state.previous_regressor is not None and learning:
            jac, dpsi_dt = state.previous_regressor
            m = previous.mass_kg
            w = problem.gravity_vector_m_s2 + (d_hat if self.w_source == "estimated" else 0.0)
            xi = dpsi_dt + jac @ np.concatenate([previous.v_m_s, state.last_force_n / m + w])
            barrier = ref_barrier(previous.r_m, self.sigma1, self.sigma2, self.barrier_floor_m)
            theta = (barrier + ref_input_cost(state.last_force_n, R)) / m**2
            scale = np.sqrt(1.0 + xi @ xi)
            stepped = ref_adapt(
                adaptive,
                xi / scale,
                theta / scale,
                observation.t_s - previous.t_s,
                self.cl,
                np.full(4, self.gain),
                self.integrator,
            )
            weights = np.clip(stepped.weights, self.w_min, self.w_max)
            adaptive = AdaptiveState(stepped.eta1, stepped.eta2, weights)
            residual = float(state.adaptive.weights @ xi + theta)
        _, jac, dpsi_dt = ref_regressor(observation, t_go, R, self.y_c, self.gain_schedule, gate)
        m = observation.mass_kg
        force, _ = ref_control(m**2 * (jac[:, 2:].T @ adaptive.weights), m, R)
        info = StepInfo(adaptive.weights.copy(), residual, d_hat)
        braking = self.braking_gate is not None and gate is None
        return CriticState(adaptive, observation, force, (jac, dpsi_dt), braking), force, info


@dataclass(frozen=True)
class RefCriticCone:
    """``CriticCone`` as first written, around ``RefCritic``."""

    inner: Any = field(default_factory=RefCritic)
    cone: ConeFilter = field(default_factory=ConeFilter)

    def reset(self, problem: GuidanceProblem, observation: Observation) -> Any:
        return (self.inner.reset(problem, observation), None, np.zeros(2))

    def step(self, state: Any, observation: Observation, problem: GuidanceProblem) -> Any:
        inner_state, previous, last_force = state
        inner_state, u0, info = self.inner.step(inner_state, observation, problem)
        d_hat = ref_disturbance(previous, observation, last_force)
        c, b, h = ref_constraint(self.cone, observation, d_hat)
        fmax = problem.thrust_max_n
        force, feasible = ref_project(np.asarray(u0, dtype=float), c, b, fmax)
        inner_state = replace(inner_state, last_force_n=force)
        active = bool(np.any(force != np.clip(u0, -fmax, fmax)))
        extra = {"cone_margin_m": h, "filter_active": active, "filter_feasible": feasible}
        return (inner_state, observation, force), force, replace(info, extra=extra)


# ---------------------------------------------------------------------------------------------
# the weight law
# ---------------------------------------------------------------------------------------------


@st.composite
def adaptive_cases(draw: st.DrawFn) -> tuple[Any, ...]:
    """States with rank-deficient, badly scaled eta1 (sums of a few outer products), forcing
    from tiny to absurd, and the gains, steps and integrators the laws can be given."""
    n = draw(st.sampled_from([4, 4, 4, 8, 3]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    rank = draw(st.integers(0, n))
    vectors = rng.normal(size=(rank, n)) * 10.0 ** rng.uniform(-8, 8, size=(rank, 1))
    eta1 = (vectors.T @ vectors) * 10.0 ** draw(st.integers(-12, 12))
    eta2 = rng.normal(size=n) * 10.0 ** draw(st.integers(-12, 12))
    weights = rng.uniform(-2.0, 2.0, size=n)
    xi = rng.normal(size=n) * 10.0 ** draw(st.sampled_from([-300, -12, -3, 0, 0, 3, 12, 160]))
    if draw(st.booleans()):  # normalised, as the project critic feeds it
        xi = xi / math.sqrt(1.0 + float(xi @ xi))
    theta = draw(st.sampled_from([0.0, 1e-9, 0.3, -4.0, 1e12, 1e200, math.inf, math.nan]))
    gain = draw(
        st.sampled_from(
            [np.full(n, 0.05), np.full(n, 1.0), np.full(n, 3.0), rng.uniform(0.01, 2.0, n)]
        )
    )
    dt = draw(st.sampled_from([0.1, 1e-6, 2.0, 30.0, 0.0, -0.1]))
    cl = draw(st.sampled_from([0.1, 1.0, 1e-3, 10.0]))
    integrator = draw(st.sampled_from(["implicit-euler", "implicit-euler", "explicit-euler"]))
    return AdaptiveState(eta1, eta2, weights), xi, theta, dt, cl, gain, integrator


def _same_state(a: AdaptiveState, b: AdaptiveState) -> bool:
    return all(
        np.array_equal(x, y, equal_nan=True)
        for x, y in ((a.eta1, b.eta1), (a.eta2, b.eta2), (a.weights, b.weights))
    )


@settings(max_examples=400, deadline=None)
@given(case=adaptive_cases())
def test_adapt_is_bit_identical_to_the_array_form(case: tuple[Any, ...]) -> None:
    state, xi, theta, dt, cl, gain, integrator = case
    try:
        expected = ref_adapt(state, xi, theta, dt, cl, gain, integrator)
    except np.linalg.LinAlgError:  # eigh of an overflowed eta1 raised; now the sample is skipped
        skipped = adapt(state, xi, theta, dt, cl, gain, integrator)
        assert np.array_equal(skipped.weights, state.weights)
        return
    got = adapt(state, xi, theta, dt, cl, gain, integrator)
    assert _same_state(got, expected)
    if np.all(gain == gain[0]):  # the same gain given as one float
        assert _same_state(adapt(state, xi, theta, dt, cl, float(gain[0]), integrator), expected)
    bounded = adapt(state, xi, theta, dt, cl, gain, integrator, (0.98, 1.1))
    clipped = AdaptiveState(expected.eta1, expected.eta2, np.clip(expected.weights, 0.98, 1.1))
    assert _same_state(bounded, clipped)


@settings(max_examples=300, deadline=None)
@given(case=adaptive_cases())
def test_implicit_step_solves_its_system(case: tuple[Any, ...]) -> None:
    """(I + dt M eta1) W' = W - dt M eta2 holds to rounding of the well-scaled system, however
    rank-deficient or badly scaled eta1 is (eta1 is symmetric PSD here)."""
    state, xi, theta, dt, cl, gain, _ = case
    try:
        new = adapt(state, xi, theta, dt, cl, gain)
    except np.linalg.LinAlgError:
        return
    if new is state:
        return
    s = np.sqrt(gain)
    b = dt * (s[:, None] * new.eta1 * s[None, :])
    z = new.weights / s
    rhs = (state.weights - dt * gain * new.eta2) / s
    residual = z + b @ z - rhs
    norm_b = float(np.linalg.norm(b, 2))
    tolerance = 1e-12 * (1.0 + norm_b) * max(float(np.linalg.norm(z)), float(np.linalg.norm(rhs)))
    assert float(np.linalg.norm(residual)) <= tolerance + 1e-300


def test_adapt_skips_a_step_that_is_not_finite() -> None:
    state = AdaptiveState.start(np.ones(4))
    for xi, theta in ((np.array([math.nan, 0.0, 0.0, 0.0]), 0.1), (np.zeros(4), math.inf)):
        assert adapt(state, xi, theta, 0.1, 0.1, 0.05) is state
    xi = np.full(4, 100.0)  # eta2 overflows, so does the weight update
    assert adapt(state, xi, 1.7e308, 0.1, 0.1, 0.05) is state
    assert ref_adapt(state, xi, 1.7e308, 0.1, 0.1, np.full(4, 0.05)) is state
    overflowed = adapt(state, np.full(4, 1e200), 0.1, 0.1, 0.1, 0.05)  # eigh refuses eta1
    assert np.array_equal(overflowed.weights, state.weights)


# ---------------------------------------------------------------------------------------------
# the critic's regressor, control, cost and estimate
# ---------------------------------------------------------------------------------------------

component = st.floats(-3e3, 3e3)


@st.composite
def observations(draw: st.DrawFn) -> Observation:
    r = np.array([draw(component), draw(st.floats(-50.0, 3e3))])
    v = np.array([draw(st.floats(-300.0, 300.0)), draw(st.floats(-300.0, 300.0))])
    return Observation(draw(st.floats(0.0, PROBLEM.tf_s)), r, v, draw(st.floats(DRY, WET)))


gates = st.builds(
    BrakingGate,
    st.floats(0.05, PROBLEM.tf_s),
    st.floats(0.05, PROBLEM.tf_s),
    component,
    st.floats(0.0, 3e3),
    st.floats(-300.0, 300.0),
    st.floats(-300.0, 0.0),
)


@settings(max_examples=300, deadline=None)
@given(
    obs=observations(),
    t_go=st.floats(0.05, PROBLEM.tf_s),
    y_c=st.sampled_from([0.999, 0.9, 0.5]),
    rx=st.floats(0.05, 5.0),
    rz=st.floats(0.05, 5.0),
    schedule=st.sampled_from([(1.0, 0.0, 0.0), (4.0, 5.0, 15.0), (2.5, 3.0, 30.0)]),
    gate=st.none() | gates,
)
def test_critic_regressor_is_bit_identical(
    obs: Observation,
    t_go: float,
    y_c: float,
    rx: float,
    rz: float,
    schedule: tuple[float, float, float],
    gate: BrakingGate | None,
) -> None:
    R = np.array([rx, rz])
    for got, expected in zip(
        critic_regressor(obs, PROBLEM, t_go, R, y_c, schedule, gate),
        ref_regressor(obs, t_go, R, y_c, schedule, gate),
        strict=True,
    ):
        np.testing.assert_array_equal(got, expected)


@settings(max_examples=300, deadline=None)
@given(
    u=st.tuples(st.floats(-2e6, 2e6), st.floats(-2e6, 2e6)),
    dv=st.tuples(st.floats(-1e16, 1e16), st.floats(-1e16, 1e16)),
    m=st.floats(DRY, WET),
    rx=st.floats(0.05, 5.0),
    rz=st.floats(0.05, 5.0),
)
def test_saturation_kernels_are_bit_identical(
    u: tuple[float, float], dv: tuple[float, float], m: float, rx: float, rz: float
) -> None:
    R = np.array([rx, rz])
    assert input_cost(np.array(u), PROBLEM, R) == ref_input_cost(np.array(u), R)
    for got, expected in zip(
        control_from_gradient(np.array(dv), m, PROBLEM, R),
        ref_control(np.array(dv), m, R),
        strict=True,
    ):
        np.testing.assert_array_equal(got, expected)


@settings(max_examples=200, deadline=None)
@given(a=observations(), b=observations(), f=st.tuples(st.floats(-1e6, 1e6), st.floats(0, 6e5)))
def test_estimate_and_barrier_are_bit_identical(
    a: Observation, b: Observation, f: tuple[float, float]
) -> None:
    force = np.array(f)
    later = Observation(a.t_s + 0.1, b.r_m, b.v_m_s, b.mass_kg)
    for previous, current in ((None, a), (a, later), (later, a)):
        np.testing.assert_array_equal(
            estimate_disturbance(previous, current, force, PROBLEM),
            ref_disturbance(previous, current, force),
        )
    assert state_barrier(a.r_m, PROBLEM, 1.0, 2.0, 1e-3) == ref_barrier(a.r_m, 1.0, 2.0, 1e-3)


# ---------------------------------------------------------------------------------------------
# the cone filter
# ---------------------------------------------------------------------------------------------


@settings(max_examples=500, deadline=None)
@given(
    a=st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)),
    b=st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)),
    ulps=st.integers(-4, 4),
    offset=st.sampled_from([0.0, 0.0, 1e-9, -1e-3, 10.0]),
)
def test_dot_decision_matches_numpy(
    a: tuple[float, float], b: tuple[float, float], ulps: int, offset: float
) -> None:
    """Bounds within a few ulps of numpy's fused dot product, where the plain sum can be on the
    wrong side, are decided as numpy decides them."""
    exact = float(np.dot(a, b))
    bound = exact + offset
    for _ in range(abs(ulps)):
        bound = math.nextafter(bound, math.copysign(math.inf, ulps))
    assert _dot2_at_least(a[0], a[1], b[0], b[1], bound) == (exact >= bound)


@settings(max_examples=400, deadline=None)
@given(
    obs=observations(),
    d=st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0)),
    u0=st.tuples(st.floats(-2e6, 2e6), st.floats(-2e6, 2e6)),
    slack=st.sampled_from([0.25, 0.0, 50.0]),
)
def test_cone_filter_is_bit_identical(
    obs: Observation, d: tuple[float, float], u0: tuple[float, float], slack: float
) -> None:
    cone = ConeFilter(slack_m=slack)
    c, b, h = cone.constraint(obs, PROBLEM, np.array(d))
    c_ref, b_ref, h_ref = ref_constraint(cone, obs, np.array(d))
    np.testing.assert_array_equal(c, c_ref)
    assert (b, h) == (b_ref, h_ref)
    fmax = PROBLEM.thrust_max_n
    for target in (b, b * 0.5, -b, float(np.dot(c, u0))):  # the last one sits on the boundary
        got, feasible = project_to_box_halfplane(np.array(u0), c, target, fmax)
        expected, feasible_ref = ref_project(np.array(u0), c, target, fmax)
        np.testing.assert_array_equal(got, expected)
        assert feasible == feasible_ref


# ---------------------------------------------------------------------------------------------
# whole laws, flown
# ---------------------------------------------------------------------------------------------


SCHEDULED = {"braking_gate": None, "gain_schedule": (4.0, 10.0, 25.0)}
"""The critic aiming at the target throughout, with a gain schedule."""


@pytest.mark.parametrize(("case_id", "ic"), [(1, 0), (1, 19), (3, 5)])
@pytest.mark.parametrize("cone", [False, True])
@pytest.mark.parametrize("params", [{}, SCHEDULED], ids=["gate", "scheduled"])
def test_laws_fly_bit_identically(
    case_id: int, ic: int, cone: bool, params: dict[str, Any]
) -> None:
    """The reference law flies a real descent (filter phases included); the law under test is
    stepped on the same observations from its own state and must agree to the last bit, in
    commands, weights, residuals, estimates and the filter's diagnostics."""
    case = SCENARIO.case(case_id)
    critic, ref_critic = Critic(**params), RefCritic(**params)
    law, ref = (
        (CriticCone(inner=critic), RefCriticCone(inner=ref_critic))
        if cone
        else (critic, ref_critic)
    )
    lander = Lander(
        SCENARIO.vehicle,
        SCENARIO.mission,
        SCENARIO.disturbance,
        case.initial_states[ic],
        ic_rng(0, case_id, ic),
    )
    obs = observation_of(lander.report())
    state, ref_state = law.reset(PROBLEM, obs), ref.reset(PROBLEM, obs)
    active = 0
    while not lander.done:
        state, force, info = law.step(state, obs, PROBLEM)
        ref_state, ref_force, ref_info = ref.step(ref_state, obs, PROBLEM)
        np.testing.assert_array_equal(force, ref_force)
        np.testing.assert_array_equal(info.weights, ref_info.weights)
        np.testing.assert_array_equal(
            info.disturbance_estimate_m_s2, ref_info.disturbance_estimate_m_s2
        )
        assert info.residual == ref_info.residual
        assert info.extra == ref_info.extra
        active += bool(info.extra.get("filter_active"))
        lander.step(ref_force, ref_info.weights)
        obs = observation_of(lander.report())
    if cone and (case_id, ic) == (1, 19):
        assert active > 10  # the projection itself was exercised (IC 19 rides the cone)
