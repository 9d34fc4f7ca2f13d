"""One thread flies many vehicles (sim_vehicle.fleet) against the real server, in memory."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import pytest

from protocol.codec import Codec
from protocol.link import MavlinkLink
from protocol.transport import MemoryBus
from service.config import ServiceConfig
from sim_vehicle.closed_loop import ic_rng
from sim_vehicle.fleet import can_fly_together, fly_fleet
from sim_vehicle.runtime import VehicleConfig, VehicleRuntime
from sim_vehicle.scenario import load_scenario
from sim_vehicle.simulate import SimulateConfig, run_cases
from tests.sim_vehicle.guidance_bus import served_bus

SCENARIO = load_scenario()


@pytest.fixture
def bus() -> Iterator[MemoryBus]:
    """A memory bus with the guidance server (zemzev) serving on its own thread."""
    with served_bus(ServiceConfig(default_law="zemzev")) as served:
        yield served


def runtime(bus: MemoryBus, ic: int, **config: Any) -> VehicleRuntime:
    name = f"lander-c2-{ic:02d}"
    return VehicleRuntime(
        VehicleConfig(name=name, system_id=ic + 1, case_id=2, ic_index=ic, **config),
        SCENARIO,
        SCENARIO.case(2).initial_states[ic],
        MavlinkLink(bus.endpoint(name), Codec(ic + 1, 1)),
        ic_rng(0, 2, ic),
    )


@pytest.mark.timeout(120)
def test_a_lockstep_fleet_on_one_thread_flies_exactly_as_simulate(bus: MemoryBus) -> None:
    fleet = [runtime(bus, ic) for ic in range(4)]
    assert can_fly_together(fleet)
    fly_fleet(fleet, threading.Event())
    expected = run_cases(SimulateConfig(law="zemzev", cases=(2,)), SCENARIO)[0].records
    for rt, sim in zip(fleet, expected, strict=False):
        summary = rt.summary()
        assert summary.error is None
        assert summary.failsafe_samples == {"guided": 500}
        record = summary.as_dict()
        for key in ("miss_m", "fuel_kg", "touchdown_speed_m_s", "min_glide_slope_margin_m"):
            assert record[key] == sim[key], key


@pytest.mark.timeout(60)
def test_one_vehicle_failing_does_not_stop_the_others(bus: MemoryBus) -> None:
    lost = VehicleRuntime(  # nobody serves its key: it never gets MISSION_START
        VehicleConfig(name="stray", start_timeout_s=0.3),
        SCENARIO,
        SCENARIO.case(2).initial_states[0],
        MavlinkLink(MemoryBus().endpoint("stray"), Codec(9, 1)),
        ic_rng(0, 2, 0),
    )
    flying = runtime(bus, 1)
    fly_fleet([lost, flying], threading.Event())
    assert lost.error is not None
    assert lost.error.reason == "no_mission_start"
    assert "MISSION_START" in lost.error.message
    assert flying.error is None
    outcome = flying.summary().outcome
    assert outcome is not None
    assert outcome.precise


@pytest.mark.timeout(60)
def test_a_stop_request_ends_every_vehicle_of_the_fleet(bus: MemoryBus) -> None:
    """Stop is requested once every vehicle has flown 0.5 s of its descent (the sim clock, so
    that a loaded machine does not move the moment); each ends within a few samples of it."""
    fleet = [runtime(bus, ic, mode="realtime", speed=1.0) for ic in range(3)]
    stop, done = threading.Event(), threading.Event()
    stopped_at: list[int] = []

    def request_stop() -> None:
        while not done.is_set():
            if all(rt.finished or (rt.descent_time_s or 0.0) >= 0.5 for rt in fleet):
                stopped_at.extend(rt.lander.step_index for rt in fleet)
                stop.set()
                return
            done.wait(0.01)

    requester = threading.Thread(target=request_stop)
    requester.start()
    try:
        fly_fleet(fleet, stop)
    finally:
        done.set()
        requester.join()
    assert stop.is_set()
    for rt, at in zip(fleet, stopped_at, strict=True):
        assert rt.finished
        assert 5 <= at <= rt.lander.step_index < at + 50  # 500 samples had it not stopped
        assert any("stopped" in e["event"] for e in rt.events)
