"""The tanh-saturated control of eqs. (15)/(23) and the input cost U(u) of eqs. (11)/(16).

The per-step laws call the plain-float forms (``saturated_control``, ``box_ratio``,
``atanh_log1m_sq``, ``input_cost_from``): numpy's per-call overhead would cost far more than the
arithmetic on two elements. The transcendental functions still go through numpy, so both forms
give bit-identical results.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from service.guidance.problem import Array, GuidanceProblem

_S_MAX = 1.0 - 1e-12
"""U(u) clamps u_i / F_i,max to +-this, so a command exactly at the limit costs a finite amount."""


def saturated_control(
    dv_dvx: float,
    dv_dvz: float,
    mass_kg: float,
    fx_max: float,
    fz_max: float,
    rx: float,
    rz: float,
) -> tuple[float, float, float, float]:
    """Eq. (23) per axis: (u_x, u_z, phi_x, phi_z), u_i = -F_i tanh(phi_i) with
    phi_i = (dV/dv_i / m) / (2 R_i F_i)."""
    phix = (dv_dvx / mass_kg) / (2.0 * rx * fx_max)
    phiz = (dv_dvz / mass_kg) / (2.0 * rz * fz_max)
    tx, tz = np.tanh([phix, phiz]).tolist()
    return -fx_max * tx, -fz_max * tz, phix, phiz


def control_from_gradient(
    dv_dv: Array, mass_kg: float, problem: GuidanceProblem, r_weights: Array
) -> tuple[Array, Array]:
    """Eq. (23): u = -Fmax tanh(phi), phi = diag(1/(2 R_i F_i,max)) B^T dV/dx.

    ``dv_dv`` is dV/dv (the velocity rows of dV/dx); B^T dV/dx = dV/dv / m since B = [0; I/m].
    Returns (u, phi). |u_i| < F_i,max holds for every finite phi (eqs. 6, 7).
    """
    ux, uz, phix, phiz = saturated_control(
        float(dv_dv[0]),
        float(dv_dv[1]),
        mass_kg,
        problem.fx_max_n,
        problem.fz_max_n,
        float(r_weights[0]),
        float(r_weights[1]),
    )
    return np.array([ux, uz]), np.array([phix, phiz])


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


def atanh_log1m_sq(values: Sequence[float]) -> tuple[list[float], list[float]]:
    """(atanh v, ln(1 - v^2)) for each v, by numpy (one call each for all the values)."""
    return np.arctanh(values).tolist(), np.log1p([-(v * v) for v in values]).tolist()


def box_ratio(u: float, f_max: float) -> float:
    """u / F_max clamped to +-(1 - 1e-12) as U(u) uses it (np.clip order: a NaN stays NaN)."""
    return min(max(u / f_max, -_S_MAX), _S_MAX)


def input_cost_from(
    sx: float,
    sz: float,
    atanh_s: Sequence[float],
    log1m_s2: Sequence[float],
    fx_max: float,
    fz_max: float,
    rx: float,
    rz: float,
) -> float:
    """Eq. (16) at s_i = ``box_ratio``(u_i, F_i), given atanh(s_i) and ln(1 - s_i^2) (x first):
    sum_i R_i F_i^2 (2 s_i atanh(s_i) + ln(1 - s_i^2))."""
    return rx * (fx_max * fx_max) * (2.0 * sx * atanh_s[0] + log1m_s2[0]) + rz * (
        fz_max * fz_max
    ) * (2.0 * sz * atanh_s[1] + log1m_s2[1])


def input_cost(u: Array, problem: GuidanceProblem, r_weights: Array) -> float:
    """Eq. (16): U(u) = sum_i 2 F_i R_i u_i atanh(u_i/F_i) + F_i^2 R_i ln(1 - (u_i/F_i)^2).

    Non-negative and finite for |u_i| < F_i,max; the ratio is clamped just inside the box so a
    command exactly at the limit still yields a (large) finite cost.
    """
    fx, fz = problem.fx_max_n, problem.fz_max_n
    sx, sz = box_ratio(float(u[0]), fx), box_ratio(float(u[1]), fz)
    atanh_s, log1m_s2 = atanh_log1m_sq((sx, sz))
    return input_cost_from(
        sx, sz, atanh_s, log1m_s2, fx, fz, float(r_weights[0]), float(r_weights[1])
    )
