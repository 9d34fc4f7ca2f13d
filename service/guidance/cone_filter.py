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

import math
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np

from service.guidance.constraints import glide_slope_margin_m
from service.guidance.critic import Critic
from service.guidance.estimation import estimate_disturbance
from service.guidance.law import GuidanceLaw
from service.guidance.problem import Array, GuidanceProblem, Observation, StepInfo
from service.guidance.zemzev import ZemZev


@dataclass(frozen=True)
class ConeFilter:
    """alpha [1/s]: class-K gain; braking_fraction: share of the box's best acceleration along
    grad h that the barrier counts on; slack_m: how far outside the cone the filter tolerates
    (inside the 0.5 m of the ``landed`` definition)."""

    alpha_per_s: float = 1.0
    braking_fraction: float = 0.5
    slack_m: float = 0.25

    def constraint(
        self, obs: Observation, problem: GuidanceProblem, d_hat: Array
    ) -> tuple[Array, float, float]:
        """(c, b, h): the filter needs c . u >= b; h is the cone margin."""
        t = problem.tan_glide_slope
        dx = float(obs.r_m[0]) - problem.target_x_m
        s = math.copysign(1.0, dx) if dx != 0.0 else math.copysign(1.0, float(obs.v_m_s[0]))
        c = np.array([-s, t])
        m = obs.mass_kg
        h = glide_slope_margin_m(obs.r_m, problem)
        h_dot = t * float(obs.v_m_s[1]) - s * float(obs.v_m_s[0])
        drift = t * (float(d_hat[1]) - problem.gravity_m_s2) - s * float(d_hat[0])
        best = float(np.abs(c) @ problem.thrust_max_n) / m + drift
        a_b = max(self.braking_fraction * best, 1e-6)
        room = max(h + self.slack_m, 0.0)
        root = math.sqrt(2.0 * a_b * room)
        h2 = h_dot + root
        required = -self.alpha_per_s * h2
        if root > 1e-9 and h_dot < 0.0:
            required -= a_b * h_dot / root
        return c, m * (required - drift), h


def project_to_box_halfplane(u0: Array, c: Array, b: float, fmax: Array) -> tuple[Array, bool]:
    """Nearest u to u0 (in units of the box) with |u_i| <= fmax_i and c . u >= b.

    Returns (u, feasible). With y = u / fmax the problem is a Euclidean projection onto a
    half-plane intersected with the unit square; when they do not meet, the square's corner
    that maximises c . u is returned.
    """
    u0 = np.clip(u0, -fmax, fmax)
    if float(c @ u0) >= b:
        return u0, True
    a = c * fmax  # constraint on y: a . y >= b
    y0 = u0 / fmax
    best: Array | None = None
    # candidates: projection onto the line, then the line's crossings of the square's edges
    y_line = y0 + (b - float(a @ y0)) / float(a @ a) * a
    candidates = [y_line]
    for i in range(2):
        j = 1 - i
        if abs(a[j]) > 1e-300:
            for edge in (-1.0, 1.0):
                y = np.empty(2)
                y[i] = edge
                y[j] = (b - a[i] * edge) / a[j]
                candidates.append(y)
    for y in candidates:
        if np.all(np.abs(y) <= 1.0 + 1e-12) and (
            best is None or np.sum((y - y0) ** 2) < np.sum((best - y0) ** 2)
        ):
            best = y
    if best is None:
        return np.sign(a) * fmax, False
    return np.clip(best, -1.0, 1.0) * fmax, True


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
        inner_state, u0, info = self.inner.step(state.inner, observation, problem)
        d_hat = estimate_disturbance(state.previous, observation, state.last_force_n, problem)
        c, b, h = self.cone.constraint(observation, problem, d_hat)
        force, feasible = project_to_box_halfplane(
            np.asarray(u0, dtype=float), c, b, problem.thrust_max_n
        )
        if hasattr(inner_state, "last_force_n"):
            inner_state = replace(inner_state, last_force_n=force)
        extra = {
            **info.extra,
            "cone_margin_m": h,
            "filter_active": bool(
                np.any(force != np.clip(u0, -problem.thrust_max_n, problem.thrust_max_n))
            ),
            "filter_feasible": feasible,
        }
        info = replace(info, extra=extra)
        return FilteredState(inner_state, observation, force), force, info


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
