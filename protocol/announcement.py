"""The vehicle's announcement: built from its truth parameters, read back as the law's problem.

Both the in-process loop and the networked service derive the guidance problem through
:func:`problem_of`, so the two see identical parameters.
"""

from __future__ import annotations

from protocol.messages import Announcement
from service.guidance.problem import GuidanceProblem
from sim_vehicle.scenario import Mission, Vehicle


def announcement_of(vehicle: Vehicle, mission: Mission) -> Announcement:
    return Announcement(
        wet_mass_kg=vehicle.wet_mass_kg,
        dry_mass_kg=vehicle.dry_mass_kg,
        exhaust_velocity_m_s=vehicle.exhaust_velocity_m_s,
        fx_max_n=vehicle.fx_max_n,
        fz_max_n=vehicle.fz_max_n,
        tf_s=mission.tf_s,
        zf_m=mission.zf_m,
        glide_slope_rad=mission.glide_slope_rad,
        gravity_m_s2=mission.gravity_m_s2,
        target_x_m=mission.target_x_m,
        dt_s=mission.dt_s,
    )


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
