"""The critic's adaptive weight law, eqs. (28)-(31).

eta1' = -cl eta1 + Xi Xi^T,  eta2' = -cl eta2 + Xi Theta   (29)
Omega = eta1 W + eta2                                       (28)
W'    = -M Omega                                            (31)

With Xi and Theta held over a sample of length dt, eq. (29) has the exact discretisation
eta(t+dt) = e^{-cl dt} eta + (1 - e^{-cl dt})/cl * (forcing). Eq. (31) is linear in W for fixed
eta and is integrated with implicit Euler by default, which is stable for any dt and gain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from service.guidance.problem import Array

WeightIntegrator = Literal["implicit-euler", "explicit-euler"]


@dataclass(frozen=True)
class AdaptiveState:
    eta1: Array
    eta2: Array
    weights: Array

    @staticmethod
    def start(weights: Array) -> AdaptiveState:
        """eta1(0) = 0, eta2(0) = 0 (Sec. 3.2) and the given initial weights."""
        n = len(weights)
        return AdaptiveState(np.zeros((n, n)), np.zeros(n), np.array(weights, dtype=float))


def adapt(
    state: AdaptiveState,
    xi: Array,
    theta: float,
    dt_s: float,
    cl: float,
    gain: Array,
    integrator: WeightIntegrator = "implicit-euler",
) -> AdaptiveState:
    """Advance eqs. (29) and (31) by ``dt_s`` with Xi, Theta held; ``gain`` is diag(M).

    A step whose forcing or result is not finite (overflow at absurd states) leaves the state
    unchanged, so one bad sample can never poison the weights.
    """
    if dt_s <= 0.0 or not (np.all(np.isfinite(xi)) and math.isfinite(theta)):
        return state
    decay = math.exp(-cl * dt_s)
    blend = (1.0 - decay) / cl
    eta1 = decay * state.eta1 + blend * np.outer(xi, xi)
    eta2 = decay * state.eta2 + blend * xi * theta
    w = state.weights
    with np.errstate(all="ignore"):
        if integrator == "implicit-euler":
            w_next = _implicit_step(w, eta1, eta2, gain, dt_s)
        else:
            w_next = w - dt_s * gain * (eta1 @ w + eta2)
    if not (
        np.all(np.isfinite(eta1)) and np.all(np.isfinite(eta2)) and np.all(np.isfinite(w_next))
    ):
        return state
    return AdaptiveState(eta1, eta2, np.asarray(w_next, dtype=float))


def _implicit_step(w: Array, eta1: Array, eta2: Array, gain: Array, dt_s: float) -> Array:
    """Solve (I + dt M eta1) w' = w - dt M eta2 for diagonal M > 0.

    With S = M^(1/2) the matrix is S (I + dt S eta1 S) S^-1, and S eta1 S is symmetric positive
    semi-definite, so the solve goes through its eigen-decomposition: accurate per eigen-direction
    even when eta1 is rank-deficient and its scale is extreme.
    """
    s = np.sqrt(gain)
    lam, vec = np.linalg.eigh(dt_s * (s[:, None] * eta1 * s[None, :]))
    rhs = (w - dt_s * gain * eta2) / s
    return np.asarray(s * (vec @ ((vec.T @ rhs) / (1.0 + np.maximum(lam, 0.0)))), dtype=float)
