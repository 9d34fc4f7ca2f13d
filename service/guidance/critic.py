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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from service.guidance.adaptive import AdaptiveState, WeightIntegrator, adapt
from service.guidance.constraints import state_barrier
from service.guidance.estimation import estimate_disturbance
from service.guidance.problem import (
    Array,
    GuidanceProblem,
    Observation,
    StepInfo,
    time_to_go_s,
)
from service.guidance.saturation import control_from_gradient, input_cost
from service.guidance.zemzev import zero_effort_errors

N_WEIGHTS = 4
"""[W_xa, W_xh, W_za, W_zh]."""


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


def critic_regressor(
    observation: Observation,
    problem: GuidanceProblem,
    t_go_s: float,
    r_weights: Array,
    y_c: float,
) -> tuple[Array, Array, Array]:
    """psi (4,), dpsi/dx (4x4) and dpsi/dt (4,) for x = [rx, rz, vx, vz], mass held fixed."""
    zem, zev = zero_effort_errors(observation, problem, t_go_s)
    g_vec = problem.gravity_vector_m_s2
    m = observation.mass_kg
    fmax = problem.thrust_max_n
    T = t_go_s
    demand = 6.0 * zem / T**2 - 2.0 * zev / T
    d_demand_dt = 12.0 * zem / T**3 - 8.0 * zev / T**2 - 2.0 * g_vec / T
    y = m * demand / fmax
    g, G, _ = inverse_saturation(y, y_c)
    q = zem - T * zev  # = r* - r + g T^2/2, independent of v
    psi = np.zeros(4)
    jac = np.zeros((4, 4))
    dpsi_dt = np.zeros(4)
    for i in range(2):
        R, F = r_weights[i], fmax[i]
        a_row, h_row = 2 * i, 2 * i + 1
        scale = R * F**2 / (2.0 * m**2)
        psi[a_row] = scale * T * G[i]
        dpsi_dy = scale * T * g[i]
        jac[a_row, i] = dpsi_dy * (m / F) * (-6.0 / T**2)
        jac[a_row, 2 + i] = dpsi_dy * (m / F) * (-4.0 / T)
        dpsi_dt[a_row] = -scale * G[i] + dpsi_dy * (m / F) * d_demand_dt[i]
        psi[h_row] = 3.0 * R * q[i] ** 2 / T**3
        jac[h_row, i] = -6.0 * R * q[i] / T**3
        dpsi_dt[h_row] = 3.0 * R * (-2.0 * q[i] * g_vec[i] * T / T**3 + 3.0 * q[i] ** 2 / T**4)
    return psi, jac, dpsi_dt


@dataclass(frozen=True)
class CriticState:
    adaptive: AdaptiveState
    previous: Observation | None
    last_force_n: Array
    previous_regressor: tuple[Array, Array] | None = None  # (dpsi/dx, dpsi/dt) at ``previous``


@dataclass(frozen=True)
class Critic:
    """Saturation-aware terminal-constrained critic with projected adaptive weights.

    Defaults: R = (0.5, 0.8) as in Sec. 4; W(0) = 1; cl = 0.1; adaptation gain 0.05; weights
    projected onto the trust region [0.98, 1.1] (docs/critic.md says why it is narrow);
    y_c = 0.999; the paper's barrier (10) with sigma1 = sigma2 = 1;
    w in Xi is gravity plus the disturbance estimated from velocity samples and own commands.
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
    t_go_floor_s: float = 0.05

    def reset(self, problem: GuidanceProblem, observation: Observation) -> CriticState:
        return CriticState(AdaptiveState.start(np.ones(N_WEIGHTS)), None, np.zeros(2))

    def _learn(
        self, state: CriticState, observation: Observation, problem: GuidanceProblem
    ) -> tuple[AdaptiveState, float | None, Array]:
        """Bellman residual over the last sample, evaluated where its command was applied."""
        d_hat = estimate_disturbance(state.previous, observation, state.last_force_n, problem)
        previous = state.previous
        if previous is None or state.previous_regressor is None:
            return state.adaptive, None, d_hat
        R = np.array(self.r_weights)
        jac, dpsi_dt = state.previous_regressor
        m = previous.mass_kg
        w = problem.gravity_vector_m_s2 + (d_hat if self.w_source == "estimated" else 0.0)
        x_dot = np.concatenate([previous.v_m_s, state.last_force_n / m + w])
        xi = dpsi_dt + jac @ x_dot
        theta = (
            state_barrier(previous.r_m, problem, self.sigma1, self.sigma2, self.barrier_floor_m)
            + input_cost(state.last_force_n, problem, R)
        ) / m**2
        scale = np.sqrt(1.0 + xi @ xi)
        adaptive = adapt(
            state.adaptive,
            xi / scale,
            theta / scale,
            observation.t_s - previous.t_s,
            self.cl,
            np.full(N_WEIGHTS, self.gain),
            self.integrator,
        )
        weights = np.clip(adaptive.weights, self.w_min, self.w_max)
        return (
            AdaptiveState(adaptive.eta1, adaptive.eta2, weights),
            float(state.adaptive.weights @ xi + theta),
            d_hat,
        )

    def step(
        self, state: CriticState, observation: Observation, problem: GuidanceProblem
    ) -> tuple[CriticState, Array, StepInfo]:
        adaptive, residual, d_hat = self._learn(state, observation, problem)
        R = np.array(self.r_weights)
        t_go = time_to_go_s(problem, observation.t_s, self.t_go_floor_s)
        _, jac, dpsi_dt = critic_regressor(observation, problem, t_go, R, self.y_c)
        m = observation.mass_kg
        dv_dv = m**2 * (jac[:, 2:].T @ adaptive.weights)
        force, _ = control_from_gradient(dv_dv, m, problem, R)  # eq. (23)
        info = StepInfo(adaptive.weights.copy(), residual, d_hat)
        return CriticState(adaptive, observation, force, (jac, dpsi_dt)), force, info
