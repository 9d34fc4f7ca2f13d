"""The project's critic-only law: a saturation-aware, terminal-constrained critic that lands.

Same architecture as the paper: a critic V = m^2 W^T psi(x, t_go), the tanh-saturated control of
eq. (23) and the adaptive weight law (28)-(31); no actor. ``docs/critic.md`` derives it and
lists every deviation from the paper. In short, per axis i in (x, z):

* a_i = 6 ZEM_i/T^2 - 2 ZEV_i/T is the energy-optimal demand and y_i = m a_i / F_i,max.
* psi_i = [R_i F_i^2 T G(y_i) / (2 m^2),  3 R_i (ZEM_i - T ZEV_i)^2 / T^3], where
  G' = g, g = atanh on |y| <= y_c, continued linearly beyond. Then B^T dV/dx gives
  phi_i = -W_ia g(y_i), so eq. (23) returns u_i = F_i tanh(W_ia g(y_i)): at W_ia = 1 it is exactly
  the unsaturated ZEM/ZEV command, with the tanh compression inverted analytically rather than
  offset by a hand-set boost, and a smooth approach to the limit beyond.
* For small y, G(y) ~ y^2/2 and V with W = 1 is the exact quadratic-input cost-to-go
  R m^2 (12 ZEM^2/T^3 - 12 ZEM ZEV/T^2 + 4 ZEV^2/T): the terminal constraint r(tf) = r*,
  v(tf) = 0 lives in the value function and W = 0 is not where learning starts.
* The residual is the Bellman residual of the applied policy in gradient form,
  Xi = dpsi/dt + dpsi/dx (A x + B u + w), Theta = (X + U(u)) / m^2 (eqs. 25, 26 recast), normalised
  by sqrt(1 + |Xi|^2).
* Only W_ia reaches the control, as a positive gain on both ZEM and ZEV. The closed loop
  dZEM/dt = -T a, dZEV/dt = -a then has modes T^lambda with lambda^2 - (1 + 4 W) lambda + 6 W = 0,
  which converge for every W > 0. The path does not: a gain away from 1 also scales the
  gravity-carrying part of the demand and bends the descent into the ground (fixed W = 0.9 or
  1.5 crash, measured). The weights are therefore projected onto a narrow trust region.
* Fuel: the demand aims not at the target but at the braking gate
  (``service.guidance.braking_gate``): the state from which a final burn at 0.65 F_z,max lands
  at tf, reached by a coast, re-solved from every state and held fixed over the sample. The
  lander burns early, coasts and brakes on both axes together, as the fuel-optimal descent
  does; 1 s before the gate the aim switches (latched) to the target. The weights adapt only
  from then on, while the aim is fixed. Worst fuel ratio behind the filter: 1.140 aiming at the
  target throughout, 1.032 at the gate (docs/critic.md items 6 and 7).
* The alternative to the gate: a scheduled gain, a = k(T) a_zz + (k(T) - 1) g, which corrects the
  zero-effort errors early while gravity is carried as it is; psi_a becomes psi_a(y)/k, which
  keeps eq. (23) returning F tanh(W g(y)). Worst fuel ratio 1.063 with (4, 10 s, 25 s).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from service.guidance.adaptive import AdaptiveState, WeightIntegrator, adapt
from service.guidance.braking_gate import BrakingGate, braking_gate, gate_errors
from service.guidance.constraints import state_barrier
from service.guidance.estimation import disturbance_components
from service.guidance.problem import (
    Array,
    GuidanceProblem,
    Observation,
    StepInfo,
    time_to_go_s,
)
from service.guidance.saturation import (
    atanh_log1m_sq,
    box_ratio,
    input_cost_from,
    saturated_control,
)
from service.guidance.zemzev import zero_effort_components

N_WEIGHTS = 4
"""[W_xa, W_xh, W_za, W_zh]."""

AxisTerms = tuple[float, float, float, float, float, float, float]
"""One axis's regressor rows psi_a (saturation) and psi_h (ZEM-ZEV) with the non-zero entries
of their derivatives: (psi_a, psi_h, dpsi_a/dr, dpsi_a/dv, dpsi_h/dr, dpsi_a/dt, dpsi_h/dt)."""


def inverse_saturation(y: Array, y_c: float) -> tuple[Array, Array, Array]:
    """g(y) = atanh(y) for |y| <= y_c, continued linearly; its antiderivative G and slope g'."""
    a = np.abs(y)
    slope_c = 1.0 / (1.0 - y_c**2)
    inside = a <= y_c
    ac = np.minimum(a, y_c)
    g_in = np.arctanh(ac)
    G_in = ac * g_in + 0.5 * np.log1p(-(ac**2))
    excess = a - ac
    g = np.sign(y) * (g_in + slope_c * excess)
    G = G_in + g_in * excess + 0.5 * slope_c * excess**2
    dg = np.where(inside, 1.0 / (1.0 - ac**2), slope_c)
    return g, G, dg


def _axis_terms(
    zem: float,
    zev: float,
    g_axis: float,
    F: float,
    R: float,
    y: float,
    ac: float,
    atanh_ac: float,
    log1m_ac2: float,
    slope_c: float,
    mass: tuple[float, float],
    times: tuple[float, float, float, float],
    gain: tuple[float, float] = (1.0, 0.0),
    v_aim: float = 0.0,
) -> AxisTerms:
    """``critic_regressor`` for one axis in plain floats, the same operations in the same order
    as the array form: y = m a / F, ac = min(|y|, y_c) with atanh(ac) and ln(1 - ac^2) given,
    slope_c = 1 / (1 - y_c^2), mass = (m, m^2), times = (T, T^2, T^3, T^4),
    gain = (k, dk/dt) of the scheduled demand (see :func:`scheduled_gain`) and ``v_aim`` the
    velocity aimed at, T from now (0 at the target; the gate's when aiming at the gate, which
    is held fixed over the sample: dZEM/dt = v_aim - ZEV)."""
    m, m2 = mass
    T, T2, T3, T4 = times
    # inverse_saturation at y: g and G
    excess = abs(y) - ac
    sign = 1.0 if y > 0.0 else (-1.0 if y < 0.0 else y * 0.0)  # np.sign
    g_y = sign * (atanh_ac + slope_c * excess)
    G_y = ac * atanh_ac + 0.5 * log1m_ac2 + atanh_ac * excess + 0.5 * slope_c * (excess * excess)
    q = zem - T * zev  # = r_aim - r - v_aim T + g T^2/2, independent of v
    q2 = q**2
    scale = R * F**2 / (2.0 * m2)
    dpsi_dy = scale * T * g_y
    dpsi_dy_m_F = dpsi_dy * (m / F)
    psi_a = scale * T * G_y
    # partial time derivative of the demand a_zz = 6 ZEM/T^2 - 2 ZEV/T
    d_demand_dt = 12.0 * zem / T3 - 8.0 * zev / T2 - 2.0 * g_axis / T + 6.0 * v_aim / T2
    dpsi_a_dt = -scale * G_y + dpsi_dy_m_F * d_demand_dt
    k, dk_dt = gain
    if k != 1.0 or dk_dt != 0.0:
        # demand k a_zz + (k - 1) g and psi_a / k: dpsi_a/dx keeps its form (dy/dx carries k,
        # the 1/k takes it out again, so eq. (23) still returns F tanh(W g(y)))
        d_demand_dt = k * d_demand_dt + dk_dt * (6.0 * zem / T2 - 2.0 * zev / T + g_axis)
        dpsi_a_dt = (-scale * G_y + dpsi_dy_m_F * d_demand_dt) / k - dk_dt * psi_a / k**2
        psi_a = psi_a / k
    return (
        psi_a,
        3.0 * R * q2 / T3,
        dpsi_dy_m_F * (-6.0 / T2),
        dpsi_dy_m_F * (-4.0 / T),
        -6.0 * R * q / T3,
        dpsi_a_dt,
        3.0 * R * (-2.0 * q * g_axis * T / T3 + 3.0 * q2 / T4 + 2.0 * q * v_aim / T3),
    )


def scheduled_gain(t_go: float, schedule: tuple[float, float, float]) -> tuple[float, float]:
    """(k, dk/dt) of the demand's gain: k = k0 for t_go >= T_hi, 1 for t_go <= T_lo, linear in
    t_go between, with ``schedule`` = (k0, T_lo, T_hi); dk/dt = -dk/dT_go."""
    k0, t_lo, t_hi = schedule
    if k0 == 1.0 or t_go <= t_lo:
        return 1.0, 0.0
    if t_go >= t_hi:
        return k0, 0.0
    slope = (k0 - 1.0) / (t_hi - t_lo)
    return 1.0 + slope * (t_go - t_lo), -slope


Errors = tuple[float, float, float, float]
"""Zero-effort errors (ZEM_x, ZEM_z, ZEV_x, ZEV_z) to what the critic aims at."""


def _aim(
    observation: Observation, problem: GuidanceProblem, t_go_s: float, gate: BrakingGate | None
) -> tuple[float, Errors, tuple[float, float]]:
    """What the demand aims at: (horizon T, zero-effort errors, velocity aimed at). The target
    at tf, or the braking gate at its time (``service.guidance.braking_gate``)."""
    if gate is None:
        return t_go_s, zero_effort_components(observation, problem, t_go_s), (0.0, 0.0)
    return gate.t_go_s, gate_errors(observation, problem, gate), (gate.vx_m_s, gate.vz_m_s)


def _regressor_inputs(
    errors: Errors,
    observation: Observation,
    problem: GuidanceProblem,
    T: float,
    y_c: float,
    k: float = 1.0,
) -> tuple[tuple[float, float, float, float], float, float]:
    """(y_x, y_z, ac_x, ac_z), T^2, m^2 for the zero-effort ``errors``, with
    y_i = m a_i / F_i,max and ac_i = min(|y_i|, y_c). The demand is a = k a_zz + (k - 1) g:
    a_zz = 6 ZEM/T^2 - 2 ZEV/T is the energy-optimal demand (gravity folded in), and a gain
    k > 1 scales its correction of the zero-effort errors but not the part that carries
    gravity."""
    zem_x, zem_z, zev_x, zev_z = errors
    m, T2 = observation.mass_kg, T**2
    ax = 6.0 * zem_x / T2 - 2.0 * zev_x / T
    az = 6.0 * zem_z / T2 - 2.0 * zev_z / T
    if k != 1.0:
        ax, az = k * ax, k * az + (k - 1.0) * -problem.gravity_m_s2
    yx = m * ax / problem.fx_max_n
    yz = m * az / problem.fz_max_n
    # np.minimum: a NaN stays NaN
    return (yx, yz, min(abs(yx), y_c), min(abs(yz), y_c)), T2, m**2


def _regressor_axes(
    observation: Observation,
    problem: GuidanceProblem,
    T: float,
    r_weights: tuple[float, float],
    y_c: float,
    errors: tuple[float, float, float, float],
    ratios: tuple[float, float, float, float],
    T2: float,
    m2: float,
    atanh_ac: Sequence[float],
    log1m_ac2: Sequence[float],
    gain: tuple[float, float] = (1.0, 0.0),
    v_aim: tuple[float, float] = (0.0, 0.0),
) -> tuple[AxisTerms, AxisTerms]:
    """Both axes of the regressor from ``_regressor_inputs`` (made with gain k) and
    atanh/ln(1 - .^2) of ac; ``gain`` = (k, dk/dt), ``v_aim`` the velocity aimed at."""
    zem_x, zem_z, zev_x, zev_z = errors
    yx, yz, acx, acz = ratios
    slope_c = 1.0 / (1.0 - y_c**2)
    mass, times = (observation.mass_kg, m2), (T, T2, T**3, T**4)
    gz = -problem.gravity_m_s2
    Rx, Rz = r_weights
    fx, fz = problem.fx_max_n, problem.fz_max_n
    ax, az = atanh_ac[0], atanh_ac[1]
    lx, lz = log1m_ac2[0], log1m_ac2[1]
    return (
        _axis_terms(
            zem_x, zev_x, 0.0, fx, Rx, yx, acx, ax, lx, slope_c, mass, times, gain, v_aim[0]
        ),
        _axis_terms(
            zem_z, zev_z, gz, fz, Rz, yz, acz, az, lz, slope_c, mass, times, gain, v_aim[1]
        ),
    )


def _jacobian(x: AxisTerms, z: AxisTerms) -> Array:
    """dpsi/dx: rows [a_x, h_x, a_z, h_z], columns [rx, rz, vx, vz]."""
    jac = np.zeros((4, 4))
    jac[0, 0], jac[0, 2], jac[1, 0] = x[2], x[3], x[4]
    jac[2, 1], jac[2, 3], jac[3, 1] = z[2], z[3], z[4]
    return jac


def critic_regressor(
    observation: Observation,
    problem: GuidanceProblem,
    t_go_s: float,
    r_weights: Array,
    y_c: float,
    schedule: tuple[float, float, float] = (1.0, 0.0, 0.0),
    gate: BrakingGate | None = None,
) -> tuple[Array, Array, Array]:
    """psi (4,), dpsi/dx (4x4) and dpsi/dt (4,) for x = [rx, rz, vx, vz], mass held fixed;
    ``schedule`` is the demand's gain schedule (:func:`scheduled_gain`); with ``gate`` the
    demand aims at that braking gate (held fixed) instead of the target."""
    gain = scheduled_gain(t_go_s, schedule)
    T, errors, v_aim = _aim(observation, problem, t_go_s, gate)
    ratios, T2, m2 = _regressor_inputs(errors, observation, problem, T, y_c, gain[0])
    atanh_ac, log1m_ac2 = atanh_log1m_sq(ratios[2:])
    x, z = _regressor_axes(
        observation,
        problem,
        T,
        (float(r_weights[0]), float(r_weights[1])),
        y_c,
        errors,
        ratios,
        T2,
        m2,
        atanh_ac,
        log1m_ac2,
        gain,
        v_aim,
    )
    psi = np.array([x[0], x[1], z[0], z[1]])
    return psi, _jacobian(x, z), np.array([x[5], x[6], z[5], z[6]])


@dataclass(frozen=True)
class CriticState:
    adaptive: AdaptiveState
    previous: Observation | None
    last_force_n: Array
    previous_regressor: tuple[Array, Array] | None = None  # (dpsi/dx, dpsi/dt) at ``previous``
    braking: bool = False  # the final burn has begun: the demand aims at the target from now on


@dataclass(frozen=True)
class Critic:
    """Saturation-aware terminal-constrained critic with projected adaptive weights.

    Defaults: R = (0.5, 0.8) as in Sec. 4; W(0) = 1; cl = 0.1; adaptation gain 0.05; weights
    projected onto the trust region [0.98, 1.1] (docs/critic.md says why it is narrow);
    y_c = 0.999; the paper's barrier (10) with sigma1 = sigma2 = 1;
    w in Xi is gravity plus the disturbance estimated from velocity samples and own commands;
    the demand aims at the braking gate for a final burn at ``braking_gate`` = 0.65 of F_z,max
    (``service.guidance.braking_gate``) until the gate is ``gate_switch_s`` = 1 s away, then at
    the target to the end. ``braking_gate = None`` aims at the target throughout, optionally
    with the demand's gain schedule (k0, T_lo, T_hi), e.g. (4, 10 s, 25 s): the zero-effort
    errors corrected four times harder until 25 s to go, the energy-optimal demand from 10 s
    to go (``scheduled_gain``; (1, 0, 0) is no schedule). The two are alternatives. The time
    to go is floored at ``t_go_floor_s`` = 0.3 s: the last three samples are flown with the
    gains 6/T^2, 2/T of T = 0.3 s, which a command arriving a sample late does not turn into an
    over-correction (docs/critic.md item 8).

    The per-sample arithmetic is on plain floats (two axes, four weights); numpy does the
    transcendentals, the matrix products and the eigen-decomposition, so the results are
    bit-identical to the array formulation.
    """

    name: ClassVar[str] = "critic"
    r_weights: tuple[float, float] = (0.5, 0.8)
    cl: float = 0.1
    gain: float = 0.05
    w_min: float = 0.98
    w_max: float = 1.1
    y_c: float = 0.999
    sigma1: float = 1.0
    sigma2: float = 1.0
    integrator: WeightIntegrator = "implicit-euler"
    w_source: Literal["estimated", "gravity"] = "estimated"
    barrier_floor_m: float = 1e-3
    t_go_floor_s: float = 0.3
    gain_schedule: tuple[float, float, float] = (1.0, 0.0, 0.0)
    braking_gate: float | None = 0.65
    gate_switch_s: float = 1.0

    def __post_init__(self) -> None:
        if self.braking_gate is not None:
            if not 0.0 < self.braking_gate <= 1.0:
                raise ValueError(f"braking_gate must be in (0, 1], got {self.braking_gate}")
            if self.gain_schedule[0] != 1.0:
                raise ValueError("braking_gate and gain_schedule are alternatives: set one")
        if not self.gate_switch_s >= 0.0:
            raise ValueError(f"gate_switch_s must be >= 0, got {self.gate_switch_s}")
        k0, t_lo, t_hi = self.gain_schedule
        if not k0 >= 1.0:
            raise ValueError(f"gain_schedule k0 must be >= 1, got {k0}")
        if k0 != 1.0 and not 0.0 <= t_lo < t_hi:
            raise ValueError(f"gain_schedule needs 0 <= T_lo < T_hi, got {t_lo}, {t_hi}")

    def reset(self, problem: GuidanceProblem, observation: Observation) -> CriticState:
        return CriticState(AdaptiveState.start(np.ones(N_WEIGHTS)), None, np.zeros(2))

    def _learn(
        self,
        state: CriticState,
        previous: Observation,
        regressor: tuple[Array, Array],
        problem: GuidanceProblem,
        dt_s: float,
        d_hat: tuple[float, float],
        last_force: tuple[float, float],
        u_cost: float,
    ) -> tuple[AdaptiveState, float]:
        """Bellman residual over the last sample, evaluated where its command ``last_force`` was
        applied (``u_cost`` = U of that command), and the adapted weights."""
        jac, dpsi_dt = regressor
        m = previous.mass_kg
        vx, vz = previous.v_m_s.tolist()
        dx, dz = d_hat if self.w_source == "estimated" else (0.0, 0.0)
        # x_dot = A x + B u + w = (v, u/m + w), w = g + d_hat with g = (0, -g0)
        x_dot = np.array(
            [
                vx,
                vz,
                last_force[0] / m + (0.0 + dx),
                last_force[1] / m + (-problem.gravity_m_s2 + dz),
            ]
        )
        xi = dpsi_dt + jac @ x_dot  # eq. (25)
        theta = (
            state_barrier(previous.r_m, problem, self.sigma1, self.sigma2, self.barrier_floor_m)
            + u_cost
        ) / m**2
        scale = math.sqrt(1.0 + float(xi @ xi))
        adaptive = adapt(
            state.adaptive,
            xi / scale,
            theta / scale,
            dt_s,
            self.cl,
            self.gain,
            self.integrator,
            (self.w_min, self.w_max),
        )
        return adaptive, float(state.adaptive.weights @ xi) + theta

    def gate_for(
        self, state: CriticState, observation: Observation, problem: GuidanceProblem, t_go: float
    ) -> BrakingGate | None:
        """The braking gate the demand aims at now; None once the aim is the target (no gate
        set, the final burn begun, the gate less than ``gate_switch_s`` away, or no coast left)."""
        if self.braking_gate is None or state.braking:
            return None
        gate = braking_gate(observation, problem, t_go, self.braking_gate)
        if gate is None or gate.t_go_s < self.gate_switch_s:
            return None
        return gate

    def step(
        self, state: CriticState, observation: Observation, problem: GuidanceProblem
    ) -> tuple[CriticState, Array, StepInfo]:
        t_go = time_to_go_s(problem, observation.t_s, self.t_go_floor_s)
        gate = self.gate_for(state, observation, problem, t_go)
        gated = self.braking_gate is not None
        braking = gated and gate is None
        gain = scheduled_gain(t_go, self.gain_schedule)
        T, errors, v_aim = _aim(observation, problem, t_go, gate)
        ratios, T2, m2 = _regressor_inputs(errors, observation, problem, T, self.y_c, gain[0])
        acx, acz = ratios[2], ratios[3]
        d_hat = disturbance_components(state.previous, observation, state.last_force_n, problem)
        fx_max, fz_max = problem.fx_max_n, problem.fz_max_n
        residual: float | None = None
        previous, regressor = state.previous, state.previous_regressor
        if previous is None or regressor is None or (gated and not state.braking):
            adaptive = state.adaptive
            atanh_v, log1m_v2 = atanh_log1m_sq((acx, acz))
        else:
            # one numpy call each for the regressor's atanh/log terms and those of U(u_prev)
            last_x, last_z = state.last_force_n.tolist()
            sx, sz = box_ratio(last_x, fx_max), box_ratio(last_z, fz_max)
            atanh_v, log1m_v2 = atanh_log1m_sq((acx, acz, sx, sz))
            Rx, Rz = self.r_weights
            u_cost = input_cost_from(sx, sz, atanh_v[2:], log1m_v2[2:], fx_max, fz_max, Rx, Rz)
            adaptive, residual = self._learn(
                state,
                previous,
                regressor,
                problem,
                observation.t_s - previous.t_s,
                d_hat,
                (last_x, last_z),
                u_cost,
            )
        x, z = _regressor_axes(
            observation, problem, T, self.r_weights, self.y_c, errors, ratios, T2, m2,
            atanh_v, log1m_v2, gain, v_aim,
        )  # fmt: skip
        # eq. (23) on dV/dv = m^2 W^T dpsi/dv: only the saturation rows depend on v
        w_xa, _, w_za, _ = adaptive.weights.tolist()
        ux, uz, _, _ = saturated_control(
            m2 * (x[3] * w_xa),
            m2 * (z[3] * w_za),
            observation.mass_kg,
            fx_max,
            fz_max,
            self.r_weights[0],
            self.r_weights[1],
        )
        force = np.array([ux, uz])
        here = (_jacobian(x, z), np.array([x[5], x[6], z[5], z[6]]))
        info = StepInfo(adaptive.weights.copy(), residual, np.array(d_hat))
        return CriticState(adaptive, observation, force, here, braking), force, info
