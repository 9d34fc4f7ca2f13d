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
            lhs = np.eye(len(w)) + dt_s * gain[:, None] * eta1
            try:
                w_next = np.linalg.solve(lhs, w - dt_s * gain * eta2)
            except np.linalg.LinAlgError:
                return state
        else:
            w_next = w - dt_s * gain * (eta1 @ w + eta2)
    if not (
        np.all(np.isfinite(eta1)) and np.all(np.isfinite(eta2)) and np.all(np.isfinite(w_next))
    ):
        return state
    return AdaptiveState(eta1, eta2, np.asarray(w_next, dtype=float))
