"""The critic's adaptive weight law, eqs. (28)-(31), for N vehicles at once.

eta1' = -cl eta1 + Xi Xi^T,  eta2' = -cl eta2 + Xi Theta   (29)
Omega = eta1 W + eta2                                       (28)
W'    = -M Omega                                            (31)

With Xi and Theta held over a sample of length dt, eq. (29) has the exact discretisation
eta(t+dt) = e^{-cl dt} eta + (1 - e^{-cl dt})/cl * (forcing). Eq. (31) is linear in W for fixed
eta and is integrated with implicit Euler by default, which is stable for any dt and gain.

Each vehicle's step is the same sequence of IEEE operations, BLAS products (one dgemv per row)
and LAPACK eigen-decomposition (one per row) whatever N is, so a row never depends on the others.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from service.guidance.exact import matvec
from service.guidance.problem import Array, Mask

try:  # the gufunc behind np.linalg.eigh: the same LAPACK call per matrix, without its wrapper
    from numpy.linalg import _umath_linalg

    _EIGH_LO: Any = _umath_linalg.eigh_lo
except (ImportError, AttributeError):  # pragma: no cover - numpy without the private module
    _EIGH_LO = None

WeightIntegrator = Literal["implicit-euler", "explicit-euler"]

_ONE = np.array(1.0)
_ZERO = np.array(0.0)


@dataclass(frozen=True)
class AdaptiveState:
    """eta1 (N, k, k), eta2 (N, k) and the weights W (N, k)."""

    eta1: Array
    eta2: Array
    weights: Array

    @staticmethod
    def start(weights: Array) -> AdaptiveState:
        """eta1(0) = 0, eta2(0) = 0 (Sec. 3.2) and the given initial weights (N, k)."""
        w = np.array(weights, dtype=float)
        n, k = w.shape
        return AdaptiveState(np.zeros((n, k, k)), np.zeros((n, k)), w)


def _clip(w: Array, bounds: tuple[float, float] | None) -> Array:
    """W clipped to ``bounds`` = (lo, hi) as ``lo if w < lo else w``, then ``hi if w > hi``."""
    if bounds is None:
        return w
    lo, hi = bounds
    if lo != 0.0 and hi != 0.0 and lo == lo and hi == hi:
        # np.maximum / np.minimum are those comparisons for a bound that is not a zero
        # (a zero's sign is where they differ) and not NaN
        return np.minimum(np.maximum(w, np.array(lo)), np.array(hi))
    w = np.where(w < lo, lo, w)
    return np.where(w > hi, hi, w)


def _all_finite(a: Array) -> bool:
    """Every entry of ``a`` finite: its sum is (an overflow of finite entries says False)."""
    total = float(a.sum())
    return total - total == 0.0


def _rows_finite(flat: Array) -> Mask:
    """Per row of (N, m): every entry finite (a finite row sum settles it for a row)."""
    finite: Mask = np.isfinite(flat.sum(axis=1))
    if np.count_nonzero(finite) < len(finite):
        finite = np.asarray(np.isfinite(flat).all(axis=1))
    return finite


def _eigh(matrices: Array) -> tuple[Array, Array]:
    """``np.linalg.eigh`` of each (k, k) matrix; a row LAPACK refuses comes back NaN."""
    if _EIGH_LO is not None:
        # the gufunc np.linalg.eigh calls ('L'), which fills a matrix it cannot decompose with
        # NaN and goes on; the caller ignores the floating-point flags it raises
        lam, vec = _EIGH_LO(matrices, signature="d->dd")
        return lam, vec
    try:  # pragma: no cover - the public function, row by row where LAPACK refuses
        return np.linalg.eigh(matrices)
    except np.linalg.LinAlgError:  # pragma: no cover
        lam, vec = np.full(matrices.shape[:-1], np.nan), np.full(matrices.shape, np.nan)
        for i, matrix in enumerate(matrices):
            with contextlib.suppress(np.linalg.LinAlgError):
                lam[i], vec[i] = np.linalg.eigh(matrix)
        return lam, vec


def adapt(
    state: AdaptiveState,
    xi: Array,
    theta: Array,
    dt_s: Array,
    cl: float,
    gain: Array | float,
    integrator: WeightIntegrator = "implicit-euler",
    bounds: tuple[float, float] | None = None,
) -> AdaptiveState:
    """Advance eqs. (29) and (31) by ``dt_s`` (N,) with Xi (N, k), Theta (N,) held; ``gain``
    is diag(M) (k,) (a float: the same gain for every weight).

    A vehicle whose step is not taken (dt <= 0), or whose forcing or result is not finite
    (overflow at absurd states), keeps its eta and W, so one bad sample can never poison the
    weights. With ``bounds`` = (lo, hi) the weights are then projected onto [lo, hi], whether
    or not the step was taken.

    Implicit Euler solves (I + dt M eta1) W' = W - dt M eta2 for diagonal M > 0: with
    S = M^(1/2) the matrix is S (I + dt S eta1 S) S^-1, and S eta1 S is symmetric positive
    semi-definite, so the solve goes through its eigen-decomposition: accurate per
    eigen-direction even when eta1 is rank-deficient and its scale is extreme.
    """
    with np.errstate(all="ignore"):
        return adapt_unchecked(state, xi, theta, dt_s, cl, gain, integrator, bounds)


def adapt_unchecked(
    state: AdaptiveState,
    xi: Array,
    theta: Array,
    dt_s: Array,
    cl: float,
    gain: Array | float,
    integrator: WeightIntegrator = "implicit-euler",
    bounds: tuple[float, float] | None = None,
) -> AdaptiveState:
    """:func:`adapt` for a caller that has floating-point errors ignored already."""
    g: Any = gain
    uniform = isinstance(gain, float | int)
    if not uniform:
        gains = np.broadcast_to(np.asarray(gain, dtype=float), (xi.shape[-1],))
        uniform = bool((gains == gains[0]).all())
        g = float(gains[0]) if uniform else gains  # M = g0 I: scalars, as for one float
    else:
        g = float(gain)
    n, k = xi.shape
    kk = k * k
    decay = np.exp(-cl * dt_s)
    blend = (_ONE - decay) / cl
    # eta1, eta2, Xi and Theta side by side, so one row sum checks them all for finiteness
    work = np.empty((n, kk + 2 * k + 1))
    eta1 = work[:, :kk].reshape(n, k, k)
    eta2 = work[:, kk : kk + k]
    work[:, kk + k : kk + 2 * k] = xi
    work[:, -1] = theta
    # decay eta + blend forcing, for eta1 and eta2 (the sum taken in either order is the same)
    np.multiply(xi[:, :, None], xi[:, None, :], out=eta1)
    eta1 *= blend[:, None, None]
    eta1 += decay[:, None, None] * state.eta1
    np.multiply(blend[:, None], xi, out=eta2)
    eta2 *= theta[:, None]
    eta2 += decay[:, None] * state.eta2
    taken: Mask = ~(dt_s <= _ZERO)  # dt <= 0: not taken (a NaN dt is taken)
    if not _all_finite(work):
        taken &= _rows_finite(work)
    w = state.weights
    all_taken = np.count_nonzero(taken) == n
    if integrator == "implicit-euler":
        s = np.sqrt(g)
        scaled = (s * eta1 * s) if uniform else (s[:, None] * eta1 * s)
        matrix = dt_s[:, None, None] * scaled
        lam, vec = _eigh(matrix if all_taken else np.where(taken[:, None, None], matrix, _ZERO))
        rhs = (
            (w - (dt_s * g)[:, None] * eta2) / s if uniform else (w - dt_s[:, None] * g * eta2) / s
        )
        spectral = matvec(np.swapaxes(vec, -1, -2), rhs) / (_ONE + np.maximum(lam, _ZERO))
        w_next = s * matvec(vec, spectral)
    else:
        step = (dt_s * g)[:, None] if uniform else dt_s[:, None] * g
        w_next = w - step * (matvec(np.ascontiguousarray(eta1), w) + eta2)
    if not _all_finite(w_next):
        taken &= _rows_finite(w_next)
    count = np.count_nonzero(taken)
    if count == n:
        return AdaptiveState(eta1, eta2, _clip(w_next, bounds))
    if count == 0:
        return state if bounds is None else AdaptiveState(state.eta1, state.eta2, _clip(w, bounds))
    return AdaptiveState(
        np.where(taken[:, None, None], eta1, state.eta1),
        np.where(taken[:, None], eta2, state.eta2),
        _clip(np.where(taken[:, None], w_next, w), bounds),
    )
