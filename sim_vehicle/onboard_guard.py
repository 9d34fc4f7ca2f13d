"""The vehicle's onboard glide-slope guard for setpoints flown past the state they answer.

A setpoint is computed for the state it answers. In realtime it also flies the start of the
next sample (until the next one arrives) and, while setpoints are late, the failsafe holds it
for several samples. Applied to a state it was not computed for, it can push a lander that
rides the cone across it. The guard passes such a setpoint through the same control-barrier
filter the service uses (:class:`~service.guidance.cone_filter.ConeFilter`), evaluated at the
vehicle's current state, with the disturbance estimated onboard from the last two states and
the thrust actually flown. A setpoint that answers the current state is applied as it is, so
lockstep runs are untouched.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from service.guidance.cone_filter import ConeFilter
from service.guidance.estimation import estimate_disturbance
from service.guidance.problem import Array, GuidanceProblem, Observation


@dataclass
class OnboardGuard:
    problem: GuidanceProblem
    cone: ConeFilter = field(default_factory=ConeFilter)
    previous: Observation | None = None
    flown_n: Array = field(default_factory=lambda: np.zeros(2))
    interventions: int = 0

    def flown(self, observation: Observation, mean_force_n: Array) -> None:
        """Record that ``mean_force_n`` was flown over the sample that began at ``observation``."""
        self.previous, self.flown_n = observation, np.asarray(mean_force_n, dtype=float)

    def guard(self, force_n: Array, observation: Observation) -> Array:
        """``force_n`` projected onto the thrust box and the cone barrier at ``observation``."""
        d_hat = estimate_disturbance(self.previous, observation, self.flown_n, self.problem)
        force, changed = self.cone.guard(force_n, observation, self.problem, d_hat)
        self.interventions += changed
        return force
