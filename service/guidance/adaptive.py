"""The critic's adaptive weight law, eqs. (28)-(31).

eta1' = -cl eta1 + Xi Xi^T,  eta2' = -cl eta2 + Xi Theta   (29)
Omega = eta1 W + eta2                                       (28)
W'    = -M Omega                                            (31)

With Xi and Theta held over a sample of length dt, eq. (29) has the exact discretisation
eta(t+dt) = e^{-cl dt} eta + (1 - e^{-cl dt})/cl * (forcing). Eq. (31) is linear in W for fixed
eta and is integrated with implicit Euler by default, which is stable for any dt and gain.

A critic has a handful of weights, so numpy's per-call overhead costs more than the arithmetic:
vectors are handled as plain floats and the matrices with as few array operations as possible.
Every operation is the one the straightforward array code performs, in the same order, so the
results are bit-identical to it (the closed loop behind the cone filter amplifies a difference
in the last bit into a visibly different descent).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from service.guidance.problem import Array

WeightIntegrator = Literal["implicit-euler", "explicit-euler"]

_NO_OVERFLOW = 1e300
"""While sqrt(M) |rhs| stays below this, the products with the (unit) eigenvectors cannot
overflow, so the implicit step needs no numpy error-state guard."""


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
    gain: Array | float,
    integrator: WeightIntegrator = "implicit-euler",
    bounds: tuple[float, float] | None = None,
) -> AdaptiveState:
    """Advance eqs. (29) and (31) by ``dt_s`` with Xi, Theta held; ``gain`` is diag(M) (a float:
    the same gain for every weight).

    A step whose forcing or result is not finite (overflow at absurd states) leaves the state
    unchanged, so one bad sample can never poison the weights. With ``bounds`` = (lo, hi) the
    weights are then projected onto [lo, hi] (np.clip), whether or not the step was taken.
    """
    xi = np.asarray(xi, dtype=float)
    xs = xi.tolist()
    if dt_s <= 0.0 or not (all(map(math.isfinite, xs)) and math.isfinite(theta)):
        return _project(state, state.eta1, state.eta2, state.weights.tolist(), bounds)
    decay = math.exp(-cl * dt_s)
    blend = (1.0 - decay) / cl
    if isinstance(gain, float | int):
        gains = [float(gain)] * len(xs)
    else:
        gains = np.asarray(gain, dtype=float).tolist()
    if len(xs) == 4 and integrator == "implicit-euler" and _plain_gain(gains, dt_s):
        fast = _implicit_euler_4(state, xs, theta, decay, blend, gains[0], dt_s, bounds)
        if fast is not None:
            return fast
    # eq. (29); xi[:, None] * xi is np.outer(xi, xi)
    eta1 = xi[:, None] * xi
    eta1 *= blend
    eta1 += decay * state.eta1
    eta2 = [decay * e + blend * x * theta for e, x in zip(state.eta2.tolist(), xs, strict=True)]
    w = state.weights.tolist()
    # eq. (31)
    if integrator == "implicit-euler":
        try:
            w_next = _implicit_step(w, eta1, eta2, gains, dt_s)
        except np.linalg.LinAlgError:  # eigh refuses non-finite input: skip this sample
            return _project(state, state.eta1, state.eta2, state.weights.tolist(), bounds)
    else:
        with np.errstate(all="ignore"):
            omega = (eta1 @ state.weights).tolist()
        w_next = [
            w_i - dt_s * g * (o + e) for w_i, g, o, e in zip(w, gains, omega, eta2, strict=True)
        ]
    if not (
        _all_finite(eta1) and all(map(math.isfinite, eta2)) and all(map(math.isfinite, w_next))
    ):
        return _project(state, state.eta1, state.eta2, state.weights.tolist(), bounds)
    return _project(None, eta1, np.array(eta2), w_next, bounds)


def _all_finite(matrix: Array) -> bool:
    """np.all(np.isfinite(matrix)); a finite sum settles it in one call."""
    return math.isfinite(np.add.reduce(matrix, axis=None)) or bool(np.isfinite(matrix).all())


def _clip(w: float, lo: float, hi: float) -> float:
    """np.clip(w, lo, hi) = minimum(maximum(w, lo), hi) for one float; a NaN stays NaN."""
    w = lo if w < lo else w
    return hi if w > hi else w


def _project(
    state: AdaptiveState | None,
    eta1: Array,
    eta2: Array,
    weights: list[float],
    bounds: tuple[float, float] | None,
) -> AdaptiveState:
    """AdaptiveState(eta1, eta2, W) with W clipped to ``bounds``; ``state`` itself where it
    already holds exactly that."""
    if bounds is not None:
        lo, hi = bounds
        weights = [_clip(w, lo, hi) for w in weights]
    elif state is not None:
        return state
    return AdaptiveState(eta1, eta2, np.array(weights))


def _plain_gain(gain: list[float], dt_s: float) -> bool:
    """M = g0 I with 0 < g0 <= 1 and dt g0 <= 1: S eta1 S is then (s eta1_ij) s element by
    element and no larger than eta1, so the implicit step cannot overflow silently."""
    g0 = gain[0]
    return 0.0 < g0 <= 1.0 and dt_s * g0 <= 1.0 and gain.count(g0) == len(gain)


def _implicit_euler_4(
    state: AdaptiveState,
    xi: list[float],
    theta: float,
    decay: float,
    blend: float,
    g0: float,
    dt_s: float,
    bounds: tuple[float, float] | None,
) -> AdaptiveState | None:
    """Eqs. (29) and (31) for four weights and M = g0 I (``_plain_gain``), written out element by
    element: the same operations as the array code in ``adapt``, without numpy's per-call cost
    on 16 elements. None defers to that code (a result that may not be finite)."""
    x0, x1, x2, x3 = xi
    a00, a01, a02, a03, a10, a11, a12, a13, a20, a21, a22, a23, a30, a31, a32, a33 = (
        state.eta1.ravel().tolist()
    )
    d, b = decay, blend
    # eta1' = decay eta1 + blend Xi Xi^T
    e00, e01, e02, e03 = (
        d * a00 + b * (x0 * x0),
        d * a01 + b * (x0 * x1),
        d * a02 + b * (x0 * x2),
        d * a03 + b * (x0 * x3),
    )
    e10, e11, e12, e13 = (
        d * a10 + b * (x1 * x0),
        d * a11 + b * (x1 * x1),
        d * a12 + b * (x1 * x2),
        d * a13 + b * (x1 * x3),
    )
    e20, e21, e22, e23 = (
        d * a20 + b * (x2 * x0),
        d * a21 + b * (x2 * x1),
        d * a22 + b * (x2 * x2),
        d * a23 + b * (x2 * x3),
    )
    e30, e31, e32, e33 = (
        d * a30 + b * (x3 * x0),
        d * a31 + b * (x3 * x1),
        d * a32 + b * (x3 * x2),
        d * a33 + b * (x3 * x3),
    )
    # eta2' = decay eta2 + blend Xi Theta
    c0, c1, c2, c3 = state.eta2.tolist()
    n0, n1, n2, n3 = (
        d * c0 + b * x0 * theta,
        d * c1 + b * x1 * theta,
        d * c2 + b * x2 * theta,
        d * c3 + b * x3 * theta,
    )
    # a finite sum means finite terms (an inf or NaN term cannot cancel to a finite sum)
    if not math.isfinite(
        e00 + e01 + e02 + e03 + e10 + e11 + e12 + e13
        + e20 + e21 + e22 + e23 + e30 + e31 + e32 + e33 + n0 + n1 + n2 + n3
    ):  # fmt: skip
        return None
    # dt S eta1' S; eigh reads the lower triangle only, mirrored here
    s = math.sqrt(g0)
    m00, m11, m22, m33 = (
        dt_s * (s * e00 * s),
        dt_s * (s * e11 * s),
        dt_s * (s * e22 * s),
        dt_s * (s * e33 * s),
    )
    m10, m20, m30 = dt_s * (s * e10 * s), dt_s * (s * e20 * s), dt_s * (s * e30 * s)
    m21, m31, m32 = dt_s * (s * e21 * s), dt_s * (s * e31 * s), dt_s * (s * e32 * s)
    mat = np.array(
        [m00, m10, m20, m30, m10, m11, m21, m31, m20, m21, m22, m32, m30, m31, m32, m33]
    ).reshape(4, 4)
    try:
        lam, vec = np.linalg.eigh(mat)
    except np.linalg.LinAlgError:
        return None
    dg = dt_s * g0
    w0, w1, w2, w3 = state.weights.tolist()
    r0, r1, r2, r3 = (w0 - dg * n0) / s, (w1 - dg * n1) / s, (w2 - dg * n2) / s, (w3 - dg * n3) / s
    if not s * max(abs(r0), abs(r1), abs(r2), abs(r3)) < _NO_OVERFLOW:
        return None
    out = vec @ ((vec.T @ np.array([r0, r1, r2, r3])) / (1.0 + np.maximum(lam, 0.0)))
    o0, o1, o2, o3 = out.tolist()
    v0, v1, v2, v3 = s * o0, s * o1, s * o2, s * o3
    if not math.isfinite(v0 + v1 + v2 + v3):
        return None
    if bounds is not None:
        lo, hi = bounds
        v0, v1, v2, v3 = _clip(v0, lo, hi), _clip(v1, lo, hi), _clip(v2, lo, hi), _clip(v3, lo, hi)
    eta1 = np.array(
        [e00, e01, e02, e03, e10, e11, e12, e13, e20, e21, e22, e23, e30, e31, e32, e33]
    ).reshape(4, 4)
    return AdaptiveState(eta1, np.array([n0, n1, n2, n3]), np.array([v0, v1, v2, v3]))


def _implicit_step(
    w: list[float], eta1: Array, eta2: list[float], gain: list[float], dt_s: float
) -> list[float]:
    """Solve (I + dt M eta1) w' = w - dt M eta2 for diagonal M > 0.

    With S = M^(1/2) the matrix is S (I + dt S eta1 S) S^-1, and S eta1 S is symmetric positive
    semi-definite, so the solve goes through its eigen-decomposition: accurate per eigen-direction
    even when eta1 is rank-deficient and its scale is extreme.
    """
    if _plain_gain(gain, dt_s):
        g0 = gain[0]
        s = math.sqrt(g0)
        mat = eta1 * s
        mat *= s
        mat *= dt_s
        lam, vec = np.linalg.eigh(mat)
        dg = dt_s * g0
        rhs = [(w_i - dg * e) / s for w_i, e in zip(w, eta2, strict=True)]
        if s * max(map(abs, rhs)) < _NO_OVERFLOW:  # False for inf and NaN too
            out = vec @ ((vec.T @ np.array(rhs)) / (1.0 + np.maximum(lam, 0.0)))
            return [s * x for x in out.tolist()]
    g = np.array(gain)
    with np.errstate(all="ignore"):
        s_vec = np.sqrt(g)
        lam, vec = np.linalg.eigh(dt_s * (s_vec[:, None] * eta1 * s_vec[None, :]))
        rhs_vec = (np.array(w) - dt_s * g * np.array(eta2)) / s_vec
        out = s_vec * (vec @ ((vec.T @ rhs_vec) / (1.0 + np.maximum(lam, 0.0))))
    return out.tolist()
