"""The paper's critic-only law, as literally as the text allows.

Control (23) from V = W^T psi(x, t_go) (22) with the Sec. 4 regressor and W(0) = 0; residual
terms Xi (25) and Theta (26) with the barrier X (10); adaptation (28)-(31).

Choices the paper leaves open are parameters (defaults in brackets):
  cl [1.0], M = diag(gain) [1.0 each], sigma1, sigma2 [1.0], the weight integrator
  [implicit Euler; eq. (29) is discretised exactly], the source of w in Xi
  [``estimated``: gravity plus the disturbance estimated from successive velocity samples and
  the law's own commands; ``gravity``: gravity only], a floor for the barrier denominators
  [1e-3 m] and for t_go [1e-3 s].
State order follows eq. (2): x = [rx - x*, rz, vx, vz].
"""

from __future__ import annotations

from dataclasses import dataclass, field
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
from service.guidance.saturation import control_from_gradient, minimised_input_term

N_WEIGHTS = 8


def paper_regressor(x: Array, t_go_s: float, tf_s: float) -> tuple[Array, Array, Array]:
    """Sec. 4 regressor psi(x, t_go), its Jacobian dpsi/dx (8x4) and dpsi/dt (t_go = tf - t)."""
    x1, x2, x3, x4 = x
    T, tf = t_go_s, tf_s
    s1, c1, s4, c4 = np.sin(x1), np.cos(x1), np.sin(x4), np.cos(x4)
    s24, c24 = np.sin(x2 * x4), np.cos(x2 * x4)
    p7 = x2 * x3 * x4 * T
    psi = np.array(
        [
            x1 * T / tf,
            x2 * x3**2 * T**3 / tf**4,
            x4 * T**4 / tf**3,
            s24 * T**2 / tf**2,
            x3 * T / tf**2,
            x4 * T / tf,
            s1 * s4 * p7,
            x2 * T**2 / tf**2,
        ]
    )
    jac = np.zeros((N_WEIGHTS, 4))
    jac[0, 0] = T / tf
    jac[1, 1] = x3**2 * T**3 / tf**4
    jac[1, 2] = 2.0 * x2 * x3 * T**3 / tf**4
    jac[2, 3] = T**4 / tf**3
    jac[3, 1] = x4 * c24 * T**2 / tf**2
    jac[3, 3] = x2 * c24 * T**2 / tf**2
    jac[4, 2] = T / tf**2
    jac[5, 3] = T / tf
    jac[6, 0] = c1 * s4 * p7
    jac[6, 1] = s1 * s4 * x3 * x4 * T
    jac[6, 2] = s1 * s4 * x2 * x4 * T
    jac[6, 3] = s1 * (c4 * p7 + s4 * x2 * x3 * T)
    jac[7, 1] = T**2 / tf**2
    dpsi_dtgo = np.array(
        [
            x1 / tf,
            3.0 * x2 * x3**2 * T**2 / tf**4,
            4.0 * x4 * T**3 / tf**3,
            2.0 * s24 * T / tf**2,
            x3 / tf**2,
            x4 / tf,
            s1 * s4 * x2 * x3 * x4,
            2.0 * x2 * T / tf**2,
        ]
    )
    return psi, jac, -dpsi_dtgo


def drift(x: Array, w: Array) -> Array:
    """A x + w of eq. (2): [vx, vz, wx, wz]."""
    return np.array([x[2], x[3], w[0], w[1]])


def state_vector(observation: Observation, problem: GuidanceProblem) -> Array:
    r, v = observation.r_m, observation.v_m_s
    return np.array([r[0] - problem.target_x_m, r[1], v[0], v[1]])


@dataclass(frozen=True)
class PaperCriticState:
    adaptive: AdaptiveState
    previous: Observation | None
    last_force_n: Array


@dataclass(frozen=True)
class PaperCritic:
    """Eqs. (10), (23), (25), (26), (28)-(31) with the Sec. 4 regressor."""

    name: ClassVar[str] = "paper-critic"
    r_weights: tuple[float, float] = (0.5, 0.8)
    cl: float = 1.0
    gain: float = 1.0
    sigma1: float = 1.0
    sigma2: float = 1.0
    integrator: WeightIntegrator = "implicit-euler"
    w_source: Literal["estimated", "gravity"] = "estimated"
    barrier_floor_m: float = 1e-3
    t_go_floor_s: float = 1e-3
    initial_weights: tuple[float, ...] = field(default=(0.0,) * N_WEIGHTS)

    def reset(self, problem: GuidanceProblem, observation: Observation) -> PaperCriticState:
        return PaperCriticState(
            AdaptiveState.start(np.array(self.initial_weights)), None, np.zeros(2)
        )

    def step(
        self, state: PaperCriticState, observation: Observation, problem: GuidanceProblem
    ) -> tuple[PaperCriticState, Array, StepInfo]:
        R = np.array(self.r_weights)
        x = state_vector(observation, problem)
        t_go = time_to_go_s(problem, observation.t_s, self.t_go_floor_s)
        d_hat = estimate_disturbance(state.previous, observation, state.last_force_n, problem)
        w = problem.gravity_vector_m_s2 + (d_hat if self.w_source == "estimated" else 0.0)
        _, jac, dpsi_dt = paper_regressor(x, t_go, problem.tf_s)
        weights = state.adaptive.weights
        _, phi = control_from_gradient(jac[:, 2:].T @ weights, observation.mass_kg, problem, R)
        xi = dpsi_dt + jac @ drift(x, w)  # eq. (25)
        theta = state_barrier(
            observation.r_m, problem, self.sigma1, self.sigma2, self.barrier_floor_m
        ) + minimised_input_term(phi, problem, R)  # eq. (26)
        dt = 0.0 if state.previous is None else observation.t_s - state.previous.t_s
        adaptive = adapt(
            state.adaptive, xi, theta, dt, self.cl, np.full(N_WEIGHTS, self.gain), self.integrator
        )
        force, _ = control_from_gradient(
            jac[:, 2:].T @ adaptive.weights, observation.mass_kg, problem, R
        )  # eq. (23)
        residual = float(adaptive.weights @ xi + theta)
        info = StepInfo(adaptive.weights.copy(), residual, d_hat)
        return PaperCriticState(adaptive, observation, force), force, info
