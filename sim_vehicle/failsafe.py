"""Setpoint-loss failsafe (like PX4's COM_OF_LOSS_T): hold, then an onboard fallback law.

Pure: the mode is a function of the sim time now and the stamp of the freshest setpoint.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

from sim_vehicle.fallback import FallbackParams


class Mode(Enum):
    GUIDED = "guided"  # a setpoint answering the current state is applied
    HOLD = "hold"  # the last setpoint is held while it is younger than the hold time
    FALLBACK = "fallback"  # the onboard fallback law flies


@dataclass(frozen=True)
class FailsafeConfig:
    """hold_s: the longest a setpoint is held. hold_tgo_fraction: near touchdown a held
    setpoint goes stale faster, since the commanded thrust changes on the scale of the time to
    go; a setpoint is held only while its age is also within this fraction of the time to go.
    fallback: what flies after the hold."""

    hold_s: float = 0.5
    hold_tgo_fraction: float = 0.1
    fallback: FallbackParams = field(default_factory=FallbackParams)

    def __post_init__(self) -> None:
        if not self.hold_s >= 0.0:
            raise ValueError("failsafe.hold_s must be >= 0")
        if not self.hold_tgo_fraction >= 0.0:
            raise ValueError("failsafe.hold_tgo_fraction must be >= 0")


def select_mode(
    now_s: float,
    last_setpoint_s: float | None,
    config: FailsafeConfig,
    dt_s: float,
    time_to_go_s: float = float("inf"),
) -> Mode:
    """GUIDED while the freshest setpoint answers this state or the one before (its age is at
    most one control sample, the normal zero-order hold); HOLD while its age is within both
    hold_s and hold_tgo_fraction of the time to go; FALLBACK after."""
    if last_setpoint_s is None:
        return Mode.FALLBACK
    age = now_s - last_setpoint_s
    if age <= dt_s + 1e-9:
        return Mode.GUIDED
    hold = min(config.hold_s, config.hold_tgo_fraction * max(time_to_go_s, 0.0))
    return Mode.HOLD if age <= hold + 1e-9 else Mode.FALLBACK
