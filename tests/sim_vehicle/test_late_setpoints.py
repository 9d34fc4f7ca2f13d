"""The default law over a link that delivers every setpoint late.

In-process model of realtime delivery: each setpoint arrives a random fraction of 0 to 2
samples after its state; until it does, the vehicle flies its latest setpoint through the
onboard guard (sim_vehicle.onboard_guard), as the realtime runtime does. The law never learns
what was flown, so its disturbance estimate sees the difference as a disturbance.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.guidance import DEFAULT_LAW, make_law
from sim_vehicle.closed_loop import guidance_problem, ic_rng, observation_of
from sim_vehicle.lander import Lander
from sim_vehicle.onboard_guard import OnboardGuard
from sim_vehicle.outcome import Outcome
from sim_vehicle.scenario import load_scenario


def fly_late(case_id: int, ic: int, seed: int, max_delay_samples: float) -> Outcome:
    scenario = load_scenario()
    vehicle, mission = scenario.vehicle, scenario.mission
    problem = guidance_problem(vehicle, mission)
    law = make_law(DEFAULT_LAW)
    initial = scenario.case(case_id).initial_states[ic]
    lander = Lander(vehicle, mission, scenario.disturbance, initial, ic_rng(seed, case_id, ic))
    guard = OnboardGuard(problem)
    delays = np.random.default_rng(seed)
    n = mission.substeps
    obs = observation_of(lander.report())
    state = law.reset(problem, obs)
    latest: np.ndarray | None = None
    while not lander.done:
        state, command, _ = law.step(state, obs, problem)
        arrives = min(math.ceil(delays.uniform(0.0, max_delay_samples) * n), n)
        rows = np.empty((n, 2))
        rows[:arrives] = command if latest is None else guard.guard(latest, obs)
        rows[arrives:] = command
        latest = command  # in this sample, or by the start of the next
        guard.flown(obs, rows.mean(axis=0))
        lander.step(rows)
        obs = observation_of(lander.report())
    return lander.outcome()


@pytest.mark.timeout(60)
def test_the_cone_rider_stays_inside_the_cone_with_late_setpoints() -> None:
    """Case 1 IC 19 rides the cone with the lateral thrust near the box. With setpoints up to
    two samples late it stays within the landed tolerance (measured: -0.33 to -0.47 m over
    delay seeds 0-4 and 2119). The clip on the disturbance estimate
    (service.guidance.estimation) took the same delays from -0.79 m to -0.34 m with the fixed
    burn fraction 0.65; with the burn fraction derived from the announcement the unclipped
    estimate stays inside too (-0.37 to -0.47 m), so the clip is a bound here, not a fix."""
    for seed in (2119, 0, 1):
        late = fly_late(1, 19, seed=seed, max_delay_samples=2.0)
        assert late.landed, (seed, late)
        assert late.min_glide_slope_margin_m > -0.5
