"""The project's critic-only law: a saturation-aware, terminal-constrained critic that lands.

Same architecture as the paper: a critic V = m^2 W^T psi(x, t_go), the tanh-saturated control of
eq. (23) and the adaptive weight law (28)-(31); no actor. ``docs/critic.md`` derives it and
lists every deviation from the paper. In short, per axis i in (x, z):

* a_i = 6 ZEM_i/T^2 - 2 ZEV_i/T is the energy-optimal demand and y_i = m a_i / F_i,max.
* psi_i = [R_i F_i^2 T G(y_i) / (2 m^2),  3 R_i (ZEM_i - T ZEV_i)^2 / T^3], where
  G' = g, g = atanh on |y| <= y_c, continued linearly beyond. Then B^T dV/dx gives
  phi_i = -W_ia g(y_i), so eq. (23) returns u_i = F_i tanh(W_ia g(y_i)): at W_ia = 1 it is exactly
  the unsaturated ZEM/ZEV command, with the tanh compression inverted analytically rather than
  offset by a hand-set boost, and a smooth approach to the limit beyond.
* For small y, G(y) ~ y^2/2 and V with W = 1 is the exact quadratic-input cost-to-go
  R m^2 (12 ZEM^2/T^3 - 12 ZEM ZEV/T^2 + 4 ZEV^2/T): the terminal constraint r(tf) = r*,
  v(tf) = 0 lives in the value function and W = 0 is not where learning starts.
* The residual is the Bellman residual of the applied policy in gradient form,
  Xi = dpsi/dt + dpsi/dx (A x + B u + w), Theta = (X + U(u)) / m^2 (eqs. 25, 26 recast), normalised
  by sqrt(1 + |Xi|^2).
* Only W_ia reaches the control, as a positive gain on both ZEM and ZEV. The closed loop
  dZEM/dt = -T a, dZEV/dt = -a then has modes T^lambda with lambda^2 - (1 + 4 W) lambda + 6 W = 0,
  which converge for every W > 0. The path does not: a gain away from 1 also scales the
  gravity-carrying part of the demand and bends the descent into the ground (fixed W = 0.9 or
  1.5 crash, measured). The weights are therefore projected onto a narrow trust region.
* Fuel: the demand aims not at the target but at the braking gate
  (``service.guidance.braking_gate``): the state from which a final burn at a fraction kappa
  of F_z,max lands at tf, reached by a coast, re-solved from every state and held fixed over the
  sample. The lander burns early, coasts and brakes on both axes together, as the fuel-optimal
  descent does; 1 s before the gate the aim switches (latched) to the target. The weights adapt
  only from then on, while the aim is fixed. kappa comes from the vehicle's announcement and
  first state, not from a constant (``Critic.burn_thrust_n``, docs/critic.md item 7): the least
  fraction that has a gate at all, kappa_0 (hover plus what the height in the time left adds),
  plus the share b (1 - kappa_0) of the margin above it, so a vehicle with little margin keeps
  most of it in hand; raised toward a coast-only gate where the lander is slower than the gate
  needs. No gate at any thrust (kappa_0 >= 1): the law aims at the target and reports
  ``no_gate``.
* The alternative to the gate: a scheduled gain, a = k(T) a_zz + (k(T) - 1) g, which corrects the
  zero-effort errors early while gravity is carried as it is; psi_a becomes psi_a(y)/k, which
  keeps eq. (23) returning F tanh(W g(y)). Worst fuel ratio 1.063 with (4, 10 s, 25 s).

The law steps N vehicles at once (``step_many``); every operation is element-wise or one BLAS /
LAPACK call per vehicle, so each row equals the vehicle stepped alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np

from service.guidance.adaptive import AdaptiveState, WeightIntegrator, adapt_unchecked
from service.guidance.batch import ObservationBatch, ProblemBatch, StepInfoBatch, all_true, put
from service.guidance.braking_gate import (
    BrakingGate,
    coasting_fraction,
    gate_into,
    least_gated_fraction,
)
from service.guidance.estimation import disturbance_unchecked
from service.guidance.exact import dot, matvec, max_, pow_
from service.guidance.law import OneVehicle
from service.guidance.problem import Array, GuidanceProblem, Mask, Observation, time_to_go_s

N_WEIGHTS = 4
"""[W_xa, W_xh, W_za, W_zh]."""

_JACOBIAN_ENTRIES = ([0, 2, 0, 2, 1, 3], [0, 1, 2, 3, 0, 1])
"""Where the non-zero entries of dpsi/dx sit (rows [a_x, h_x, a_z, h_z], columns
[rx, rz, vx, vz]): dpsi_a/dr, dpsi_a/dv, dpsi_h/dr, each for x then z."""


_HALF, _TWO, _THREE, _SIX = np.array(0.5), np.array(2.0), np.array(3.0), np.array(6.0)
_ZERO, _ONE = np.array(0.0), np.array(1.0)
_POWERS = np.array([2.0, 3.0, 4.0]).reshape(3, 1, 1)
"""T^2, T^3, T^4 of the regressor, in one call of libm's pow."""
_K_ERRORS = np.array([[6.0, 2.0], [12.0, 8.0]]).reshape(2, 2, 1, 1)
"""The factors of [ZEM, ZEV] in the regressor's terms 6 ZEM/T^2, 2 ZEV/T, 12 ZEM/T^3, 8 ZEV/T^2."""
_K_FACTORS = np.array([-6.0, -4.0]).reshape(2, 1, 1)
"""-6/T^2 and -4/T: dy/dr and dy/dv per unit of dpsi_a/dy m/F."""
_DIVISORS = np.array([1, 0, 2, 1, 0, 1, 1, 0, 2, 2, 2, 3])
"""Which power of T ([T, T^2, T^3, T^4]) divides each of the regressor's terms."""
_S_MAX = np.array(1.0 - 1e-12)


def _inverse_saturation(y: Array, y_c: float) -> tuple[Array, Array, Array, Array]:
    """(g, G, |y|, min(|y|, y_c)) of :func:`inverse_saturation`."""
    a = np.abs(y)
    if np.count_nonzero(a > y_c) == 0:
        # no |y| beyond y_c: the linear continuation adds +0 to g and G (G is never -0)
        g_in = np.arctanh(a)
        return np.copysign(g_in, y), a * g_in + _HALF * np.log1p(-(a * a)), a, a
    slope_c = 1.0 / (1.0 - y_c**2)
    ac = np.minimum(a, y_c)
    g_in = np.arctanh(ac)
    excess = a - ac
    # sign(y) (g_in + slope_c excess), the sign of a zero y kept: the bracket is >= 0
    g = np.copysign(g_in + slope_c * excess, y)
    G = ac * g_in + 0.5 * np.log1p(-(ac * ac)) + g_in * excess + 0.5 * slope_c * (excess * excess)
    return g, G, a, ac


def inverse_saturation(y: Array, y_c: float) -> tuple[Array, Array, Array]:
    """g(y) = atanh(y) for |y| <= y_c, continued linearly; its antiderivative G and slope g'."""
    g, G, a, ac = _inverse_saturation(y, y_c)
    return g, G, np.where(a <= y_c, 1.0 / (1.0 - ac * ac), 1.0 / (1.0 - y_c**2))


def scheduled_gain(t_go: Any, schedule: tuple[float, float, float]) -> tuple[Any, Any]:
    """(k, dk/dt) of the demand's gain: k = k0 for t_go >= T_hi, 1 for t_go <= T_lo, linear in
    t_go between, with ``schedule`` = (k0, T_lo, T_hi); dk/dt = -dk/dT_go."""
    k0, t_lo, t_hi = schedule
    if k0 == 1.0:
        return 1.0, 0.0
    slope = (k0 - 1.0) / (t_hi - t_lo)
    low = t_go <= t_lo
    flat = low | (t_go >= t_hi)
    k = np.where(low, 1.0, np.where(flat, k0, 1.0 + slope * (t_go - t_lo)))
    return k, np.where(flat, 0.0, -slope)


class _Fixed:
    """What the law derives from the problems, once per batch (ProblemBatch.derived): arrays
    axis first, (2, N) [x, z], or (N,)."""

    def __init__(self, r_weights: tuple[float, float], p: ProblemBatch):
        R = np.array(r_weights, dtype=float)[:, None]
        n = len(p)
        F = p.thrust_max_xz
        self.fmax = F
        self.neg_fmax = -F
        self.two_r_fmax = (2.0 * R) * F
        self.r_fmax_sq = R * p.thrust_max_sq_xz  # R F^2, libm's pow
        self.r_fmax_ff = R * (F * F)  # R F F, as the input cost has it
        self.gravity = p.gravity_xz
        self.two_gravity = 2.0 * p.gravity_xz
        self.target = p.target_xz
        self.three_r = np.ascontiguousarray(np.broadcast_to(3.0 * R, (2, n)))
        self.k_q = np.stack([-6.0 * R, np.full((2, 1), -2.0), np.full((2, 1), 2.0)])
        """(3, 2, 1): the factors of q in -6 R q/T^3, -2 q g T/T^3 and 2 q v_aim/T^3."""
        self.gz = -p.gravity_m_s2
        self.half_gz = 0.5 * self.gz
        self.gravity_vector = p.gravity_vector_m_s2
        self.tan = p.tan_glide_slope


_Aim = tuple[Array, Array, Any]
"""(the gate state [[x, z], [vx, vz]] (2, 2, N), the gate's t_go (N,), the rows that aim at it:
a mask, or None for every row)."""


def _regressor(
    fx: _Fixed,
    r: Array,
    v: Array,
    m: Array,
    t_go_s: Array,
    aim: _Aim | None,
    y_c: float,
    schedule: tuple[float, float, float],
    dpsi_dx: Array,
    dpsi_dt: Array,
    m2: Array,
    with_psi: bool = False,
) -> tuple[Array, Array | None, Array | None]:
    """psi(x, t_go) and its derivatives for x = [rx, rz, vx, vz], mass held fixed, aiming at
    the gate of ``aim`` (held fixed over the sample: dZEM/dt = v_aim - ZEV) where it says, at
    the target elsewhere. The demand is a = k a_zz + (k - 1) g with (k, dk/dt) of the gain
    ``schedule`` (:func:`scheduled_gain`): a_zz = 6 ZEM/T^2 - 2 ZEV/T is the energy-optimal
    demand (gravity folded in), and a gain k > 1 scales its correction of the zero-effort
    errors but not the part that carries gravity; psi_a becomes psi_a / k, which keeps eq. (23)
    returning F tanh(W g(y)). y = m a / F_max.

    ``r``, ``v`` are axis first (2, N); ``m2`` is m ** 2 (libm's pow). Writes dpsi/dx's
    non-zero entries into ``dpsi_dx`` (N, 6) and dpsi/dt into ``dpsi_dt`` (N, 4); returns
    (dpsi_a/dv (2, N), psi_a, psi_h), the psi only ``with_psi``. The caller ignores
    floating-point errors."""
    n = len(m)
    mask = None
    v_aim: Array | None = None
    if aim is None:
        T = t_go_s
    else:
        gate, gate_t_go, mask = aim
        if mask is None:
            T, v_aim = gate_t_go, gate[1]
        else:
            T, v_aim = np.where(mask, gate_t_go, t_go_s), np.where(mask, gate[1], _ZERO)
    P = np.empty((4, 2, n))  # [T, T^2, T^3, T^4], each on both axes
    P[0] = T
    P[1:] = np.float_power(T, _POWERS)  # (3, 1, N): libm's pow once per vehicle
    Tx, T2 = P[0], P[1]
    # zero-effort errors E = [ZEM, ZEV] = aim - [r + v T + g T^2/2, v + g T]
    free = np.empty((2, 2, n))
    np.multiply(v, Tx, out=free[0])
    free[0] += r
    free[0, 1] += fx.half_gz * T2[1]
    free[1] = v
    free[1, 1] += fx.gz * Tx[1]
    E = np.empty((2, 2, n))
    if aim is None:
        np.subtract(fx.target, free[0], out=E[0])
        np.negative(free[1], out=E[1])
    elif mask is None:
        np.subtract(gate, free, out=E)
    else:
        np.subtract(np.where(mask, gate[0], fx.target), free[0], out=E[0])
        E[1] = np.where(mask, gate[1] - free[1], -free[1])
    zem, zev = E[0], E[1]
    # the terms c X / T^k, each (2, N), in one division:
    # 6 ZEM/T^2, 2 ZEV/T (demand), 12 ZEM/T^3, 8 ZEV/T^2, 2 g/T, 6 v_aim/T^2 (its rate),
    # -6/T^2, -4/T (dy/dr, dy/dv), -6 R q/T^3 (dpsi_h/dr), -2 q g T/T^3, 2 q v_aim/T^3,
    # 3 q^2/T^4 (dpsi_h/dt)
    num = np.empty((12, 2, n))
    np.multiply(_K_ERRORS, E, out=num[0:4].reshape(2, 2, 2, n))
    num[4] = fx.two_gravity
    if v_aim is None:
        num[5] = 0.0
    else:
        np.multiply(_SIX, v_aim, out=num[5])
    num[6:8] = _K_FACTORS
    q = zem - Tx * zev  # = r_aim - r - v_aim T + g T^2/2, independent of v
    np.multiply(fx.k_q, q, out=num[8:11])
    num[9] *= fx.gravity
    num[9] *= Tx
    num[10] *= _ZERO if v_aim is None else v_aim
    q2 = np.float_power(q, 2.0)
    np.multiply(_THREE, q2, out=num[11])
    num /= P[_DIVISORS]
    demand = num[0] - num[1]
    scheduled = schedule[0] != 1.0
    k: Any = 1.0
    dk_dt: Any = 0.0
    unscaled = demand
    if scheduled:
        k, dk_dt = scheduled_gain(t_go_s, schedule)
        gained = k * demand
        gained[1] += (k - 1.0) * fx.gz
        demand = np.where(k != 1.0, gained, demand)
    M = np.empty((2, n))
    M[...] = m
    y = M * demand / fx.fmax
    g_y, G_y, _, _ = _inverse_saturation(y, y_c)
    scale = fx.r_fmax_sq / (_TWO * m2)
    dpsi_dy_m_F = scale * Tx * g_y * (M / fx.fmax)
    psi_a = scale * Tx * G_y if with_psi or scheduled else None
    # partial time derivative of the demand a_zz = 6 ZEM/T^2 - 2 ZEV/T
    d_demand_dt = num[2] - num[3] - num[4] + num[5]
    neg_scale_G = -scale * G_y
    out_dx, out_dt = dpsi_dx.T, dpsi_dt.T  # rows [a_x, a_z, a_vx, a_vz, h_x, h_z], [a, h] x 2
    if scheduled:
        # demand k a_zz + (k - 1) g and psi_a / k: dpsi_a/dx keeps its form (dy/dx carries k,
        # the 1/k takes it out again, so eq. (23) still returns F tanh(W g(y)))
        assert psi_a is not None
        dpsi_a_dt = neg_scale_G + dpsi_dy_m_F * d_demand_dt
        rate = k * d_demand_dt + dk_dt * (unscaled + fx.gravity)
        on = (k != 1.0) | (dk_dt != 0.0)
        gained_dt = (neg_scale_G + dpsi_dy_m_F * rate) / k - dk_dt * psi_a / pow_(k, 2)
        out_dt[0::2] = np.where(on, gained_dt, dpsi_a_dt)
        psi_a = np.where(on, psi_a / k, psi_a)
    else:
        np.add(neg_scale_G, dpsi_dy_m_F * d_demand_dt, out=out_dt[0::2])
    np.multiply(fx.three_r, num[9] + num[11] + num[10], out=out_dt[1::2])
    np.multiply(dpsi_dy_m_F, num[6], out=out_dx[0:2])
    np.multiply(dpsi_dy_m_F, num[7], out=out_dx[2:4])
    out_dx[4:6] = num[8]
    psi_h = fx.three_r * q2 / P[2] if with_psi else None
    return out_dx[2:4], psi_a, psi_h


def _adaptive(state: AdaptiveState) -> tuple[Array, Array, Array]:
    return state.eta1, state.eta2, state.weights


def _jacobian(entries: Array) -> Array:
    """dpsi/dx (N, 4, 4) from its (N, 6) non-zero entries (:data:`_JACOBIAN_ENTRIES`)."""
    jac = np.zeros((len(entries), 4, 4))
    jac[:, _JACOBIAN_ENTRIES[0], _JACOBIAN_ENTRIES[1]] = entries
    return jac


def critic_regressor(
    observation: Observation,
    problem: GuidanceProblem,
    t_go_s: float,
    r_weights: Array | tuple[float, float],
    y_c: float,
    schedule: tuple[float, float, float] = (1.0, 0.0, 0.0),
    gate: BrakingGate | None = None,
) -> tuple[Array, Array, Array]:
    """psi (4,), dpsi/dx (4x4) and dpsi/dt (4,) of one vehicle for x = [rx, rz, vx, vz], mass
    held fixed; ``schedule`` is the demand's gain schedule (:func:`scheduled_gain`); with
    ``gate`` the demand aims at that braking gate (held fixed) instead of the target."""
    weights = (float(r_weights[0]), float(r_weights[1]))
    fx = _Fixed(weights, ProblemBatch.of([problem]))
    aim = None
    if gate is not None:
        state = np.array([[gate.x_m, gate.z_m], [gate.vx_m_s, gate.vz_m_s]], dtype=float)
        aim = (state.reshape(2, 2, 1), np.array([float(gate.t_go_s)]), None)
    obs = ObservationBatch.of([observation])
    dpsi_dx, dpsi_dt = np.empty((1, 6)), np.empty((1, N_WEIGHTS))
    with np.errstate(all="ignore"):
        _, psi_a, psi_h = _regressor(
            fx, obs.r_m.T, obs.v_m_s.T, obs.mass_kg, np.array([float(t_go_s)]), aim, y_c,
            schedule, dpsi_dx, dpsi_dt, pow_(obs.mass_kg, 2), with_psi=True,
        )  # fmt: skip
    assert psi_a is not None
    assert psi_h is not None
    psi = np.array([psi_a[0, 0], psi_h[0, 0], psi_a[1, 0], psi_h[1, 0]])
    return psi, _jacobian(dpsi_dx)[0], dpsi_dt[0]


@dataclass(frozen=True)
class CriticState:
    """N vehicles' critic state: the weight law's, the previous observation (``has_previous``
    False before the first step), the last commanded thrust, the regressor's derivatives at
    the previous observation (dpsi/dx's non-zero entries (N, 6), dpsi/dt (N, 4)) and whether
    the final burn has begun (the demand aims at the target from then on)."""

    adaptive: AdaptiveState
    previous: ObservationBatch
    has_previous: Mask
    last_force_n: Array
    dpsi_dx: Array
    dpsi_dt: Array
    braking: Mask
    burn_n: Array


@dataclass(frozen=True)
class Critic(OneVehicle):
    """Saturation-aware terminal-constrained critic with projected adaptive weights.

    Defaults: R = (0.5, 0.8) as in Sec. 4; W(0) = 1; cl = 0.1; adaptation gain 0.05; weights
    projected onto the trust region [0.98, 1.1] (docs/critic.md says why it is narrow);
    ``adapt = False`` freezes the weights at W(0) (the residual is still computed and reported);
    y_c = 0.999; the paper's barrier (10) with sigma1 = sigma2 = 1;
    w in Xi is gravity plus the disturbance estimated from velocity samples and own commands;
    the demand aims at the braking gate for a final burn derived from the announcement
    (``braking_gate`` = b = 0.9, ``coast_raise`` = 0.5: :meth:`burn_thrust_n`) until the gate is
    ``gate_switch_s`` = 1 s away, then at
    the target to the end. ``braking_gate = None`` aims at the target throughout, optionally
    with the demand's gain schedule (k0, T_lo, T_hi), e.g. (4, 10 s, 25 s): the zero-effort
    errors corrected four times harder until 25 s to go, the energy-optimal demand from 10 s
    to go (``scheduled_gain``; (1, 0, 0) is no schedule). The two are alternatives. The time
    to go is floored at ``t_go_floor_s`` = 0.3 s: the last three samples are flown with the
    gains 6/T^2, 2/T of T = 0.3 s, which a command arriving a sample late does not turn into an
    over-correction (docs/critic.md item 8).
    """

    name: ClassVar[str] = "critic"
    commands_in_box: ClassVar[bool] = True
    """-F tanh(phi) never leaves the box."""
    r_weights: tuple[float, float] = (0.5, 0.8)
    cl: float = 0.1
    gain: float = 0.05
    w_min: float = 0.98
    w_max: float = 1.1
    y_c: float = 0.999
    sigma1: float = 1.0
    sigma2: float = 1.0
    integrator: WeightIntegrator = "implicit-euler"
    w_source: Literal["estimated", "gravity"] = "estimated"
    barrier_floor_m: float = 1e-3
    t_go_floor_s: float = 0.3
    gain_schedule: tuple[float, float, float] = (1.0, 0.0, 0.0)
    braking_gate: float | None = 0.9
    gate_switch_s: float = 1.0
    adapt: bool = True
    coast_raise: float = 0.5

    def __post_init__(self) -> None:
        if self.braking_gate is not None:
            if not 0.0 < self.braking_gate < 1.0:
                raise ValueError(f"braking_gate must be in (0, 1), got {self.braking_gate}")
            if self.gain_schedule[0] != 1.0:
                raise ValueError("braking_gate and gain_schedule are alternatives: set one")
        if not 0.0 <= self.coast_raise <= 1.0:
            raise ValueError(f"coast_raise must be in [0, 1], got {self.coast_raise}")
        if not self.gate_switch_s >= 0.0:
            raise ValueError(f"gate_switch_s must be >= 0, got {self.gate_switch_s}")
        k0, t_lo, t_hi = self.gain_schedule
        if not k0 >= 1.0:
            raise ValueError(f"gain_schedule k0 must be >= 1, got {k0}")
        if k0 != 1.0 and not 0.0 <= t_lo < t_hi:
            raise ValueError(f"gain_schedule needs 0 <= T_lo < T_hi, got {t_lo}, {t_hi}")

    def reset_many(self, problems: ProblemBatch, observations: ObservationBatch) -> CriticState:
        n = len(observations)
        return CriticState(
            AdaptiveState.start(np.ones((n, N_WEIGHTS))),
            observations,
            np.zeros(n, dtype=bool),
            np.zeros((n, 2)),
            np.zeros((n, 6)),
            np.zeros((n, N_WEIGHTS)),
            np.zeros(n, dtype=bool),
            self.burn_thrust_n(problems, observations),
        )

    def burn_thrust_n(self, problems: ProblemBatch, observations: ObservationBatch) -> Array:
        """The final burn's thrust (N,), fixed from the first state (``docs/critic.md`` item 7).

        With kappa_0 the least fraction of F_z,max that has a gate from there
        (:func:`least_gated_fraction`), the burn spends the share b (1 - kappa_0) of the margin
        1 - kappa_0 above it (b = ``braking_gate``): kappa = kappa_0 + b (1 - kappa_0)^2, so the
        less margin a vehicle has, the larger the part of it kept in hand against disturbances.
        Where the gate at kappa needs a downward push first (the lander is slower than a coast
        into it), kappa is raised toward the fraction a coast alone reaches
        (:func:`coasting_fraction`), by at most the share ``coast_raise`` of what is left above
        it. NaN where kappa_0 >= 1: no gate exists at any thrust the box allows; the law then
        aims at the target throughout and reports ``no_gate``."""
        n = len(observations)
        if self.braking_gate is None:
            return np.full(n, np.nan)
        t_go = time_to_go_s(problems, observations.t_s, self.t_go_floor_s)
        z, m = observations.r_m[:, 1], observations.mass_kg
        with np.errstate(all="ignore"):
            least = np.maximum(least_gated_fraction(z, m, t_go, problems), 0.0)
            margin = 1.0 - least
            kappa = least + self.braking_gate * margin * margin
            coasting = coasting_fraction(z, observations.v_m_s[:, 1], m, t_go, problems)
            ceiling = kappa + self.coast_raise * (1.0 - kappa)
            kappa = np.where(coasting > kappa, np.minimum(coasting, ceiling), kappa)
            return np.where(least < 1.0, kappa * problems.fz_max_n, np.nan)

    def _learn(
        self,
        fx: _Fixed,
        state: CriticState,
        rows: Any,
        obs: ObservationBatch,
        problems: ProblemBatch,
        d_hat: Array,
        dt: Array,
    ) -> tuple[AdaptiveState, Array]:
        """Bellman residual over the last sample, evaluated where its command was applied, and
        the adapted weights (eqs. 25, 26, 28-31), for the vehicles ``rows`` (an index array, or
        None for all of them)."""
        previous, before = state.previous, state.adaptive
        if rows is None:
            last_force, m, v_prev, r_prev = (
                state.last_force_n,
                previous.mass_kg,
                previous.v_m_s,
                previous.r_m,
            )
            entries, dpsi_dt, gravity = state.dpsi_dx, state.dpsi_dt, fx.gravity_vector
            fmax, r_fmax_ff, cone = fx.fmax, fx.r_fmax_ff, (fx.tan, problems.zf_m)
            target_x, eta1, eta2, weights = problems.target_x_m, *_adaptive(before)
        else:
            last_force, m = state.last_force_n[rows], previous.mass_kg[rows]
            v_prev, r_prev = previous.v_m_s[rows], previous.r_m[rows]
            entries, dpsi_dt = state.dpsi_dx[rows], state.dpsi_dt[rows]
            gravity, fmax, r_fmax_ff = (
                fx.gravity_vector[rows],
                fx.fmax[:, rows],
                fx.r_fmax_ff[:, rows],
            )
            cone, target_x = (fx.tan[rows], problems.zf_m[rows]), problems.target_x_m[rows]
            eta1, eta2, weights = before.eta1[rows], before.eta2[rows], before.weights[rows]
            d_hat, dt = d_hat[rows], dt[rows]
        n = len(m)
        d = d_hat if self.w_source == "estimated" else np.zeros_like(last_force)
        # x_dot = A x + B u + w = (v, u/m + w), w = g + d_hat with g = (0, -g0)
        x_dot = np.empty((n, 4))
        x_dot[:, :2] = v_prev
        np.divide(last_force, m[:, None], out=x_dot[:, 2:])
        x_dot[:, 2:] += gravity + d
        xi = dpsi_dt + matvec(_jacobian(entries), x_dot)  # eq. (25)
        # the barrier (10) at the previous position: sigma1 / cone margin + sigma2 / height
        floor = self.barrier_floor_m
        margins = np.empty((2, n))
        np.subtract(r_prev[:, 1], cone[1], out=margins[1])
        np.multiply(cone[0], margins[1], out=margins[0])
        margins[0] -= abs(r_prev[:, 0] - target_x)
        if floor != 0.0 and floor == floor:
            np.maximum(margins, floor, out=margins)  # max_ for a floor that is not a zero
        else:
            margins = max_(margins, floor)
        np.divide(self._sigmas, margins, out=margins)
        barrier = margins[0] + margins[1]
        # U(u) of eq. (16) of the last command, its ratio clamped just inside the box
        ratio = np.minimum(np.maximum(last_force.T / fmax, -_S_MAX), _S_MAX)
        terms = r_fmax_ff * (_TWO * ratio * np.arctanh(ratio) + np.log1p(-(ratio * ratio)))
        theta = (barrier + (terms[0] + terms[1])) / pow_(m, 2)
        scale = np.sqrt(_ONE + dot(xi, xi))
        adaptive = adapt_unchecked(
            AdaptiveState(eta1, eta2, weights),
            xi / scale[:, None],
            theta / scale,
            dt,
            self.cl,
            self.gain,
            self.integrator,
            (self.w_min, self.w_max),
        )
        return adaptive, dot(weights, xi) + theta

    @property
    def _sigmas(self) -> Array:
        return np.array([[self.sigma1], [self.sigma2]])

    def step_many(
        self, state: CriticState, observations: ObservationBatch, problems: ProblemBatch
    ) -> tuple[CriticState, Array, StepInfoBatch]:
        with np.errstate(all="ignore"):
            return self.step_unchecked(state, observations, problems)

    def step_unchecked(
        self, state: CriticState, obs: ObservationBatch, problems: ProblemBatch
    ) -> tuple[CriticState, Array, StepInfoBatch]:
        """:meth:`step_many` for a caller that has floating-point errors ignored already."""
        n = len(obs)
        fx: _Fixed = problems.derived(
            ("critic", self.r_weights), lambda p: _Fixed(self.r_weights, p)
        )
        t_go = time_to_go_s(problems, obs.t_s, self.t_go_floor_s)
        aim: _Aim | None = None
        braking = state.braking
        gated = self.braking_gate is not None
        if gated:
            learning = state.has_previous & braking  # the aim is fixed: learn
            if np.count_nonzero(braking) < n:
                # the gate, until the final burn begins (latched), the gate is
                # gate_switch_s away or no coast is left
                gate = np.empty((2, 2, n))
                gate_t_go, valid = gate_into(
                    obs.r_m[:, 0], obs.r_m[:, 1], obs.mass_kg, t_go, state.burn_n,
                    problems.gravity_m_s2, problems.zf_m, problems.target_x_m, gate,
                )  # fmt: skip
                aimed = ~braking & valid & ~(gate_t_go < self.gate_switch_s)
                braking = ~aimed
                count = np.count_nonzero(aimed)
                if count:
                    aim = (gate, gate_t_go, None if count == n else aimed)
        else:
            learning = state.has_previous
        d_hat, dt = disturbance_unchecked(
            state.previous, state.has_previous, obs, state.last_force_n, problems.gravity_m_s2
        )
        adaptive, residual = state.adaptive, None
        learners = np.count_nonzero(learning)
        if learners == n:
            adaptive, residual = self._learn(fx, state, None, obs, problems, d_hat, dt)
        elif learners:
            rows = np.flatnonzero(learning)
            learned, some = self._learn(fx, state, rows, obs, problems, d_hat, dt)
            residual = np.full(n, np.nan)
            residual[rows] = some
            adaptive = put(adaptive, rows, learned)
        else:
            residual = np.full(n, np.nan)
        if not self.adapt:  # the residual is still reported; the weights stay at W(0)
            adaptive = state.adaptive
        dpsi_dx, dpsi_dt = np.empty((n, 6)), np.empty((n, N_WEIGHTS))
        m = obs.mass_kg
        m2 = pow_(m, 2)
        dpsi_a_dv, _, _ = _regressor(
            fx, obs.r_m.T, obs.v_m_s.T, m, t_go, aim, self.y_c, self.gain_schedule,
            dpsi_dx, dpsi_dt, m2,
        )  # fmt: skip
        # eq. (23) on dV/dv = m^2 W^T dpsi/dv: only the saturation rows depend on v;
        # u = -F tanh(phi), phi = (dV/dv / m) / (2 R F)
        dv_dv = m2 * (dpsi_a_dv * adaptive.weights.T[0::2])
        force = np.empty((n, 2))
        np.multiply(fx.neg_fmax, np.tanh(dv_dv / m / fx.two_r_fmax), out=force.T)
        new = CriticState(
            adaptive, obs, all_true(n), force, dpsi_dx, dpsi_dt, braking, state.burn_n
        )
        extra = {
            "burn_fraction": state.burn_n / problems.fz_max_n,
            "no_gate": np.isnan(state.burn_n) if gated else np.zeros(n, dtype=bool),
        }
        return new, force, StepInfoBatch(adaptive.weights, residual, d_hat, extra)

    def commanded(self, state: CriticState, force_n: Array) -> CriticState:
        """``state`` told the thrust actually commanded (N, 2) (the cone filter's)."""
        s = state
        return CriticState(
            s.adaptive,
            s.previous,
            s.has_previous,
            force_n,
            s.dpsi_dx,
            s.dpsi_dt,
            s.braking,
            s.burn_n,
        )
