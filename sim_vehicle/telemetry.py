"""What the vehicle reports, at the resolution MAVLink carries it.

LOCAL_POSITION_NED and SET_POSITION_TARGET_LOCAL_NED carry float32 values and a millisecond
clock. The vehicle reports its state at that resolution and applies commands at that
resolution, in-process or over the wire alike, so a lockstep SITL run can replay
``pdg simulate`` bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_vehicle.dynamics import TruthState

Array = NDArray[np.float64]


def float32(values: Array | float) -> Array:
    """Round to the nearest float32 and return float64 (exactly representable)."""
    return np.asarray(np.float32(values), dtype=np.float64)


def time_ms(t_s: float) -> int:
    return round(t_s * 1000.0)


@dataclass(frozen=True)
class NavSample:
    """A reported state: sim time in whole milliseconds and float32 values."""

    time_ms: int
    r_m: Array
    v_m_s: Array
    mass_kg: float
    propellant_kg: float

    @property
    def time_s(self) -> float:
        return self.time_ms / 1000.0


def report(state: TruthState, dry_mass_kg: float) -> NavSample:
    return NavSample(
        time_ms(state.t_s),
        float32(state.r_m),
        float32(state.v_m_s),
        float(float32(state.mass_kg)),
        float(float32(state.mass_kg - dry_mass_kg)),
    )


def received_command(force_n: Array) -> Array:
    """A thrust command as it arrives over MAVLink (float32)."""
    return float32(np.asarray(force_n, dtype=float))
