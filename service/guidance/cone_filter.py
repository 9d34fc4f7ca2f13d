"""A glide-slope safety filter: a control-barrier-function (CBF) projection that wraps any law.

The cone of eq. (4), h(r) = tan(theta)(rz - zf) - |rx - x*| >= 0, has relative degree two in
the thrust. With a_b a braking acceleration the box can always deliver along grad h, the
braking barrier h2 = dh/dt + sqrt(2 a_b (h + slack)) >= 0 says the lander can still stop its
approach to the cone before crossing it. Enforcing dh2/dt >= -alpha h2 is one linear inequality
in the thrust u,

    (tan(theta) u_z - s u_x) / m >= b,      s = sign(rx - x*),

and the filter returns the thrust inside the box that satisfies it and is nearest (in box-
normalised units) to the law's command. When the inequality cannot be met inside the box it
returns the box corner that does best. The filter is pure and keeps no state of its own.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np

from service.guidance.critic import Critic, CriticState
from service.guidance.estimation import disturbance_components
from service.guidance.law import GuidanceLaw
from service.guidance.problem import (
    Array,
    GuidanceProblem,
    Observation,
    StepInfo,
    clip_symmetric,
)
from service.guidance.zemzev import ZemZev


@dataclass(frozen=True)
class ConeFilter:
    """alpha [1/s]: class-K gain; braking_fraction: share of the box's best acceleration along
    grad h that the barrier counts on; slack_m: how far outside the cone the filter tolerates
    (inside the 0.5 m of the ``landed`` definition)."""

    alpha_per_s: float = 1.0
    braking_fraction: float = 0.5
    slack_m: float = 0.25

    def constraint_components(
        self, obs: Observation, problem: GuidanceProblem, d_hat: tuple[float, float]
    ) -> tuple[float, float, float, float]:
        """``constraint`` in plain floats: (c_x, c_z, b, h)."""
        t = problem.tan_glide_slope
        rx, rz = obs.r_m.tolist()
        vx, vz = obs.v_m_s.tolist()
        dx = rx - problem.target_x_m
        s = math.copysign(1.0, dx) if dx != 0.0 else math.copysign(1.0, vx)
        m = obs.mass_kg
        h = t * (rz - problem.zf_m) - abs(dx)  # glide_slope_margin_m
        h_dot = t * vz - s * vx
        drift = t * (d_hat[1] - problem.gravity_m_s2) - s * d_hat[0]
        best = _box_reach(t, problem.fx_max_n, problem.fz_max_n) / m + drift
        a_b = max(self.braking_fraction * best, 1e-6)
        room = max(h + self.slack_m, 0.0)
        root = math.sqrt(2.0 * a_b * room)
        h2 = h_dot + root
        required = -self.alpha_per_s * h2
        if root > 1e-9 and h_dot < 0.0:
            required -= a_b * h_dot / root
        return -s, t, m * (required - drift), h

    def guard(
        self, force_n: Array, obs: Observation, problem: GuidanceProblem, d_hat: Array
    ) -> tuple[Array, bool]:
        """``force_n`` projected onto the thrust box and the barrier at ``obs``, given the
        disturbance estimate ``d_hat``; and whether the projection changed it."""
        cx, cz, b, _ = self.constraint_components(obs, problem, (float(d_hat[0]), float(d_hat[1])))
        ux, uz = np.asarray(force_n, dtype=float).tolist()
        fx, fz, _ = project_components(ux, uz, cx, cz, b, problem.fx_max_n, problem.fz_max_n)
        return np.array([fx, fz]), (fx, fz) != (ux, uz)

    def constraint(
        self, obs: Observation, problem: GuidanceProblem, d_hat: Array
    ) -> tuple[Array, float, float]:
        """(c, b, h): the filter needs c . u >= b; h is the cone margin."""
        cx, cz, b, h = self.constraint_components(obs, problem, (float(d_hat[0]), float(d_hat[1])))
        return np.array([cx, cz]), b, h


def _dot2(a0: float, a1: float, b0: float, b1: float) -> float:
    """a . b for two-vectors, through numpy as the array form computes it: its BLAS dot fuses
    the second multiply-add, and the filter's own feedback through d_hat amplifies a difference
    in the last bit into a visibly different descent."""
    return float(np.dot([a0, a1], [b0, b1]))


_DOT_SLACK = 8.0 * 2.0**-53
"""|plain a.b - numpy's a.b| <= 4 u (|a0 b0| + |a1 b1|) (u = 2^-53): numpy fuses the second
multiply-add, the plain sum rounds three times. Twice that is the margin of ``_dot2_at_least``."""


def _dot2_at_least(a0: float, a1: float, b0: float, b1: float, bound: float) -> bool:
    """``_dot2``(a, b) >= bound, decided from the plain float sum when it is clear of ``bound``
    by more than the two can differ (the usual case), and through numpy otherwise."""
    p0, p1 = a0 * b0, a1 * b1
    gap = (p0 + p1) - bound
    margin = _DOT_SLACK * (abs(p0) + abs(p1)) + 1e-300  # + whatever underflow loses
    if gap > margin:
        return True
    if -gap > margin:
        return False
    return _dot2(a0, a1, b0, b1) >= bound  # close, or not finite


@functools.lru_cache(maxsize=64)
def _box_reach(tan_slope: float, fx_max: float, fz_max: float) -> float:
    """|c| . F_max = F_x + tan(theta) F_z: the box's best thrust along grad h (either side)."""
    return _dot2(1.0, abs(tan_slope), fx_max, fz_max)


def _sign(value: float) -> float:
    """np.sign for one float."""
    return 1.0 if value > 0.0 else (-1.0 if value < 0.0 else value * 0.0)


def project_components(
    u0x: float, u0z: float, cx: float, cz: float, b: float, fx_max: float, fz_max: float
) -> tuple[float, float, bool]:
    """``project_to_box_halfplane`` in plain floats: (u_x, u_z, feasible)."""
    u0x, u0z = clip_symmetric(u0x, fx_max), clip_symmetric(u0z, fz_max)
    if _dot2_at_least(cx, cz, u0x, u0z, b):
        return u0x, u0z, True
    ax, az = cx * fx_max, cz * fz_max  # constraint on y: a . y >= b
    y0x, y0z = u0x / fx_max, u0z / fz_max
    # candidates: projection onto the line, then the line's crossings of the square's edges
    k = (b - _dot2(ax, az, y0x, y0z)) / _dot2(ax, az, ax, az)
    candidates = [(y0x + k * ax, y0z + k * az)]
    if abs(az) > 1e-300:  # crossings of the edges y_x = -1, +1
        candidates += [(edge, (b - ax * edge) / az) for edge in (-1.0, 1.0)]
    if abs(ax) > 1e-300:  # crossings of the edges y_z = -1, +1
        candidates += [((b - az * edge) / ax, edge) for edge in (-1.0, 1.0)]
    best: tuple[float, float] | None = None
    best_d2 = math.inf
    limit = 1.0 + 1e-12
    for yx, yz in candidates:
        if abs(yx) <= limit and abs(yz) <= limit:
            ex, ez = yx - y0x, yz - y0z
            d2 = ex * ex + ez * ez
            if best is None or d2 < best_d2:
                best, best_d2 = (yx, yz), d2
    if best is None:
        return _sign(ax) * fx_max, _sign(az) * fz_max, False
    return clip_symmetric(best[0], 1.0) * fx_max, clip_symmetric(best[1], 1.0) * fz_max, True


def project_to_box_halfplane(u0: Array, c: Array, b: float, fmax: Array) -> tuple[Array, bool]:
    """Nearest u to u0 (in units of the box) with |u_i| <= fmax_i and c . u >= b.

    Returns (u, feasible). With y = u / fmax the problem is a Euclidean projection onto a
    half-plane intersected with the unit square; when they do not meet, the square's corner
    that maximises c . u is returned.
    """
    ux, uz, feasible = project_components(
        float(u0[0]), float(u0[1]), float(c[0]), float(c[1]), b, float(fmax[0]), float(fmax[1])
    )
    return np.array([ux, uz]), feasible


@dataclass(frozen=True)
class FilteredState:
    inner: Any
    previous: Observation | None
    last_force_n: Array


@dataclass(frozen=True)
class Filtered:
    """Any law behind the cone filter. The inner law is told the thrust actually commanded
    (laws that remember their own command keep it in ``last_force_n``)."""

    name: ClassVar[str] = "filtered"
    inner: GuidanceLaw = field(default_factory=ZemZev)
    cone: ConeFilter = field(default_factory=ConeFilter)

    def reset(self, problem: GuidanceProblem, observation: Observation) -> FilteredState:
        return FilteredState(self.inner.reset(problem, observation), None, np.zeros(2))

    def step(
        self, state: FilteredState, observation: Observation, problem: GuidanceProblem
    ) -> tuple[FilteredState, Array, StepInfo]:
        inner_before = state.inner
        inner_state, u0, info = self.inner.step(inner_before, observation, problem)
        d = info.disturbance_estimate_m_s2
        if (
            type(inner_before) is CriticState
            and inner_before.previous is state.previous
            and inner_before.last_force_n is state.last_force_n
            and d is not None
        ):  # the critic has just estimated d_hat from these very inputs
            d_hat = (float(d[0]), float(d[1]))
        else:
            d_hat = disturbance_components(state.previous, observation, state.last_force_n, problem)
        cx, cz, b, h = self.cone.constraint_components(observation, problem, d_hat)
        fx_max, fz_max = problem.fx_max_n, problem.fz_max_n
        u0x, u0z = np.asarray(u0, dtype=float).tolist()
        # clip_symmetric, inlined:
        clipped_x = -fx_max if u0x < -fx_max else (fx_max if u0x > fx_max else u0x)
        clipped_z = -fz_max if u0z < -fz_max else (fz_max if u0z > fz_max else u0z)
        fx, fz, feasible = project_components(clipped_x, clipped_z, cx, cz, b, fx_max, fz_max)
        if (
            fx == u0x
            and fz == u0z
            and type(inner_state) is CriticState
            and inner_state.last_force_n is u0
        ):  # the critic's own array already holds exactly this command
            force = u0
        else:
            force = np.array([fx, fz])
            inner_state = _commanded(inner_state, force)
        extra = {
            **info.extra,  # (empty for the project's laws)
            "cone_margin_m": h,
            "filter_active": fx != clipped_x or fz != clipped_z,
            "filter_feasible": feasible,
        }
        if type(info) is StepInfo:  # what dataclasses.replace(info, extra=extra) builds
            info = StepInfo(info.weights, info.residual, d, extra)
        else:
            info = replace(info, extra=extra)
        return FilteredState(inner_state, observation, force), force, info


def _commanded(inner_state: Any, force: Array) -> Any:
    """The inner law's state told the thrust actually commanded, where it keeps its own.

    The critic's state is rebuilt directly: ``dataclasses.replace`` costs as much as the whole
    filter."""
    if type(inner_state) is CriticState:
        return CriticState(
            inner_state.adaptive,
            inner_state.previous,
            force,
            inner_state.previous_regressor,
            inner_state.braking,
        )
    if hasattr(inner_state, "last_force_n"):
        return replace(inner_state, last_force_n=force)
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
