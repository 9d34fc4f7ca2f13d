"""A glide-slope safety filter: a control-barrier-function (CBF) projection that wraps any law.

The cone of eq. (4), h(r) = tan(theta)(rz - zf) - |rx - x*| >= 0, has relative degree two in
the thrust. With a_b a braking acceleration the box can always deliver along grad h, the
braking barrier h2 = dh/dt + sqrt(2 a_b (h + slack)) >= 0 says the lander can still stop its
approach to the cone before crossing it. Enforcing dh2/dt >= -alpha h2 is one linear inequality
in the thrust u,

    (tan(theta) u_z - s u_x) / m >= b,      s = sign(rx - x*),

and the filter returns the thrust inside the box that satisfies it and is nearest (in box-
normalised units) to the law's command. The command is held until the next sample, so where
the hold dt is known (the spacing of the last two samples) the filter asks the held command
for h2(t + dt) >= (1 - alpha dt) h2(t) instead, with the drift and the commanded acceleration
along grad h constant over the hold: one quadratic in the acceleration, whose root tends to
the continuous inequality as dt -> 0. Enforced at the samples only, the continuous form lets
the approach overshoot between samples where the braking curve steepens near the edge (case 1
IC 19 left the cone by 0.64 m at dt = 0.1 s, docs/critic.md). When the inequality cannot be
met inside the box the filter returns the box corner that does best. It is pure and keeps no
state of its own.

It works on N vehicles at once (arrays (N,), (N, 2)), element by element; the dot products are
numpy's (BLAS) per row.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from service.guidance.batch import ObservationBatch, ProblemBatch, StepInfoBatch, all_true
from service.guidance.critic import Critic
from service.guidance.estimation import disturbance_unchecked
from service.guidance.exact import clip_symmetric, dot, max_, sign
from service.guidance.law import GuidanceLaw, OneVehicle
from service.guidance.problem import Array, GuidanceProblem, Mask, Observation
from service.guidance.zemzev import ZemZev

_ZERO, _ONE, _TWO = np.array(0.0), np.array(1.0), np.array(2.0)
_EDGE_LIMIT = 1.0 + 1e-12
"""A candidate of the projection lies on the square when |y_i| <= this."""


@dataclass(frozen=True)
class ConeFilter:
    """alpha [1/s]: class-K gain; the barrier's braking acceleration along grad h counts on the
    share ``braking_fraction`` of F_x,max and ``vertical_braking_fraction`` of F_z,max (with
    gravity and d_hat as they act): a landing at the apex brakes along grad h at tan(theta)
    times the final burn's net deceleration, so the vertical share has to exceed the burn's
    fraction of F_z,max (docs/critic.md item 10), while the lateral share stays at half;
    slack_m: how far outside the cone the filter tolerates (inside the 0.5 m of the ``landed``
    definition); zero_order_hold: enforce the barrier over the hold to the next sample where it
    is known (False: the continuous form at every sample)."""

    alpha_per_s: float = 1.0
    braking_fraction: float = 0.5
    vertical_braking_fraction: float = 0.9
    slack_m: float = 0.25
    zero_order_hold: bool = True

    def constraint_many(
        self,
        obs: ObservationBatch,
        problems: ProblemBatch,
        d_hat: Array,
        hold_s: Array | None = None,
    ) -> tuple[Array, Array, Array]:
        """(c (N, 2), b (N,), h (N,)): the filter needs c . u >= b; h is the cone margin.
        ``hold_s`` (N,): how long each command will be held (<= 0 or None: unknown, the
        continuous form)."""
        with np.errstate(all="ignore"):
            return self.constraint_unchecked(obs, problems, d_hat, hold_s)

    def constraint_unchecked(
        self,
        obs: ObservationBatch,
        problems: ProblemBatch,
        d_hat: Array,
        hold_s: Array | None = None,
    ) -> tuple[Array, Array, Array]:
        """:meth:`constraint_many` for a caller that has floating-point errors ignored."""
        n = len(obs)
        t = problems.tan_glide_slope
        rx, vx = obs.r_m[:, 0], obs.v_m_s[:, 0]
        dx = rx - problems.target_x_m
        c = np.empty((n, 2))  # [-s, tan(theta)], s = sign(rx - x*) (of vx on the axis)
        s = np.copysign(_ONE, dx)
        zero = dx == _ZERO
        if np.count_nonzero(zero):
            s = np.where(zero, np.copysign(_ONE, vx), s)
        np.negative(s, out=c[:, 0])
        c[:, 1] = t
        m = obs.mass_kg
        h = t * (obs.r_m[:, 1] - problems.zf_m) - abs(dx)  # glide_slope_margin_m
        # t vz - s vx and t (d_z - g0) - s d_x: the sums of c . [vx, vz] and c . [d_x, d_z - g0]
        # (a - b is a + (-b), and (-s) x is -(s x))
        terms = np.empty((2, n, 2))
        np.multiply(c, obs.v_m_s, out=terms[0])
        np.subtract(d_hat, problems.gravity_up_m_s2, out=terms[1])
        terms[1] *= c
        h_dot, drift = terms[:, :, 1] + terms[:, :, 0]
        # |c| . F_max: the box's best thrust along grad h (either side)
        reach = problems.derived(
            ("cone", self.braking_fraction, self.vertical_braking_fraction), self._reach_n
        )
        a_b = np.maximum(reach / m + drift, 1e-6)
        margin = h + self.slack_m
        if np.count_nonzero(margin == _ZERO):
            margin = max_(margin, 0.0)  # a zero margin keeps its sign, as Python's max has it
        else:
            np.maximum(margin, _ZERO, out=margin)  # the same where no margin is a zero
        root = np.sqrt(_TWO * a_b * margin)
        held_rows = None
        if hold_s is not None:
            held = hold_s > _ZERO
            count = np.count_nonzero(held)
            if count == n:  # every row held: the continuous form is not needed
                required = self._held_required(h, h_dot, a_b, root, hold_s)
                return c, m * (required - drift), h
            if count:
                held_rows = (held, self._held_required(h, h_dot, a_b, root, hold_s))
        required = -self.alpha_per_s * (h_dot + root)
        braking = (root > 1e-9) & (h_dot < _ZERO)
        if np.count_nonzero(braking):
            required = np.where(braking, required - a_b * h_dot / root, required)
        if held_rows is not None:
            required = np.where(held_rows[0], held_rows[1], required)
        return c, m * (required - drift), h

    def _held_required(self, h: Array, h_dot: Array, a_b: Array, root: Array, dt: Array) -> Array:
        """The least acceleration x along grad h that, held for dt, gives h2(t + dt) >=
        (1 - alpha dt) h2(t): the zero-order-hold form of hdot2 >= -alpha h2 (dt at most
        1/alpha, where the target becomes 0). With D = hdot - (1 - alpha dt) h2 and
        q = h + slack + hdot dt, it needs (D + x dt)^2 <= 2 a_b (q + x dt^2 / 2) wherever
        D + x dt < 0: the smaller root of that quadratic when 2 q >= D dt, otherwise the least
        x that keeps h(t + dt) + slack >= 0. Outside the slack (h + slack <= 0, where h2 is
        hdot, as in the continuous form) it is x = -D / dt = -alpha hdot."""
        dt = np.minimum(dt, 1.0 / self.alpha_per_s)
        gap = h_dot - (1.0 - self.alpha_per_s * dt) * (h_dot + root)
        ahead = h + self.slack_m + h_dot * dt
        disc = a_b * (a_b * dt * dt - 4.0 * gap * dt + 8.0 * ahead)
        crossing = (a_b * dt - 2.0 * gap - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * dt)
        inside = np.where(2.0 * ahead >= gap * dt, crossing, -2.0 * ahead / (dt * dt))
        held: Array = np.where(h + self.slack_m > _ZERO, inside, -gap / dt)
        return held

    def _reach_n(self, problems: ProblemBatch) -> Array:
        """(N,): the thrust along grad h the barrier counts on, its shares of F_x,max and of
        tan(theta) F_z,max."""
        fmax = problems.thrust_max_n
        t = problems.tan_glide_slope
        reach: Array = (
            self.braking_fraction * fmax[:, 0] + self.vertical_braking_fraction * t * fmax[:, 1]
        )
        return reach

    def constraint(
        self, obs: Observation, problem: GuidanceProblem, d_hat: Array, hold_s: float = 0.0
    ) -> tuple[Array, float, float]:
        """:meth:`constraint_many` for one vehicle: (c (2,), b, h)."""
        c, b, h = self.constraint_many(
            ObservationBatch.of([obs]),
            ProblemBatch.of([problem]),
            np.asarray(d_hat, dtype=float).reshape(1, 2),
            np.array([hold_s]),
        )
        return c[0], float(b[0]), float(h[0])

    def guard(
        self, force_n: Array, obs: Observation, problem: GuidanceProblem, d_hat: Array
    ) -> tuple[Array, bool]:
        """``force_n`` projected onto the thrust box and the barrier at ``obs``, given the
        disturbance estimate ``d_hat``; and whether the projection changed it."""
        c, b, _ = self.constraint(obs, problem, d_hat)
        u0 = np.asarray(force_n, dtype=float).reshape(1, 2)
        fmax = np.asarray(problem.thrust_max_n, dtype=float).reshape(1, 2)
        force, _ = project_to_box_halfplane(u0, c[None], np.array([b]), fmax)
        return force[0], bool(np.any(force[0] != u0[0]))


def project_to_box_halfplane(u0: Array, c: Array, b: Array, fmax: Array) -> tuple[Array, Mask]:
    """Nearest u to u0 (in units of the box) with |u_i| <= fmax_i and c . u >= b, per row of
    (N, 2) arrays (b (N,)).

    Returns (u, feasible). With y = u / fmax the problem is a Euclidean projection onto a
    half-plane intersected with the unit square; when they do not meet, the square's corner
    that maximises c . u is returned.
    """
    return _project(clip_symmetric(u0, fmax), c, b, fmax)


def _project(u0: Array, c: Array, b: Array, fmax: Array) -> tuple[Array, Mask]:
    """:func:`project_to_box_halfplane` of a ``u0`` inside the box."""
    inside = dot(c, u0) >= b
    if np.count_nonzero(inside) == len(inside):
        return u0, inside
    rows = np.flatnonzero(~inside)
    u, feasible = u0.copy(), inside.copy()
    u[rows], feasible[rows] = _onto_square(u0[rows], c[rows], b[rows], fmax[rows])
    return u, feasible


def _onto_square(u0: Array, c: Array, b: Array, fmax: Array) -> tuple[Array, Mask]:
    """The projection of ``u0`` (with c . u0 < b) onto the half-plane within the square: the
    projection onto the line, then the line's crossings of the square's edges y_x = -1, +1 and
    y_z = -1, +1; the first nearest candidate on the square wins. None on it: the corner."""
    n = len(b)
    a = c * fmax  # the constraint on y: a . y >= b
    y0 = u0 / fmax
    ax, az = a[:, 0], a[:, 1]
    yx, yz = np.empty((5, n)), np.empty((5, n))
    with np.errstate(all="ignore"):
        k = (b - dot(a, y0)) / dot(a, a)
        yx[0], yz[0] = y0[:, 0] + k * ax, y0[:, 1] + k * az
        yx[1], yz[1] = -1.0, (b - ax * -1.0) / az
        yx[2], yz[2] = 1.0, (b - ax * 1.0) / az
        yx[3], yz[3] = (b - az * -1.0) / ax, -1.0
        yx[4], yz[4] = (b - az * 1.0) / ax, 1.0
        ex, ez = yx - y0[:, 0], yz - y0[:, 1]
        d2 = ex * ex + ez * ez
    crosses_x, crosses_z = abs(az) > 1e-300, abs(ax) > 1e-300
    on = (abs(yx) <= _EDGE_LIMIT) & (abs(yz) <= _EDGE_LIMIT)
    on[1:3] &= crosses_x
    on[3:5] &= crosses_z
    found = on[0].copy()
    best, best_d2 = np.zeros(n, dtype=np.intp), d2[0]
    for j in range(1, 5):
        better = on[j] & (~found | (d2[j] < best_d2))
        best, best_d2 = np.where(better, j, best), np.where(better, d2[j], best_d2)
        found |= on[j]
    rows = np.arange(n)
    chosen = np.stack([yx[best, rows], yz[best, rows]], axis=-1)
    return np.where(found[:, None], clip_symmetric(chosen, 1.0) * fmax, sign(a) * fmax), found


@dataclass(frozen=True)
class FilteredState:
    """The inner law's state, the previous observation (``has_previous`` False before the
    first step) and the last commanded thrust (N, 2)."""

    inner: Any
    previous: ObservationBatch
    has_previous: Mask
    last_force_n: Array


@dataclass(frozen=True)
class Filtered(OneVehicle):
    """Any law behind the cone filter. The inner law is told the thrust actually commanded
    (laws that remember their own command keep it in ``last_force_n``, or take it through a
    ``commanded(state, force_n)`` method). The filter's d_hat is the critic's own when the
    inner law is :class:`Critic`: it estimates it from the same previous observation and
    commanded thrust."""

    name: ClassVar[str] = "filtered"
    inner: GuidanceLaw = field(default_factory=ZemZev)
    cone: ConeFilter = field(default_factory=ConeFilter)

    def reset_many(self, problems: ProblemBatch, observations: ObservationBatch) -> FilteredState:
        n = len(observations)
        inner = self.inner.reset_many(problems, observations)
        return FilteredState(inner, observations, np.zeros(n, dtype=bool), np.zeros((n, 2)))

    def step_many(
        self, state: FilteredState, observations: ObservationBatch, problems: ProblemBatch
    ) -> tuple[FilteredState, Array, StepInfoBatch]:
        with np.errstate(all="ignore"):
            return self._step(state, observations, problems)

    def _step(
        self, state: FilteredState, obs: ObservationBatch, problems: ProblemBatch
    ) -> tuple[FilteredState, Array, StepInfoBatch]:
        inner = self.inner
        step = getattr(inner, "step_unchecked", None) or inner.step_many
        inner_state, u0, info = step(state.inner, obs, problems)
        d_hat = info.disturbance_estimate_m_s2
        if not isinstance(inner, Critic) or d_hat is None:
            d_hat, _ = disturbance_unchecked(
                state.previous, state.has_previous, obs, state.last_force_n, problems.gravity_m_s2
            )
        hold = None
        if self.cone.zero_order_hold:
            hold = np.where(state.has_previous, obs.t_s - state.previous.t_s, 0.0)
        c, b, h = self.cone.constraint_unchecked(obs, problems, d_hat, hold)
        fmax = problems.thrust_max_n
        # a law whose commands never leave the box needs no clip (it would return them as
        # they are)
        clipped = u0 if getattr(inner, "commands_in_box", False) else clip_symmetric(u0, fmax)
        force, feasible = _project(clipped, c, b, fmax)
        n = len(obs)
        if force is clipped:  # every command satisfies the barrier already
            active = np.zeros(n, dtype=bool)
        else:
            active = (force[:, 0] != clipped[:, 0]) | (force[:, 1] != clipped[:, 1])
        extra = {
            **info.extra,  # (empty for the project's laws)
            "cone_margin_m": h,
            "filter_active": active,
            "filter_feasible": feasible,
        }
        info = StepInfoBatch(info.weights, info.residual, info.disturbance_estimate_m_s2, extra)
        inner_state = _commanded(inner, inner_state, force)
        return FilteredState(inner_state, obs, all_true(n), force), force, info


def _commanded(inner: Any, inner_state: Any, force: Array) -> Any:
    """The inner law's state told the thrust actually commanded, where it keeps its own."""
    commanded = getattr(inner, "commanded", None)
    if commanded is not None:
        return commanded(inner_state, force)
    if hasattr(inner_state, "last_force_n"):
        return dataclasses.replace(inner_state, last_force_n=force)
    return inner_state


@dataclass(frozen=True)
class CriticCone(Filtered):
    """``critic`` behind the glide-slope filter."""

    name: ClassVar[str] = "critic-cone"
    inner: GuidanceLaw = field(default_factory=Critic)


@dataclass(frozen=True)
class ZemZevCone(Filtered):
    """``zemzev`` behind the glide-slope filter."""

    name: ClassVar[str] = "zemzev-cone"
    inner: GuidanceLaw = field(default_factory=ZemZev)
