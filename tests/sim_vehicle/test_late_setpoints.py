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

import service.guidance.estimation as estimation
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
def test_the_cone_rider_stays_inside_the_cone_with_late_setpoints(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Case 1 IC 19 rides the cone with the lateral thrust near the box. With setpoints up to
    two samples late it stays within the landed tolerance; without the clip on the disturbance
    estimate (service.guidance.estimation) the same delays took it 0.79 m outside (measured:
    -0.34 m clipped against -0.35 to -0.79 m unclipped over delay seeds 0-4 and this one)."""
    clipped = fly_late(1, 19, seed=2119, max_delay_samples=2.0)
    assert clipped.landed, clipped
    assert clipped.min_glide_slope_margin_m > -0.4
    monkeypatch.setattr(estimation, "DISTURBANCE_BOUND_M_S2", math.inf)
    unclipped = fly_late(1, 19, seed=2119, max_delay_samples=2.0)
    assert unclipped.min_glide_slope_margin_m < -0.5  # the defect the clip removes
