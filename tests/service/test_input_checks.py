"""The guidance's gate on incoming states: each rejection reason, its precedence, the envelope's
edges, and that only accepted states move the stamp the next one is judged against."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from protocol.messages import VehicleState
from service.input_checks import MAX_POSITION_M, MAX_SPEED_M_S, StateGate
from sim_vehicle.announcement import announcement_of
from sim_vehicle.scenario import load_scenario

pytestmark = pytest.mark.timeout(30)

SCENARIO = load_scenario()
ANNOUNCEMENT = announcement_of(SCENARIO.vehicle, SCENARIO.mission)
WET_KG = ANNOUNCEMENT.wet_mass_kg
LAST_STAMP_S = ANNOUNCEMENT.tf_s + ANNOUNCEMENT.dt_s


def state(
    t_s: float = 1.0,
    r: tuple[float, float] = (0.0, 1500.0),
    v: tuple[float, float] = (100.0, -75.0),
    mass_kg: float = 56000.0,
    propellant_kg: float = 16000.0,
) -> VehicleState:
    return VehicleState(t_s, np.array(r), np.array(v), mass_kg, propellant_kg)


def test_a_fit_state_is_accepted_and_its_stamp_remembered() -> None:
    gate = StateGate(ANNOUNCEMENT)
    assert gate.last_time_s is None
    assert gate.check(state(0.0)) is None
    assert gate.last_time_s == 0.0
    assert gate.check(state(0.1)) is None
    assert gate.last_time_s == 0.1


NON_FINITE = {
    "time": state(t_s=math.nan),
    "rx": state(r=(math.nan, 1500.0)),
    "rz": state(r=(0.0, math.inf)),
    "vx": state(v=(-math.inf, -75.0)),
    "vz": state(v=(100.0, math.nan)),
    "mass": state(mass_kg=math.inf),
    "propellant": state(propellant_kg=math.nan),
}


@pytest.mark.parametrize("bad", list(NON_FINITE.values()), ids=list(NON_FINITE))
def test_any_non_finite_value_is_rejected(bad: VehicleState) -> None:
    gate = StateGate(ANNOUNCEMENT)
    assert gate.check(bad) == "non_finite"
    assert gate.last_time_s is None


OUTSIDE = {
    "rx-too-far": state(r=(-1.001 * MAX_POSITION_M, 1500.0)),
    "rz-too-high": state(r=(0.0, 1.001 * MAX_POSITION_M)),
    "vx-too-fast": state(v=(1.001 * MAX_SPEED_M_S, 0.0)),
    "vz-too-fast": state(v=(0.0, -1.001 * MAX_SPEED_M_S)),
    "zero-mass": state(mass_kg=0.0, propellant_kg=0.0),
    "negative-mass": state(mass_kg=-1.0, propellant_kg=0.0),
    "mass-above-1.5-wet": state(mass_kg=1.5 * WET_KG * 1.001),
    "negative-propellant": state(propellant_kg=-1.0),
    "propellant-above-mass": state(mass_kg=1000.0, propellant_kg=1000.5),
    "negative-time": state(t_s=-0.1),
    "time-past-tf-plus-dt": state(t_s=LAST_STAMP_S + 1e-6),
}


@pytest.mark.parametrize("bad", list(OUTSIDE.values()), ids=list(OUTSIDE))
def test_a_state_outside_the_envelope_is_rejected(bad: VehicleState) -> None:
    gate = StateGate(ANNOUNCEMENT)
    assert gate.check(bad) == "envelope"
    assert gate.last_time_s is None


EDGES = {
    "position-at-limit": state(r=(-MAX_POSITION_M, MAX_POSITION_M)),
    "speed-at-limit": state(v=(MAX_SPEED_M_S, -MAX_SPEED_M_S)),
    "mass-at-1.5-wet": state(mass_kg=1.5 * WET_KG),
    "no-propellant-left": state(propellant_kg=0.0),
    "all-propellant": state(mass_kg=1000.0, propellant_kg=1000.0),
    "time-zero": state(t_s=0.0),
    "time-at-tf-plus-dt": state(t_s=LAST_STAMP_S),
}


@pytest.mark.parametrize("edge", list(EDGES.values()), ids=list(EDGES))
def test_the_envelope_s_edges_are_inside_it(edge: VehicleState) -> None:
    assert StateGate(ANNOUNCEMENT).check(edge) is None


def test_the_envelope_scales_with_the_announced_vehicle() -> None:
    heavy = replace(ANNOUNCEMENT, wet_mass_kg=2 * WET_KG, tf_s=100.0)
    late_and_heavy = state(t_s=80.0, mass_kg=2.5 * WET_KG)
    assert StateGate(ANNOUNCEMENT).check(late_and_heavy) == "envelope"
    assert StateGate(heavy).check(late_and_heavy) is None


def test_a_repeated_stamp_is_a_duplicate_and_an_older_one_out_of_order() -> None:
    gate = StateGate(ANNOUNCEMENT)
    assert gate.check(state(2.0)) is None
    assert gate.check(state(2.0)) == "duplicate"
    assert gate.check(state(2.0, r=(5.0, 1400.0))) == "duplicate"  # the stamp decides
    assert gate.check(state(1.9)) == "out_of_order"
    assert gate.check(state(0.0)) == "out_of_order"  # stale by far: the same reason
    assert gate.last_time_s == 2.0
    assert gate.check(state(2.1)) is None
    assert gate.last_time_s == 2.1


def test_a_rejected_state_does_not_move_the_stamp() -> None:
    gate = StateGate(ANNOUNCEMENT)
    assert gate.check(state(1.0)) is None
    assert gate.check(state(3.0, mass_kg=math.nan)) == "non_finite"
    assert gate.check(state(4.0, r=(2 * MAX_POSITION_M, 0.0))) == "envelope"
    assert gate.last_time_s == 1.0
    assert gate.check(state(2.0)) is None  # judged against 1.0, not the rejected 3.0 or 4.0


def test_non_finite_goes_before_envelope_before_order() -> None:
    gate = StateGate(ANNOUNCEMENT)
    assert gate.check(state(2.0)) is None
    both = state(1.0, r=(2 * MAX_POSITION_M, 1500.0), v=(math.nan, 0.0))
    assert gate.check(both) == "non_finite"
    assert gate.check(state(1.0, r=(2 * MAX_POSITION_M, 1500.0))) == "envelope"
    assert gate.check(state(2.0, mass_kg=-1.0)) == "envelope"  # not "duplicate"
    assert gate.check(state(math.nan)) == "non_finite"  # a NaN stamp is not "out of order"
