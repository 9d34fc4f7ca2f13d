"""The glide-slope cone and the state barrier X of eq. (10), for one vehicle or N.

``r_m`` is (2,) with a ``GuidanceProblem`` or (N, 2) with a ``ProblemBatch``; every operation is
element-wise.
"""

from __future__ import annotations

from typing import Any

from service.guidance.exact import max_
from service.guidance.problem import Array


def glide_slope_margin_m(r_m: Array, problem: Any) -> Any:
    """tan(theta)(rz - zf) - |rx - x*|: >= 0 inside the cone of eq. (4)."""
    return problem.tan_glide_slope * (r_m[..., 1] - problem.zf_m) - abs(
        r_m[..., 0] - problem.target_x_m
    )


def state_barrier(r_m: Array, problem: Any, sigma1: float, sigma2: float, floor_m: float) -> Any:
    """Eq. (10): X = sigma1 / (cone margin) + sigma2 / (rz - zf).

    Outside the cone or below zf the paper's barrier is undefined (negative denominators); the
    denominators are floored at ``floor_m`` so X stays large and positive there.
    """
    height = r_m[..., 1] - problem.zf_m
    cone = glide_slope_margin_m(r_m, problem)
    return sigma1 / max_(cone, floor_m) + sigma2 / max_(height, floor_m)
