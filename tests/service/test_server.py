"""The guidance server over the in-memory transport: discovery, mission start, setpoints and
the rejection of bad input, counted by reason, with no setpoint from a rejected state."""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from typing import Any

import numpy as np
import pytest

from protocol.codec import Codec, wire_float32, wire_state
from protocol.errors import TransportTimeout
from protocol.link import MavlinkLink
from protocol.messages import (
    Command,
    CommandAck,
    CommandRequest,
    CommandResult,
    Heartbeat,
    Setpoint,
    StatusText,
    VehicleState,
)
from protocol.transport import MemoryBus
from service.announcement import problem_of
from service.config import LawRule, ServiceConfig
from service.guidance import make_law
from service.guidance.problem import Observation
from service.server import GuidanceServer
from sim_vehicle.announcement import announcement_of
from sim_vehicle.scenario import load_scenario

SCENARIO = load_scenario()
ANNOUNCEMENT = announcement_of(SCENARIO.vehicle, SCENARIO.mission)


class Rig:
    """A server and one vehicle endpoint on a memory bus; ``pump`` handles what is queued."""

    def __init__(self, vehicle: str = "lander-1", system_id: int = 1, law: str = "zemzev") -> None:
        bus = MemoryBus()
        self.server = GuidanceServer(
            ServiceConfig(default_law=law),
            MavlinkLink(bus.endpoint(bus.SERVICE), Codec(250, 191)),
        )
        self.vehicle_transport = bus.endpoint(vehicle)
        self.vehicle = MavlinkLink(self.vehicle_transport, Codec(system_id, 1))
        self.vehicle_name = vehicle

    def pump(self) -> None:
        while True:
            try:
                self.server.handle(self.server.link.recv(0.0))
            except TransportTimeout:
                return

    def inbox(self) -> list[object]:
        return drain(self.vehicle)

    def send(self, message: object) -> None:
        self.vehicle.send(message)  # type: ignore[arg-type]
        self.pump()

    def rejections(self) -> dict[str, int]:
        return dict(self.server.peers[self.vehicle_name].rejections)


def state(t_s: float, rx: float = 0.0, rz: float = 1500.0) -> VehicleState:
    return VehicleState(t_s, np.array([rx, rz]), np.array([100.0, -75.0]), 56000.0, 16000.0)


@pytest.fixture
def started() -> Rig:
    rig = Rig()
    rig.send(ANNOUNCEMENT)
    (start,) = [m for m in rig.inbox() if isinstance(m, CommandRequest)]
    assert start.command is Command.MISSION_START
    assert start.target_system == 1
    rig.send(CommandAck(Command.MISSION_START, CommandResult.ACCEPTED))
    return rig


def setpoints(messages: list[object]) -> list[Setpoint]:
    return [m for m in messages if isinstance(m, Setpoint)]


@pytest.mark.timeout(30)
def test_each_state_gets_a_setpoint_echoing_its_stamp(started: Rig) -> None:
    for k in range(3):
        started.send(state(0.1 * k))
    got = setpoints(started.inbox())
    assert [sp.time_s for sp in got] == [0.0, 0.1, 0.2]
    fmax = np.array([SCENARIO.vehicle.fx_max_n, SCENARIO.vehicle.fz_max_n])
    assert all(np.all(np.abs(sp.value) <= fmax) for sp in got)


@pytest.mark.timeout(30)
def test_duplicate_and_out_of_order_states_are_rejected_without_setpoints(started: Rig) -> None:
    started.send(state(0.2))
    started.inbox()
    started.send(state(0.2))  # duplicate
    started.send(state(0.1))  # out of order
    messages = started.inbox()
    assert setpoints(messages) == []
    assert started.rejections() == {"duplicate": 1, "out_of_order": 1}
    assert any(isinstance(m, StatusText) and "rejected" in m.text for m in messages)


@pytest.mark.timeout(30)
def test_out_of_envelope_state_is_rejected(started: Rig) -> None:
    started.send(state(0.1, rx=5.0e6))
    assert setpoints(started.inbox()) == []
    assert started.rejections() == {"envelope": 1}


@pytest.mark.timeout(30)
def test_non_finite_and_garbage_frames_are_counted_and_dropped(started: Rig) -> None:
    codec = Codec(1, 1)
    nan_position = codec.encode_raw(
        "LOCAL_POSITION_NED", time_boot_ms=300, x=math.nan, y=0.0, z=-1500.0, vx=1.0, vy=0.0, vz=1.0
    )
    started.vehicle_transport.send(nan_position)
    started.vehicle_transport.send(b"\xfd\x01garbage")
    started.vehicle_transport.send(bytes(range(40)))
    started.pump()
    assert setpoints(started.inbox()) == []
    rejected = started.server.link.rejections
    assert rejected["non_finite"] == 1
    assert sum(rejected.values()) == 3
    started.send(state(0.4))  # and the vehicle is still served
    assert [sp.time_s for sp in setpoints(started.inbox())] == [0.4]


@pytest.mark.timeout(30)
def test_state_before_announcement_asks_for_it() -> None:
    rig = Rig()
    rig.send(state(0.0))
    requests = [m for m in rig.inbox() if isinstance(m, CommandRequest)]
    assert [r.command for r in requests] == [Command.REQUEST_ANNOUNCEMENT]
    assert rig.rejections() == {"no_announcement": 1}
    rig.send(ANNOUNCEMENT)  # the refused state is answered at once, then every next one
    rig.send(state(0.1))
    assert [sp.time_s for sp in setpoints(rig.inbox())] == [0.0, 0.1]


@pytest.mark.timeout(30)
def test_a_service_that_fell_behind_answers_the_freshest_state_only(started: Rig) -> None:
    for k in range(3):  # three states of one vehicle queued before the service looks
        started.vehicle.send(state(0.1 * k))
    started.vehicle.send(state(0.05, rx=5.0))  # arrival order does not matter: the newest wins
    batch = started.server.link.recv_many(0.0)
    assert len(batch) == 4
    started.server.tick(batch)
    assert started.server.peers[started.vehicle_name].superseded == 3
    (setpoint,) = [m for m in started.inbox() if isinstance(m, Setpoint)]
    assert setpoint.time_s == 0.2
    assert started.server.stats().superseded == 3


class ManualClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@pytest.mark.timeout(30)
def test_heartbeats_keep_one_period_each_and_are_spread_over_it() -> None:
    clock, bus = ManualClock(), MemoryBus()
    server = GuidanceServer(
        ServiceConfig(default_law="zemzev", heartbeat_s=1.0),
        MavlinkLink(bus.endpoint(bus.SERVICE), Codec(250, 191)),
        clock=clock,
    )
    n = 50
    vehicles = [MavlinkLink(bus.endpoint(f"v{i}"), Codec(1 + i, 1)) for i in range(n)]
    for v in vehicles:  # all discovered in one batch, as after a service restart
        v.send(ANNOUNCEMENT)
    server.tick(server.link.recv_many(0.0))

    def heartbeats(v: MavlinkLink) -> int:
        count = 0
        while True:
            try:
                count += isinstance(v.recv(0.0).message, Heartbeat)
            except TransportTimeout:
                return count

    sent_per_tick = []
    for _ in range(300):  # 3 s in 10 ms ticks
        server._heartbeat()
        sent_per_tick.append(sum(heartbeats(v) for v in vehicles))
        clock.now += 0.01
    assert sum(sent_per_tick[:100]) == n  # each vehicle's first within one period
    assert sum(sent_per_tick) == 3 * n  # then one per period each
    assert max(sent_per_tick) <= 2  # spread: 50 vehicles over 100 ticks


@pytest.mark.timeout(60)
def test_one_tick_answers_a_fleet_with_one_step_per_law_each_as_if_alone() -> None:
    """Ten vehicles on two laws (by config rule), their states taken in one tick: one
    ``step_many`` per law, and each setpoint equal to the law stepped on that vehicle alone."""
    bus = MemoryBus()
    config = ServiceConfig(default_law="zemzev", rules=(LawRule("odd-*", "critic-cone", {}),))
    server = GuidanceServer(config, MavlinkLink(bus.endpoint(bus.SERVICE), Codec(250, 191)))
    names = [f"{'odd' if i % 2 else 'even'}-{i}" for i in range(10)]
    links = {n: MavlinkLink(bus.endpoint(n), Codec(1 + i, 1)) for i, n in enumerate(names)}
    for link in links.values():
        link.send(ANNOUNCEMENT)
    server.tick(server.link.recv_many(0.0))
    calls: Counter[str] = Counter()
    for group in server._groups.values():
        step_many = group.law.step_many

        def counted(*args: Any, _many: Any = step_many, _name: str = group.law.name) -> Any:
            calls[_name] += 1
            return _many(*args)

        object.__setattr__(group.law, "step_many", counted)
    alone = {n: make_law("critic-cone" if n.startswith("odd") else "zemzev") for n in names}
    law_states: dict[str, Any] = {}
    problem = problem_of(ANNOUNCEMENT)
    for k in range(3):
        sent = {}
        for i, (name, link) in enumerate(links.items()):
            sent[name] = state(0.1 * k, rx=-1000.0 + 200.0 * i, rz=1500.0 - 10.0 * k)
            link.send(sent[name])
        server.tick(server.link.recv_many(0.0))
        for name, link in links.items():
            st = wire_state(sent[name])
            obs = Observation(st.time_s, st.r_m, st.v_m_s, st.mass_kg)
            if name not in law_states:
                law_states[name] = alone[name].reset(problem, obs)
            law_states[name], force, _ = alone[name].step(law_states[name], obs, problem)
            (setpoint,) = setpoints([m for m in drain(link) if isinstance(m, Setpoint)])
            assert setpoint.time_s == st.time_s
            np.testing.assert_array_equal(setpoint.value, wire_float32(force))
    assert calls == {"zemzev": 3, "critic-cone": 3}


def drain(link: MavlinkLink) -> list[object]:
    out: list[object] = []
    while True:
        try:
            out.append(link.recv(0.0).message)
        except TransportTimeout:
            return out


def test_a_second_vehicle_claiming_a_held_system_id_is_refused_until_the_first_goes_quiet() -> None:
    now = [0.0]
    bus = MemoryBus()
    server = GuidanceServer(
        ServiceConfig(default_law="zemzev"),
        MavlinkLink(bus.endpoint(bus.SERVICE), Codec(250, 191)),
        clock=lambda: now[0],
    )
    first, second = (MavlinkLink(bus.endpoint(n), Codec(7, 1)) for n in ("first", "second"))

    def send(link: MavlinkLink, message: object) -> None:
        link.send(message)  # type: ignore[arg-type]
        while batch := server.link.recv_many(0.0):
            server.tick(batch)

    send(first, ANNOUNCEMENT)
    send(second, ANNOUNCEMENT)
    assert server.peers["first"].session is not None
    assert server.peers["second"].session is None
    assert server.peers["second"].rejections == Counter({"system_id_in_use": 1})
    assert any(isinstance(m, StatusText) and "system_id_in_use" in m.text for m in drain(second))
    now[0] += 2.0  # the first is still heard within the lease: still refused
    send(first, Heartbeat(is_guidance=False, active=False))
    send(second, ANNOUNCEMENT)
    assert server.peers["second"].session is None
    now[0] += 3.5  # the first silent for longer than the lease: the id passes on
    send(second, ANNOUNCEMENT)
    assert server.peers["second"].session is not None


@pytest.mark.timeout(30)
def test_a_law_in_its_degraded_mode_is_reported_once_and_still_answers() -> None:
    """15 s to go from 1.5 km: no braking gate at any thrust the paper's vehicle has, so the
    critic aims at the target and says so, once per session; every state is still answered."""
    rig = Rig(law="critic-cone")
    rig.send(dataclasses.replace(ANNOUNCEMENT, tf_s=15.0))
    rig.send(CommandAck(Command.MISSION_START, CommandResult.ACCEPTED))
    rig.inbox()
    rig.send(state(0.0))
    first = rig.inbox()
    rig.send(state(0.1))
    second = rig.inbox()
    degraded = [m for m in first if isinstance(m, StatusText) and "degraded" in m.text]
    assert len(degraded) == 1
    assert not [m for m in second if isinstance(m, StatusText) and "degraded" in m.text]
    assert [sp.time_s for sp in setpoints(first + second)] == [0.0, 0.1]


@pytest.mark.timeout(30)
def test_a_law_with_a_gate_reports_no_degraded_mode() -> None:
    rig = Rig(law="critic-cone")
    rig.send(ANNOUNCEMENT)
    rig.send(CommandAck(Command.MISSION_START, CommandResult.ACCEPTED))
    rig.inbox()
    rig.send(state(0.0))
    messages = rig.inbox()
    assert not [m for m in messages if isinstance(m, StatusText) and "degraded" in m.text]
    assert len(setpoints(messages)) == 1
