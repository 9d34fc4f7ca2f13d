"""The braking gate: where a coast ends and a constant-thrust final burn lands at tf.

The fuel-optimal descent (``pdg reference``) burns hard at first, coasts with the engine off and
brakes at the end (``docs/critic.md`` item 7). The gate is the state at which that final burn has
to begin, re-solved from every measured state:

* vertical: a burn at the fraction kappa of F_z,max (thrust acceleration A = kappa F_z,max / m,
  net n = A - g0) held for tau ends at rest at zf at tf, so it starts from z_g = zf + n tau^2/2
  with v_g = -n tau. A free fall from the present height z, after a change of vertical speed
  now, meets that state after T - tau exactly when
  tau^2 - 2 T tau + (2 (z - zf) + g0 T^2) / A = 0, whose smaller root is
  tau = T - sqrt(T^2 - (2 (z - zf) + g0 T^2) / A);
* horizontal: the coast speed v_c that, held until the gate and then braked uniformly to rest
  over tau, ends at x*: v_c = (x* - x) / (T - tau/2), so x_g = x* - v_c tau/2 with v_g = v_c.

Both axes then burn early (to reach the coast), coast together and brake together, which is where
a thrust vector's 2-norm makes the horizontal correction cheap. When no coast is left (the root
is not real, or tau is not in (0, T)), there is no gate: the final burn is due now.

The functions take one vehicle (``Observation``, ``GuidanceProblem``, floats) or N of them (the
batches, arrays of shape (N,)) alike: every operation is element-wise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from service.guidance.exact import pow_
from service.guidance.problem import Array, Mask


@dataclass(frozen=True)
class BrakingGate:
    """The gate T - tau from now: the state (x, z, vx, vz) the final burn of tau starts from;
    ``valid`` is False where no coast is left (there is no gate, the other fields are
    meaningless). Floats for one vehicle, arrays (N,) for a batch."""

    t_go_s: Any
    burn_s: Any
    x_m: Any
    z_m: Any
    vx_m_s: Any
    vz_m_s: Any
    valid: Any = True


def braking_gate(
    observation: Any, problem: Any, t_go_s: Any, thrust_fraction: float
) -> BrakingGate:
    """The gate for a final burn at ``thrust_fraction`` of F_z,max, ``t_go_s`` before tf."""
    x, z = observation.r_m[..., 0], observation.r_m[..., 1]
    T, g0 = t_go_s, problem.gravity_m_s2
    with np.errstate(all="ignore"):
        accel = thrust_fraction * problem.fz_max_n / observation.mass_kg
        discriminant = T * T - (2.0 * (z - problem.zf_m) + g0 * T * T) / accel
        tau = T - np.sqrt(discriminant)
        net = accel - g0
        coast = (problem.target_x_m - x) / (T - 0.5 * tau)
        return BrakingGate(
            T - tau,
            tau,
            problem.target_x_m - 0.5 * coast * tau,
            problem.zf_m + 0.5 * net * tau * tau,
            coast,
            -net * tau,
            (discriminant > 0.0) & (tau > 0.0) & (tau < T),
        )


def least_gated_fraction(z_m: Any, mass_kg: Any, t_go_s: Any, problem: Any) -> Any:
    """The burn fraction at and below which no gate exists from height ``z_m`` with ``t_go_s``
    to go: the discriminant above is positive exactly when A T^2 > 2 (z - zf) + g0 T^2, i.e.
    kappa > m (g0 + 2 (z - zf) / T^2) / F_z,max (hover's share of F_z,max plus what covering the
    height in the time left adds to it)."""
    with np.errstate(all="ignore"):
        need = problem.gravity_m_s2 + 2.0 * (z_m - problem.zf_m) / (t_go_s * t_go_s)
        return mass_kg * need / problem.fz_max_n


def coasting_fraction(z_m: Any, vz_m_s: Any, mass_kg: Any, t_go_s: Any, problem: Any) -> Any:
    """The burn fraction whose gate is reached by coasting alone: from (z, vz), a free fall of
    s = (2 (z - zf) + vz T) / (g0 T - vz) then a burn of tau = T - s at net n = (g0 s - vz) / tau
    ends at rest at zf at tf; kappa = m (n + g0) / F_z,max. NaN where there is no such coast
    (s < 0: the final burn is due now, or tau <= 0)."""
    g0, T = problem.gravity_m_s2, t_go_s
    with np.errstate(all="ignore"):
        coast = (2.0 * (z_m - problem.zf_m) + vz_m_s * T) / (g0 * T - vz_m_s)
        tau = T - coast
        net = (g0 * coast - vz_m_s) / tau
        kappa = mass_kg * (net + g0) / problem.fz_max_n
        return np.where((coast >= 0.0) & (tau > 0.0), kappa, np.nan)


_HALF, _TWO, _ZERO = np.array(0.5), np.array(2.0), np.array(0.0)


def gate_into(
    x: Array,
    z: Array,
    mass_kg: Array,
    t_go_s: Array,
    burn_thrust_n: Array,
    gravity_m_s2: Array,
    zf_m: Array,
    target_x_m: Array,
    aim: Array,
) -> tuple[Array, Mask]:
    """:func:`braking_gate` on arrays (N,), with ``burn_thrust_n`` = thrust_fraction * F_z,max,
    for a caller that has floating-point errors ignored: writes the gate's state
    [[x, z], [vx, vz]] into ``aim`` (2, 2, N) and returns (its t_go, valid)."""
    T, g0 = t_go_s, gravity_m_s2
    accel = burn_thrust_n / mass_kg
    discriminant = T * T - (_TWO * (z - zf_m) + g0 * T * T) / accel
    tau = T - np.sqrt(discriminant)
    net = accel - g0
    coast = np.divide(target_x_m - x, T - _HALF * tau, out=aim[1, 0])
    np.subtract(target_x_m, _HALF * coast * tau, out=aim[0, 0])
    np.add(zf_m, _HALF * net * tau * tau, out=aim[0, 1])
    np.multiply(-net, tau, out=aim[1, 1])
    valid = (discriminant > _ZERO) & (tau > _ZERO) & (tau < T)
    return T - tau, valid


def aim_errors(
    r_m: Array,
    v_m_s: Array,
    t_go_s: Any,
    gravity_m_s2: Any,
    target_m: Array,
    gate_r_m: Array | None = None,
    gate_v_m_s: Array | None = None,
    at_gate: Any = True,
    t_go_sq: Any = None,
) -> tuple[Array, Array]:
    """Zero-effort errors (ZEM, ZEV) over ``t_go_s``, axis first ([x, z] x ...): to the gate
    state (``gate_r_m``, ``gate_v_m_s``) where ``at_gate``, to ``target_m`` at rest elsewhere
    (or everywhere without a gate): ZEM = r_aim - (r + v T + g T^2/2), ZEV = v_aim - (v + g T),
    with g = (0, -g0); ``t_go_sq`` is t_go ** 2 if the caller has it."""
    gz = -gravity_m_s2
    free_r = r_m + v_m_s * t_go_s  # then the vertical axis falls
    free_r[1] += 0.5 * gz * (pow_(t_go_s, 2) if t_go_sq is None else t_go_sq)
    free_v = np.array(v_m_s, dtype=float)
    free_v[1] += gz * t_go_s
    if gate_r_m is None or gate_v_m_s is None:
        return target_m - free_r, -free_v
    return (
        np.where(at_gate, gate_r_m, target_m) - free_r,
        np.where(at_gate, gate_v_m_s - free_v, -free_v),
    )


def gate_errors(observation: Any, problem: Any, gate: BrakingGate) -> tuple[Any, Any, Any, Any]:
    """Zero-effort errors to the gate at its time, (ZEM_x, ZEM_z, ZEV_x, ZEV_z)."""
    zem, zev = aim_errors(
        np.asarray(observation.r_m).T,
        np.asarray(observation.v_m_s).T,
        gate.t_go_s,
        problem.gravity_m_s2,
        np.asarray(problem.target_m).T,
        np.array([gate.x_m, gate.z_m]),
        np.array([gate.vx_m_s, gate.vz_m_s]),
    )
    return zem[0], zem[1], zev[0], zev[1]
