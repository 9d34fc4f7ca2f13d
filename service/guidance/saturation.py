"""The tanh-saturated control of eqs. (15)/(23) and the input cost U(u) of eqs. (11)/(16)."""

from __future__ import annotations

import numpy as np

from service.guidance.problem import Array, GuidanceProblem


def control_from_gradient(
    dv_dv: Array, mass_kg: float, problem: GuidanceProblem, r_weights: Array
) -> tuple[Array, Array]:
    """Eq. (23): u = -Fmax tanh(phi), phi = diag(1/(2 R_i F_i,max)) B^T dV/dx.

    ``dv_dv`` is dV/dv (the velocity rows of dV/dx); B^T dV/dx = dV/dv / m since B = [0; I/m].
    Returns (u, phi). |u_i| < F_i,max holds for every finite phi (eqs. 6, 7).
    """
    fmax = problem.thrust_max_n
    phi = (dv_dv / mass_kg) / (2.0 * r_weights * fmax)
    return -fmax * np.tanh(phi), phi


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


def minimised_input_term(phi: Array, problem: GuidanceProblem, r_weights: Array) -> float:
    """sum_i F_i,max^2 R_i ln(1 - tanh^2 phi_i): dV/dx B u* + U(u*) at the optimum (eq. 17)."""
    fmax = problem.thrust_max_n
    return float(np.sum(fmax**2 * r_weights * log_one_minus_tanh_sq(phi)))


def input_cost(u: Array, problem: GuidanceProblem, r_weights: Array) -> float:
    """Eq. (16): U(u) = sum_i 2 F_i R_i u_i atanh(u_i/F_i) + F_i^2 R_i ln(1 - (u_i/F_i)^2).

    Non-negative and finite for |u_i| < F_i,max; the ratio is clamped just inside the box so a
    command exactly at the limit still yields a (large) finite cost.
    """
    fmax = problem.thrust_max_n
    s = np.clip(u / fmax, -1.0 + 1e-12, 1.0 - 1e-12)
    return float(np.sum(r_weights * fmax**2 * (2.0 * s * np.arctanh(s) + np.log1p(-(s**2)))))
