"""The setpoint-loss failsafe's mode selection (sim_vehicle.failsafe)."""

from __future__ import annotations

import numpy as np
import pytest

from service.announcement import problem_of
from service.guidance.cone_filter import ZemZevCone
from service.guidance.problem import Observation
from sim_vehicle.announcement import announcement_of
from sim_vehicle.failsafe import FailsafeConfig, Mode, select_mode
from sim_vehicle.fallback import FallbackParams
from sim_vehicle.scenario import load_scenario

DT = 0.1


@pytest.mark.timeout(10)
def test_guided_hold_then_fallback_as_the_setpoint_ages() -> None:
    config = FailsafeConfig(hold_s=0.5)
    assert select_mode(10.0, None, config, DT) is Mode.FALLBACK
    assert select_mode(10.0, 10.0, config, DT) is Mode.GUIDED
    assert select_mode(10.0, 9.9, config, DT) is Mode.GUIDED  # the normal zero-order hold
    assert select_mode(10.0, 9.8, config, DT) is Mode.HOLD
    assert select_mode(10.0, 9.5, config, DT) is Mode.HOLD
    assert select_mode(10.0, 9.4, config, DT) is Mode.FALLBACK


@pytest.mark.timeout(10)
def test_near_touchdown_a_setpoint_is_held_for_a_fraction_of_the_time_to_go() -> None:
    config = FailsafeConfig(hold_s=0.5, hold_tgo_fraction=0.1)
    assert select_mode(40.0, 39.7, config, DT, time_to_go_s=10.0) is Mode.HOLD  # 0.3 <= 0.5
    assert select_mode(48.0, 47.7, config, DT, time_to_go_s=2.0) is Mode.FALLBACK  # 0.3 > 0.2
    assert select_mode(48.0, 47.8, config, DT, time_to_go_s=2.0) is Mode.HOLD
    assert select_mode(49.5, 49.3, config, DT, time_to_go_s=0.5) is Mode.FALLBACK
    assert select_mode(49.5, 49.4, config, DT, time_to_go_s=0.5) is Mode.GUIDED  # unaffected


@pytest.mark.timeout(10)
def test_bad_failsafe_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="hold_s"):
        FailsafeConfig(hold_s=-1.0)
    with pytest.raises(ValueError, match="hold_tgo_fraction"):
        FailsafeConfig(hold_tgo_fraction=float("nan"))


@pytest.mark.timeout(20)
def test_fallback_engaged_one_sample_before_touchdown_still_thrusts_up() -> None:
    """A state recorded at speed 10 (case 1, IC 14, t = 49.9 s) where the failsafe engaged the
    fallback for the last sample: with plain ZEM/ZEV's 0.05 s floor the filtered fallback
    thrust down and sideways (the lander touched down at 1.2 m/s); floored like the critic it
    brakes, as the critic would."""
    scenario = load_scenario()
    problem = problem_of(announcement_of(scenario.vehicle, scenario.mission))
    obs = Observation(
        49.900000000000006,
        np.array([0.008614448732908876, 0.5170536784316168]),
        np.array([-0.19038450128621873, -0.06748465016498201]),
        50880.83685921876,
    )

    def first_command(law: ZemZevCone) -> np.ndarray:
        return law.step(law.reset(problem, obs), obs, problem)[1]

    unfloored = first_command(ZemZevCone())
    assert unfloored[1] < 0.0  # the defect this guards against
    fx, fz = first_command(FallbackParams().law())
    assert 0.0 < fz <= problem.fz_max_n
    assert 0.0 < fx < 0.1 * problem.fx_max_n  # a gentle push against the drift (vx < 0)
