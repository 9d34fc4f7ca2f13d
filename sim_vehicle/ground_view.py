"""What a ground station is told about the vehicle: its flight mode, landed state, attitude and
propellant, as MAVLink ground tools (MAVProxy, QGroundControl, MAVSDK) read them.

Flight modes. The HEARTBEAT carries MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and a ``custom_mode``
whose low 16 bits are the pdg mode number and whose high 16 bits give the nearest PX4 mode in
PX4's layout (main mode in bits 16-23, sub-mode in bits 24-31). MAVSDK decodes the custom
mode of every autopilot that is not ArduPilot in PX4's layout, so it names each pdg mode;
MAVProxy shows ``Mode(<custom_mode>)``. See ``docs/ground-stations.md`` for the table.

Attitude. The vehicle's thrust axis points along the applied thrust. The body frame is the
aeronautical one with the thrust along -z body and the nose (x body) north when the thrust is
vertical; so the vehicle is level when it thrusts straight up, and it pitches nose-down as it
tilts its thrust north: pitch = -atan2(Fx, Fz), roll = yaw = 0 (heading north, downrange).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD = 4, 6
PX4_SUB_READY, PX4_SUB_LOITER, PX4_SUB_LAND = 1, 3, 6

# MAV_MODE_FLAG, MAV_STATE and MAV_LANDED_STATE values (common.xml, minimal.xml).
CUSTOM_MODE_ENABLED, AUTO_ENABLED, GUIDED_ENABLED, SAFETY_ARMED = 1, 4, 8, 128
STATE_STANDBY, STATE_ACTIVE, STATE_FLIGHT_TERMINATION = 3, 4, 7
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_LANDING = 1, 2, 4


@dataclass(frozen=True)
class ModeInfo:
    number: int
    px4_main: int
    px4_sub: int
    mavsdk_name: str
    base_flags: int
    system_status: int
    landed_state: int


class FlightMode(Enum):
    """The vehicle's mode as a ground station sees it: before, during and after the descent."""

    STANDBY = ModeInfo(1, PX4_MAIN_AUTO, PX4_SUB_READY, "READY", 0, STATE_STANDBY, LANDED_IN_AIR)
    """Announcing, waiting for MISSION_START; the sim clock has not started."""
    GUIDED = ModeInfo(
        2, PX4_MAIN_OFFBOARD, 0, "OFFBOARD", SAFETY_ARMED | GUIDED_ENABLED, STATE_ACTIVE,
        LANDED_LANDING,
    )  # fmt: skip
    """Flying the guidance service's setpoints."""
    HOLD = ModeInfo(
        3, PX4_MAIN_AUTO, PX4_SUB_LOITER, "HOLD", SAFETY_ARMED | AUTO_ENABLED, STATE_ACTIVE,
        LANDED_LANDING,
    )  # fmt: skip
    """Setpoints stale: holding the last one (the failsafe's hold)."""
    FALLBACK = ModeInfo(
        4, PX4_MAIN_AUTO, PX4_SUB_LAND, "LAND", SAFETY_ARMED | AUTO_ENABLED, STATE_ACTIVE,
        LANDED_LANDING,
    )  # fmt: skip
    """Setpoints lost: the onboard fallback law flies."""
    LANDED = ModeInfo(5, PX4_MAIN_AUTO, PX4_SUB_READY, "READY", 0, STATE_STANDBY, LANDED_ON_GROUND)
    """The descent ended in a landing (the ``landed`` verdict of :mod:`sim_vehicle.outcome`)."""
    ENDED = ModeInfo(6, 0, 0, "UNKNOWN", 0, STATE_FLIGHT_TERMINATION, LANDED_ON_GROUND)
    """The descent ended without a landing: a crash, a miss, a violated cone or box, an
    abort, or a stop."""

    @property
    def custom_mode(self) -> int:
        info = self.value
        return (info.px4_sub << 24) | (info.px4_main << 16) | info.number

    @property
    def base_mode(self) -> int:
        return CUSTOM_MODE_ENABLED | self.value.base_flags

    @property
    def label(self) -> str:
        return self.name.lower()


FAILSAFE_MODES = {"guided": FlightMode.GUIDED, "hold": FlightMode.HOLD,
                  "fallback": FlightMode.FALLBACK}  # fmt: skip
"""The failsafe's modes (:class:`sim_vehicle.failsafe.Mode` values) as flight modes."""


def pitch_rad(fx_n: float, fz_n: float) -> float:
    """The pitch of a vehicle thrusting (fx, fz): see the module; 0 with the engine off."""
    if fx_n == 0.0 and fz_n == 0.0:
        return 0.0
    return -math.atan2(fx_n, fz_n)


def propellant_percent(propellant_kg: float, initial_kg: float) -> int:
    """Propellant left as a whole percentage of the initial load, 0..100 (BATTERY_STATUS)."""
    if initial_kg <= 0.0:
        return 0
    return max(0, min(100, round(100.0 * propellant_kg / initial_kg)))
