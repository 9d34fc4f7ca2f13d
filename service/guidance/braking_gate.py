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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from service.guidance.problem import GuidanceProblem, Observation


@dataclass(frozen=True)
class BrakingGate:
    """The gate T - tau from now: the state (x, z, vx, vz) the final burn of tau starts from."""

    t_go_s: float
    burn_s: float
    x_m: float
    z_m: float
    vx_m_s: float
    vz_m_s: float


def braking_gate(
    observation: Observation, problem: GuidanceProblem, t_go_s: float, thrust_fraction: float
) -> BrakingGate | None:
    """The gate for a final burn at ``thrust_fraction`` of F_z,max, ``t_go_s`` before tf; None
    when no coast is left."""
    x, z = observation.r_m.tolist()
    T, g0 = t_go_s, problem.gravity_m_s2
    accel = thrust_fraction * problem.fz_max_n / observation.mass_kg
    discriminant = T * T - (2.0 * (z - problem.zf_m) + g0 * T * T) / accel
    if not discriminant > 0.0:
        return None
    tau = T - math.sqrt(discriminant)
    if not 0.0 < tau < T:
        return None
    net = accel - g0
    coast = (problem.target_x_m - x) / (T - 0.5 * tau)
    return BrakingGate(
        T - tau,
        tau,
        problem.target_x_m - 0.5 * coast * tau,
        problem.zf_m + 0.5 * net * tau * tau,
        coast,
        -net * tau,
    )


def gate_errors(
    observation: Observation, problem: GuidanceProblem, gate: BrakingGate
) -> tuple[float, float, float, float]:
    """Zero-effort errors to the gate at its time, (ZEM_x, ZEM_z, ZEV_x, ZEV_z):
    ZEM = r_g - (r + v T_g + g T_g^2/2), ZEV = v_g - (v + g T_g), with g = (0, -g0)."""
    rx, rz = observation.r_m.tolist()
    vx, vz = observation.v_m_s.tolist()
    gz = -problem.gravity_m_s2
    T = gate.t_go_s
    return (
        gate.x_m - (rx + vx * T),
        gate.z_m - (rz + vz * T + 0.5 * gz * T**2),
        gate.vx_m_s - vx,
        gate.vz_m_s - (vz + gz * T),
    )
