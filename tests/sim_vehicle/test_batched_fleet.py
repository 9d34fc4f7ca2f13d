"""A fleet flies each turn's due samples as one batch (sim_vehicle.lander.step_many), exactly
as each vehicle alone would."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import sim_vehicle.fleet as fleet_module
from protocol.codec import Codec
from protocol.link import MavlinkLink, Received
from protocol.messages import Command, CommandRequest, Setpoint, SetpointKind
from protocol.transport import MemoryBus
from service.config import ServiceConfig
from sim_vehicle.closed_loop import ic_rng
from sim_vehicle.fleet import fly_fleet
from sim_vehicle.lander import Lander, step_many
from sim_vehicle.runtime import VehicleConfig, VehicleRuntime
from sim_vehicle.scenario import Mission, Vehicle, load_scenario
from sim_vehicle.telemetry import report
from tests.sim_vehicle.guidance_bus import served_bus

SCENARIO = load_scenario()
CASE = SCENARIO.case(1)
DATA = Path(__file__).parent / "data" / "lockstep_descents_case1.npz"
RECORDED_ICS = (0, 10, 19)


def _landers(ics: range, mission_of: dict[int, Mission], vehicle_of: dict[int, Vehicle]) -> list:
    out = []
    for ic in ics:
        out.append(
            Lander(
                vehicle_of.get(ic, SCENARIO.vehicle),
                mission_of.get(ic, SCENARIO.mission),
                SCENARIO.disturbance,
                CASE.initial_states[ic],
                ic_rng(0, 1, ic),
            )
        )
    return out


def _same(a: Lander, b: Lander) -> None:
    ta, tb = a.trajectory(), b.trajectory()
    for key in ("t_s", "r_m", "v_m_s", "mass_kg", "force_n"):
        np.testing.assert_array_equal(getattr(ta, key), getattr(tb, key), err_msg=key)
    ra, rb = a.report(), b.report()
    assert ra.time_ms == rb.time_ms
    np.testing.assert_array_equal(ra.r_m, rb.r_m)
    np.testing.assert_array_equal(ra.v_m_s, rb.v_m_s)
    assert (ra.mass_kg, ra.propellant_kg) == (rb.mass_kg, rb.propellant_kg)


@pytest.mark.timeout(60)
def test_step_many_is_each_landers_own_step_bit_for_bit() -> None:
    """Held thrusts and per-sub-step rows (a realtime sample) in one call, landers at
    different samples and on two missions (another sub-step count), some out of propellant:
    every lander's history and report are what its own ``step`` gives."""
    other = replace(SCENARIO.mission, substeps=4)
    mission_of = {3: other, 7: other}
    low = replace(
        SCENARIO.vehicle, propellant_kg=20.0, wet_mass_kg=SCENARIO.vehicle.dry_mass_kg + 20
    )
    vehicle_of = {5: low, 7: low}
    batched = _landers(range(12), mission_of, vehicle_of)
    alone = _landers(range(12), mission_of, vehicle_of)
    rng = np.random.default_rng(5)
    for k in range(300):
        forces = []
        for i, lander in enumerate(batched):
            n = lander.mission.substeps
            if (i + k) % 3 == 0:
                forces.append(rng.uniform(-2e6, 3.5e6, (n, 2)))
            else:
                forces.append(rng.uniform(-2e6, 3.5e6, 2))
        flying = [i for i in range(12) if (i * 7 + k) % 5 and not batched[i].done]
        step_many([batched[i] for i in flying], [forces[i] for i in flying])
        for i in flying:
            alone[i].step(forces[i])
    for a, b in zip(batched, alone, strict=True):
        assert a.step_index == b.step_index
        _same(a, b)
        want = report(b.state, b.vehicle.dry_mass_kg)
        np.testing.assert_array_equal(a.report().r_m, want.r_m)
        assert a.report().propellant_kg == want.propellant_kg
    assert alone[5].state.mass_kg == alone[7].state.mass_kg == low.dry_mass_kg  # burnt out


@pytest.fixture
def bus() -> Iterator[MemoryBus]:
    """A memory bus with the guidance server (default law) serving on its own thread."""
    with served_bus(ServiceConfig()) as served:
        yield served


def _runtime(bus: MemoryBus, ic: int, **config: object) -> VehicleRuntime:
    name = f"lander-c1-{ic:02d}"
    return VehicleRuntime(
        VehicleConfig(name=name, system_id=ic + 1, case_id=1, ic_index=ic, **config),  # type: ignore[arg-type]
        SCENARIO,
        CASE.initial_states[ic],
        MavlinkLink(bus.endpoint(name), Codec(ic + 1, 1)),
        ic_rng(0, 1, ic),
    )


@pytest.mark.timeout(120)
def test_a_lockstep_fleet_flies_in_batches_and_replays_the_recorded_descents(
    bus: MemoryBus, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Case 1 ICs 0, 10 and 19 with 9 others, one fleet: samples are flown several vehicles
    at a time, and the three recorded descents (``data/``, each flown alone in a fleet of one,
    so never batched, with the default law; re-recorded when the laws' gains became derived
    from the announcement) come out bit for bit."""
    sizes: list[int] = []

    def counting(landers: list[Lander], forces: list[np.ndarray]) -> None:
        sizes.append(len(landers))
        step_many(landers, forces)

    monkeypatch.setattr(fleet_module, "step_many", counting)
    ics = (0, 1, 2, 4, 6, 8, 10, 12, 14, 16, 18, 19)
    fleet = [_runtime(bus, ic) for ic in ics]
    fly_fleet(fleet, threading.Event())
    assert sum(sizes) == 500 * len(ics)
    assert max(sizes) > 1
    recorded = np.load(DATA)
    for ic, rt in zip(ics, fleet, strict=True):
        summary = rt.summary()
        assert summary.error is None
        assert summary.failsafe_samples == {"guided": 500}
        if ic in RECORDED_ICS:
            tr = rt.lander.trajectory()
            for key in ("t_s", "r_m", "v_m_s", "mass_kg", "force_n"):
                np.testing.assert_array_equal(getattr(tr, key), recorded[f"ic{ic:02d}_{key}"])


@pytest.mark.timeout(30)
def test_a_deferred_sample_is_flown_once_whatever_arrives_meanwhile() -> None:
    """While its sample waits in the batch, a vehicle takes in messages (the same setpoint
    again, an abort) and timers but flies nothing; the batch then flies it once, and the abort
    ends the run after it."""
    rt = _runtime(MemoryBus(), 0, mode="lockstep")
    batch: list[VehicleRuntime] = []
    rt.defer_steps(batch)
    rt.start()
    rt.on_message(_from_service(CommandRequest(Command.MISSION_START, 1)))
    assert rt.descent_time_s == 0.0
    assert not batch
    answer = Setpoint(0.0, np.array([1e5, 2e6]), SetpointKind.FORCE)
    rt.on_message(_from_service(answer))
    assert batch == [rt]
    assert rt.pending_force is not None
    rt.on_message(_from_service(answer))
    rt.on_message(_from_service(CommandRequest(Command.ABORT, 1)))
    rt.on_timer()
    assert batch == [rt]
    assert rt.lander.step_index == 0
    assert not rt.finished
    assert fleet_module.fly_batch(batch) == [rt]
    assert not batch
    assert rt.pending_force is None
    assert rt.lander.step_index == 1
    assert rt.finished
    np.testing.assert_array_equal(rt.lander.trajectory().force_n[0], np.float32([1e5, 2e6]))
    assert rt.summary().counters == {"setpoint_stale_or_duplicate": 1}
    assert any("aborted" in e["event"] for e in rt.events)


def _from_service(message: object) -> Received:
    return Received("service", 250, 191, message)  # type: ignore[arg-type]


@pytest.mark.timeout(60)
def test_a_realtime_fleet_started_together_flies_its_due_samples_together(
    bus: MemoryBus, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Realtime vehicles on one sample clock (no phase spread): the samples that fall due in
    the same turn are flown as one batch; stopped after 3 sim seconds."""
    sizes: list[int] = []

    def counting(landers: list[Lander], forces: list[np.ndarray]) -> None:
        sizes.append(len(landers))
        step_many(landers, forces)

    monkeypatch.setattr(fleet_module, "step_many", counting)
    fleet = [_runtime(bus, ic, mode="realtime", speed=2.0) for ic in (0, 5, 10, 15)]
    stop = threading.Event()

    def stop_at_3_s() -> None:
        while not stop.is_set():
            if all((rt.descent_time_s or 0.0) >= 3.0 for rt in fleet):
                stop.set()
            stop.wait(0.01)

    watcher = threading.Thread(target=stop_at_3_s)
    watcher.start()
    try:
        fly_fleet(fleet, stop)
    finally:
        stop.set()
        watcher.join()
    assert all(rt.lander.step_index >= 30 for rt in fleet)
    assert max(sizes) > 1
    assert sum(sizes) == sum(rt.lander.step_index for rt in fleet)
    for rt in fleet:
        assert rt.error is None
        assert rt.summary().failsafe_samples.get("guided", 0) > 0
