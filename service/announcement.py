"""The guidance problem read from a vehicle's announcement.

Both the in-process loop (:mod:`sim_vehicle.closed_loop`) and the networked service derive the
law's parameters through :func:`problem_of`, so the two see identical values.
"""

from __future__ import annotations

from protocol.messages import Announcement
from service.guidance.problem import GuidanceProblem


def problem_of(a: Announcement) -> GuidanceProblem:
    """The law's parameters from the vehicle's announcement."""
    return GuidanceProblem(
        fx_max_n=a.fx_max_n,
        fz_max_n=a.fz_max_n,
        exhaust_velocity_m_s=a.exhaust_velocity_m_s,
        dry_mass_kg=a.dry_mass_kg,
        gravity_m_s2=a.gravity_m_s2,
        tf_s=a.tf_s,
        zf_m=a.zf_m,
        glide_slope_rad=a.glide_slope_rad,
        target_x_m=a.target_x_m,
    )
