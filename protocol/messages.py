"""Domain messages exchanged between vehicle and guidance, in the paper's frame and SI units.

These are what the runtimes see. :mod:`protocol.codec` is the only place that turns them into
MAVLink 2 frames and back, converting frames (x downrange = north, z up = -down) and units.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class VehicleState:
    """One state sample, stamped with sim time (LOCAL_POSITION_NED + PDG_MASS)."""

    time_s: float
    r_m: Array
    v_m_s: Array
    mass_kg: float
    propellant_kg: float


@dataclass(frozen=True)
class Announcement:
    """One-time vehicle limits and mission (dialect messages PDG_VEHICLE and PDG_MISSION)."""

    wet_mass_kg: float
    dry_mass_kg: float
    exhaust_velocity_m_s: float
    fx_max_n: float
    fz_max_n: float
    tf_s: float
    zf_m: float
    glide_slope_rad: float
    gravity_m_s2: float
    target_x_m: float
    dt_s: float


class SetpointKind(IntEnum):
    FORCE = 1
    ACCELERATION = 2


@dataclass(frozen=True)
class Setpoint:
    """SET_POSITION_TARGET_LOCAL_NED answering the state stamped ``time_s``.

    FORCE: ``value`` is [Fx, Fz] in N. ACCELERATION: [ax, az] thrust acceleration in m/s^2.
    """

    time_s: float
    value: Array
    kind: SetpointKind = SetpointKind.FORCE


@dataclass(frozen=True)
class Heartbeat:
    is_guidance: bool
    active: bool


class Command(IntEnum):
    MISSION_START = 300  # MAV_CMD_MISSION_START
    ABORT = 185  # MAV_CMD_DO_FLIGHTTERMINATION
    REQUEST_ANNOUNCEMENT = 512  # MAV_CMD_REQUEST_MESSAGE, param1 = PDG_VEHICLE's id


class CommandResult(IntEnum):
    ACCEPTED = 0  # MAV_RESULT_ACCEPTED
    DENIED = 2  # MAV_RESULT_DENIED
    UNSUPPORTED = 3  # MAV_RESULT_UNSUPPORTED
    FAILED = 4  # MAV_RESULT_FAILED


@dataclass(frozen=True)
class CommandRequest:
    command: Command
    target_system: int


@dataclass(frozen=True)
class CommandAck:
    command: Command
    result: CommandResult


@dataclass(frozen=True)
class StatusText:
    severity: int  # MAV_SEVERITY, 0 emergency .. 7 debug
    text: str


@dataclass(frozen=True)
class GuidanceDiagnostics:
    """Dialect PDG_GUIDANCE_DIAG: what the law reports with each setpoint."""

    time_s: float
    residual: float
    rejected_total: int


Message = (
    VehicleState
    | Announcement
    | Setpoint
    | Heartbeat
    | CommandRequest
    | CommandAck
    | StatusText
    | GuidanceDiagnostics
)
