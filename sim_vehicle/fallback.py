"""The vehicle's onboard fallback law and its parameters, owned by the vehicle.

When setpoints stay stale past the hold (:mod:`sim_vehicle.failsafe`), the vehicle flies
ZEM/ZEV behind the glide-slope filter on its own computer. Its parameters are the vehicle's:
the guidance service may tune its laws differently without changing how a lander fails safe.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from service.guidance.cone_filter import ConeFilter, ZemZevCone
from service.guidance.zemzev import ZemZev


@dataclass(frozen=True)
class FallbackParams:
    """t_go_floor_s: the fallback's time to go is floored at 0.3 s. Near touchdown the
    failsafe engages for single samples; with plain ZEM/ZEV's 0.05 s floor a fallback engaged
    at t_go = 0.1 s commanded a downward thrust (-140 kN) that left a lander at 1.2 m/s
    (measured, ``pdg demo --mode realtime --speed 10``). At 0.3 s the gains 6/T^2, 2/T stay
    those of the last three samples. cone: the glide-slope filter the fallback flies behind,
    and that guards setpoints flown past the state they answer
    (:mod:`sim_vehicle.onboard_guard`)."""

    t_go_floor_s: float = 0.3
    cone: ConeFilter = field(default_factory=ConeFilter)

    def __post_init__(self) -> None:
        if not self.t_go_floor_s > 0.0:
            raise ValueError("fallback.t_go_floor_s must be > 0")

    def law(self) -> ZemZevCone:
        """The fallback law: ZEM/ZEV, t_go floored, behind the glide-slope filter."""
        return ZemZevCone(inner=ZemZev(t_go_floor_s=self.t_go_floor_s), cone=self.cone)
