"""The onboard guard (sim_vehicle.onboard_guard) applied to setpoints flown past their state."""

from __future__ import annotations

import numpy as np
import pytest

from service.announcement import problem_of
from service.guidance.cone_filter import ConeFilter
from service.guidance.problem import Observation
from sim_vehicle.announcement import announcement_of
from sim_vehicle.onboard_guard import OnboardGuard
from sim_vehicle.scenario import load_scenario

SCENARIO = load_scenario()
PROBLEM = problem_of(announcement_of(SCENARIO.vehicle, SCENARIO.mission))


def at(inside_m: float, vx: float, vz: float = 0.0) -> Observation:
    """A lander ``inside_m`` inside the cone's +x edge, 1000 m up, with velocity (vx, vz)."""
    rz = 1000.0
    rx = PROBLEM.target_x_m + PROBLEM.tan_glide_slope * (rz - PROBLEM.zf_m) - inside_m
    return Observation(10.0, np.array([rx, rz]), np.array([vx, vz]), 55000.0)


@pytest.mark.timeout(30)
def test_a_setpoint_pushing_out_of_the_cone_is_turned_back_inside_the_box() -> None:
    guard = OnboardGuard(PROBLEM)
    obs = at(0.0, vx=5.0)  # on the edge, heading out
    outward = np.array([PROBLEM.fx_max_n, 0.0])
    guarded = guard.guard(outward, obs)
    c, b, _ = ConeFilter().constraint(obs, PROBLEM, np.zeros(2))
    assert float(c @ guarded) >= b - 1e-6 * abs(b)
    assert np.all(np.abs(guarded) <= [PROBLEM.fx_max_n, PROBLEM.fz_max_n])
    assert guard.interventions == 1


@pytest.mark.timeout(30)
def test_a_harmless_setpoint_passes_unchanged() -> None:
    guard = OnboardGuard(PROBLEM)
    inward = np.array([-0.5 * PROBLEM.fx_max_n, 0.6 * PROBLEM.fz_max_n])
    assert np.array_equal(guard.guard(inward, at(500.0, vx=-5.0)), inward)
    assert guard.interventions == 0


@pytest.mark.timeout(30)
def test_the_disturbance_estimate_comes_from_what_was_flown() -> None:
    guard = OnboardGuard(PROBLEM)
    before = at(0.0, vx=5.0)
    guard.flown(before, np.array([0.0, 0.0]))  # engine off over the sample
    g, push = PROBLEM.gravity_m_s2, 0.5  # ... and the lander still gained 0.5 m/s^2 along x
    after = Observation(10.1, before.r_m, before.v_m_s + np.array([push, -g]) * 0.1, 55000.0)
    outward = np.array([0.2 * PROBLEM.fx_max_n, 0.0])
    guarded = guard.guard(outward, after)
    c, b, _ = ConeFilter().constraint(after, PROBLEM, np.array([push, 0.0]))
    assert float(c @ guarded) >= b - 1e-6 * abs(b)  # the barrier with the estimated push
    naive = OnboardGuard(PROBLEM).guard(outward, after)  # no history: d_hat = 0
    assert not np.allclose(guarded, naive)
