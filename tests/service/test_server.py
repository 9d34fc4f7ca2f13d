"""The guidance server over the in-memory transport: discovery, mission start, setpoints and
the rejection of bad input, counted by reason, with no setpoint from a rejected state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.codec import Codec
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
from service.config import ServiceConfig
from service.server import GuidanceServer
from sim_vehicle.announcement import announcement_of
from sim_vehicle.scenario import load_scenario

SCENARIO = load_scenario()
ANNOUNCEMENT = announcement_of(SCENARIO.vehicle, SCENARIO.mission)


class Rig:
    """A server and one vehicle endpoint on a memory bus; ``pump`` handles what is queued."""

    def __init__(self, vehicle: str = "lander-1", system_id: int = 1) -> None:
        bus = MemoryBus()
        self.server = GuidanceServer(
            ServiceConfig(default_law="zemzev"),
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
        out = []
        while True:
            try:
                out.append(self.vehicle.recv(0.0).message)
            except TransportTimeout:
                return out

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
    rig.send(ANNOUNCEMENT)
    rig.send(state(0.1))
    assert [sp.time_s for sp in setpoints(rig.inbox())] == [0.1]  # guiding on the next sample


@pytest.mark.timeout(30)
def test_a_service_that_fell_behind_answers_the_freshest_state_only(started: Rig) -> None:
    for k in range(3):  # three states of one vehicle queued before the service looks
        started.vehicle.send(state(0.1 * k))
    started.vehicle.send(state(0.05, rx=5.0))  # arrival order does not matter: the newest wins
    batch = started.server._receive_batch(0.0)
    assert len(batch) == 4
    kept = started.server._superseding(batch)
    assert [rx.message.time_s for rx in kept] == [0.2]  # type: ignore[union-attr]
    assert started.server.peers[started.vehicle_name].superseded == 3
    for rx in kept:
        started.server.handle(rx)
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
    for rx in server._receive_batch(0.0):
        server.handle(rx)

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
