"""The guidance's gate on incoming states: reject, count by reason, never raise.

A state is rejected when it is non-finite, outside the flight envelope, a duplicate of the last
accepted stamp, or older than it (out of order or stale). Rejected states never reach the law.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.messages import Announcement, VehicleState

MAX_POSITION_M = 1.0e6
MAX_SPEED_M_S = 1.0e4


@dataclass
class StateGate:
    """Per-vehicle admission of states; the caller counts the reasons it returns."""

    announcement: Announcement
    last_time_s: float | None = None

    def check(self, state: VehicleState) -> str | None:
        """Return the rejection reason, or None and remember the stamp if the state is fit."""
        reason = self._reason(state)
        if reason is None:
            self.last_time_s = state.time_s
        return reason

    def _reason(self, s: VehicleState) -> str | None:
        r = np.asarray(s.r_m, dtype=float).ravel().tolist()  # plain floats: runs for every state
        v = np.asarray(s.v_m_s, dtype=float).ravel().tolist()
        if not all(math.isfinite(float(x)) for x in (s.time_s, s.mass_kg, s.propellant_kg, *r, *v)):
            return "non_finite"
        a = self.announcement
        if (
            max(abs(x) for x in r) > MAX_POSITION_M
            or max(abs(x) for x in v) > MAX_SPEED_M_S
            or not 0.0 < s.mass_kg <= 1.5 * a.wet_mass_kg
            or not 0.0 <= s.propellant_kg <= s.mass_kg
            or not 0.0 <= s.time_s <= a.tf_s + a.dt_s
        ):
            return "envelope"
        if self.last_time_s is not None:
            if s.time_s == self.last_time_s:
                return "duplicate"
            if s.time_s < self.last_time_s:
                return "out_of_order"
        return None
