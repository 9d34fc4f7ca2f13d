"""The glide-slope cone and the state barrier X of eq. (10)."""

from __future__ import annotations

from service.guidance.problem import Array, GuidanceProblem


def glide_slope_margin_m(r_m: Array, problem: GuidanceProblem) -> float:
    """tan(theta)(rz - zf) - |rx - x*|: >= 0 inside the cone of eq. (4)."""
    return problem.tan_glide_slope * (float(r_m[1]) - problem.zf_m) - abs(
        float(r_m[0]) - problem.target_x_m
    )


def state_barrier(
    r_m: Array, problem: GuidanceProblem, sigma1: float, sigma2: float, floor_m: float
) -> float:
    """Eq. (10): X = sigma1 / (cone margin) + sigma2 / (rz - zf).

    Outside the cone or below zf the paper's barrier is undefined (negative denominators); the
    denominators are floored at ``floor_m`` so X stays large and positive there.
    """
    rx, rz = r_m.tolist()
    height = rz - problem.zf_m
    # glide_slope_margin_m, written out
    cone = problem.tan_glide_slope * height - abs(rx - problem.target_x_m)
    return sigma1 / max(cone, floor_m) + sigma2 / max(height, floor_m)
