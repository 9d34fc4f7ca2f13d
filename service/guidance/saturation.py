"""The tanh-saturated control of eqs. (15)/(23) and the input cost U(u) of eqs. (11)/(16).

The public functions take [x, z] on the last axis: one vehicle's (2,) arrays with a
``GuidanceProblem``, or N vehicles' (N, 2) with a ``ProblemBatch``. The laws call the
axis-first forms (``saturated_control``, ``input_cost_xz``: [x, z] on the first axis, (2, N)),
whose element-wise loops run along the vehicles.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.guidance.problem import Array

_S_MAX = 1.0 - 1e-12
"""U(u) clamps u_i / F_i,max to +-this, so a command exactly at the limit costs a finite amount."""


def _axis_first(r_weights: Any, ndim: int) -> Array:
    """R = [R_x, R_z] shaped to broadcast against (2, ...) arrays of ``ndim`` dimensions."""
    return np.asarray(r_weights, dtype=float).reshape((2,) + (1,) * (ndim - 1))


def saturated_control(
    dv_dv: Array, mass_kg: Any, fmax: Array, r_weights: Any
) -> tuple[Array, Array]:
    """Eq. (23) axis first: (u, phi) with phi_i = (dV/dv_i / m) / (2 R_i F_i,max) and
    u_i = -F_i,max tanh(phi_i); ``dv_dv`` and ``fmax`` are (2, ...)."""
    phi = (dv_dv / mass_kg) / ((2.0 * _axis_first(r_weights, np.ndim(dv_dv))) * fmax)
    return -fmax * np.tanh(phi), phi


def control_from_gradient(
    dv_dv: Array, mass_kg: Any, problem: Any, r_weights: Any
) -> tuple[Array, Array]:
    """Eq. (23): u = -Fmax tanh(phi), phi = diag(1/(2 R_i F_i,max)) B^T dV/dx.

    ``dv_dv`` is dV/dv (the velocity rows of dV/dx); B^T dV/dx = dV/dv / m since B = [0; I/m].
    Returns (u, phi). |u_i| < F_i,max holds for every finite phi (eqs. 6, 7).
    """
    dv = np.asarray(dv_dv, dtype=float)
    u, phi = saturated_control(dv.T, mass_kg, problem.thrust_max_n.T, r_weights)
    return np.ascontiguousarray(u.T), np.ascontiguousarray(phi.T)


def log_one_minus_tanh_sq(phi: Array) -> Array:
    """ln(1 - tanh^2 phi) = -ln(1 + sinh^2 phi): log1p keeps small |phi| accurate, and the
    exponential form avoids overflow for large |phi|."""
    a = np.abs(np.asarray(phi, dtype=float))
    small = np.minimum(a, 20.0)
    return np.where(
        a < 20.0,
        -np.log1p(np.sinh(small) ** 2),
        -2.0 * (a + np.log1p(np.exp(-2.0 * a)) - np.log(2.0)),
    )


def minimised_input_term(phi: Array, problem: Any, r_weights: Any) -> Any:
    """sum_i F_i,max^2 R_i ln(1 - tanh^2 phi_i): dV/dx B u* + U(u*) at the optimum (eq. 17)."""
    fmax = problem.thrust_max_n
    return np.sum(fmax**2 * np.asarray(r_weights) * log_one_minus_tanh_sq(phi), axis=-1)


def input_cost_xz(u: Array, fmax: Array, r_weights: Any) -> Any:
    """Eq. (16) axis first: ``u`` and ``fmax`` are (2, ...); see :func:`input_cost`."""
    s = np.minimum(np.maximum(u / fmax, -_S_MAX), _S_MAX)
    terms = (_axis_first(r_weights, np.ndim(u)) * (fmax * fmax)) * (
        2.0 * s * np.arctanh(s) + np.log1p(-(s * s))
    )
    return terms[0] + terms[1]


def input_cost(u: Array, problem: Any, r_weights: Any) -> Any:
    """Eq. (16): U(u) = sum_i 2 F_i R_i u_i atanh(u_i/F_i) + F_i^2 R_i ln(1 - (u_i/F_i)^2).

    Non-negative and finite for |u_i| < F_i,max; the ratio is clamped just inside the box so a
    command exactly at the limit still yields a (large) finite cost.
    """
    return input_cost_xz(np.asarray(u, dtype=float).T, problem.thrust_max_n.T, r_weights)
