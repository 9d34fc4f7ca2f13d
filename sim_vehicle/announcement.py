"""What the vehicle announces of itself: its limits and mission, as the wire carries them."""

from __future__ import annotations

from protocol.messages import Announcement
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
