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

The law steps N vehicles at once, element by element, with one BLAS / LAPACK call per vehicle
for the products and the eigen-decomposition.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Literal

import numpy as np

from service.guidance.adaptive import AdaptiveState, WeightIntegrator, adapt
from service.guidance.batch import ObservationBatch, ProblemBatch, StepInfoBatch
from service.guidance.constraints import state_barrier
from service.guidance.estimation import estimate_disturbance_many
from service.guidance.exact import dot, matvec, pow_
from service.guidance.law import OneVehicle
from service.guidance.problem import Array, Mask, time_to_go_s
from service.guidance.saturation import control_from_gradient, minimised_input_term

N_WEIGHTS = 8


def paper_regressor(
    x: Array, t_go_s: Array | float, tf_s: Array | float
) -> tuple[Array, Array, Array]:
    """Sec. 4 regressor psi(x, t_go), its Jacobian dpsi/dx and dpsi/dt (t_go = tf - t):
    x (..., 4) gives psi (..., 8), dpsi/dx (..., 8, 4) and dpsi/dt (..., 8)."""
    x1, x2, x3, x4 = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
    T, tf = t_go_s, tf_s
    s1, c1, s4, c4 = np.sin(x1), np.cos(x1), np.sin(x4), np.cos(x4)
    s24, c24 = np.sin(x2 * x4), np.cos(x2 * x4)
    p7 = x2 * x3 * x4 * T
    T2, T3, T4 = pow_(T, 2), pow_(T, 3), pow_(T, 4)
    tf2, tf3, tf4 = pow_(tf, 2), pow_(tf, 3), pow_(tf, 4)
    psi = np.stack(
        [
            x1 * T / tf,
            x2 * pow_(x3, 2) * T3 / tf4,
            x4 * T4 / tf3,
            s24 * T2 / tf2,
            x3 * T / tf2,
            x4 * T / tf,
            s1 * s4 * p7,
            x2 * T2 / tf2,
        ],
        axis=-1,
    )
    jac = np.zeros((*np.shape(x1), N_WEIGHTS, 4))
    jac[..., 0, 0] = T / tf
    jac[..., 1, 1] = pow_(x3, 2) * T3 / tf4
    jac[..., 1, 2] = 2.0 * x2 * x3 * T3 / tf4
    jac[..., 2, 3] = T4 / tf3
    jac[..., 3, 1] = x4 * c24 * T2 / tf2
    jac[..., 3, 3] = x2 * c24 * T2 / tf2
    jac[..., 4, 2] = T / tf2
    jac[..., 5, 3] = T / tf
    jac[..., 6, 0] = c1 * s4 * p7
    jac[..., 6, 1] = s1 * s4 * x3 * x4 * T
    jac[..., 6, 2] = s1 * s4 * x2 * x4 * T
    jac[..., 6, 3] = s1 * (c4 * p7 + s4 * x2 * x3 * T)
    jac[..., 7, 1] = T2 / tf2
    dpsi_dtgo = np.stack(
        [
            x1 / tf,
            3.0 * x2 * pow_(x3, 2) * T2 / tf4,
            4.0 * x4 * T3 / tf3,
            2.0 * s24 * T / tf2,
            x3 / tf2,
            x4 / tf,
            s1 * s4 * x2 * x3 * x4,
            2.0 * x2 * T / tf2,
        ],
        axis=-1,
    )
    return psi, jac, -dpsi_dtgo


def drift(x: Array, w: Array) -> Array:
    """A x + w of eq. (2): [vx, vz, wx, wz] (..., 4)."""
    return np.concatenate([x[..., 2:], w], axis=-1)


def state_vector(observations: ObservationBatch, problems: ProblemBatch) -> Array:
    """x = [rx - x*, rz, vx, vz] (N, 4)."""
    r, v = observations.r_m, observations.v_m_s
    return np.stack([r[:, 0] - problems.target_x_m, r[:, 1], v[:, 0], v[:, 1]], axis=-1)


@dataclass(frozen=True)
class PaperCriticState:
    """The weight law's state, the previous observation (``has_previous`` False before the
    first step) and the last command (N, 2)."""

    adaptive: AdaptiveState
    previous: ObservationBatch
    has_previous: Mask
    last_force_n: Array


@dataclass(frozen=True)
class PaperCritic(OneVehicle):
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

    def reset_many(
        self, problems: ProblemBatch, observations: ObservationBatch
    ) -> PaperCriticState:
        n = len(observations)
        weights = np.broadcast_to(np.array(self.initial_weights, dtype=float), (n, N_WEIGHTS))
        return PaperCriticState(
            AdaptiveState.start(weights), observations, np.zeros(n, dtype=bool), np.zeros((n, 2))
        )

    def step_many(
        self, state: PaperCriticState, observations: ObservationBatch, problems: ProblemBatch
    ) -> tuple[PaperCriticState, Array, StepInfoBatch]:
        obs = observations
        x = state_vector(obs, problems)
        t_go = time_to_go_s(problems, obs.t_s, self.t_go_floor_s)
        d_hat = estimate_disturbance_many(
            state.previous, state.has_previous, obs, state.last_force_n, problems
        )
        w = problems.gravity_vector_m_s2 + (d_hat if self.w_source == "estimated" else 0.0)
        _, jac, dpsi_dt = paper_regressor(x, t_go, problems.tf_s)
        dv_rows = np.swapaxes(jac[:, :, 2:], -1, -2)  # dpsi/dv transposed: (N, 2, 8)
        m = obs.mass_kg
        _, phi = control_from_gradient(
            matvec(dv_rows, state.adaptive.weights), m, problems, self.r_weights
        )
        xi = dpsi_dt + matvec(jac, drift(x, w))  # eq. (25)
        theta = state_barrier(
            obs.r_m, problems, self.sigma1, self.sigma2, self.barrier_floor_m
        ) + minimised_input_term(phi, problems, self.r_weights)  # eq. (26)
        dt = np.where(state.has_previous, obs.t_s - state.previous.t_s, 0.0)
        gains = np.full(N_WEIGHTS, self.gain)
        adaptive = adapt(state.adaptive, xi, theta, dt, self.cl, gains, self.integrator)
        force, _ = control_from_gradient(
            matvec(dv_rows, adaptive.weights), m, problems, self.r_weights
        )  # eq. (23)
        residual = dot(adaptive.weights, xi) + theta
        info = StepInfoBatch(adaptive.weights, residual, d_hat)
        n = len(obs)
        return PaperCriticState(adaptive, obs, np.ones(n, dtype=bool), force), force, info
