"""Every transport carries MAVLink frames both ways, names its peers, and closes cleanly."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from protocol import keys
from protocol.codec import Assembler, Codec
from protocol.errors import TransportClosed, TransportTimeout
from protocol.messages import Setpoint, VehicleState
from protocol.transport import BoundedInbox, Datagram, MemoryBus, Transport
from protocol.udp_transport import UdpServiceTransport, UdpVehicleTransport, parse_peer
from protocol.zenoh_transport import (
    SERVICE_PEER,
    ZenohConfig,
    ZenohFleetInbox,
    ZenohServiceTransport,
    ZenohVehicleTransport,
    open_session,
)
from tests.protocol.conftest import free_tcp_port

pytestmark = pytest.mark.timeout(30)

TIMEOUT_S = 5.0
STATE = VehicleState(0.1, np.array([-10.0, 1500.0]), np.array([1.0, -40.0]), 1800.0, 300.0)
SETPOINT = Setpoint(0.1, np.array([-200.0, 9000.0]))


def exchange(vehicle: Transport, service: Transport, expected_peer: str | None) -> str:
    """State up, setpoint down, through real codecs. Returns the vehicle's name as seen."""
    vehicle_codec, guidance_codec = Codec(1, 1), Codec(245, 190)
    for frame in vehicle_codec.encode(STATE):
        vehicle.send(frame)
    assembler, state, peer = Assembler(), None, None
    while state is None:
        datagram = service.recv(TIMEOUT_S)
        peer = datagram.peer
        state = assembler.feed(guidance_codec.decode(datagram.payload))
    assert isinstance(state, VehicleState)
    assert np.array_equal(state.r_m, STATE.r_m)
    assert peer is not None
    if expected_peer is not None:
        assert peer == expected_peer
    service.send(guidance_codec.encode(SETPOINT, target_system=1)[0], peer)
    reply = vehicle.recv(TIMEOUT_S)
    setpoint = vehicle_codec.decode(reply.payload).message
    assert isinstance(setpoint, Setpoint)
    assert np.array_equal(setpoint.value, SETPOINT.value)
    with pytest.raises(TransportTimeout):
        vehicle.recv(0.01)
    return peer


def test_memory_transport() -> None:
    bus = MemoryBus()
    with bus.endpoint(MemoryBus.SERVICE) as service, bus.endpoint("lander1") as vehicle:
        assert exchange(vehicle, service, "lander1") == "lander1"
    with pytest.raises(TransportClosed):
        vehicle.recv(0.0)


def test_udp_transport() -> None:
    with UdpServiceTransport(("127.0.0.1", 0)) as service:
        with UdpVehicleTransport(("127.0.0.1", 0), service.local_address) as vehicle:
            host, port = vehicle.local_address
            assert exchange(vehicle, service, f"{host}:{port}") == f"127.0.0.1:{port}"
            assert parse_peer(f"{host}:{port}") == (host, port)
            with pytest.raises(TransportTimeout):
                service.recv(0.0)
        with pytest.raises(TransportClosed):
            vehicle.send(b"x")
    with pytest.raises(TransportClosed):
        service.recv(0.01)


@pytest.fixture
def port() -> int:
    return free_tcp_port()


def test_zenoh_peer_to_peer(port: int) -> None:
    with ZenohServiceTransport(ZenohConfig.embedded_service(port)) as service:
        with (
            ZenohVehicleTransport(ZenohConfig.embedded_vehicle(port), "lander1") as one,
            ZenohVehicleTransport(ZenohConfig.embedded_vehicle(port), "lander2") as two,
        ):
            for vehicle in (one, two):
                vehicle.wait_matched(TIMEOUT_S)
            service.wait_matched(TIMEOUT_S, "lander1")
            service.wait_matched(TIMEOUT_S, "lander2")
            assert exchange(one, service, "lander1") == "lander1"
            assert exchange(two, service, "lander2") == "lander2"
            service.send(b"only for one", "lander1")
            assert one.recv(TIMEOUT_S).peer == SERVICE_PEER
            with pytest.raises(TransportTimeout):
                two.recv(0.05)
        assert one.session.is_closed()
        assert two.session.is_closed()
    assert service.session.is_closed()
    with pytest.raises(TransportClosed):
        service.send(b"x", "lander1")


def test_one_fleet_inbox_feeds_every_vehicle_of_a_process(port: int) -> None:
    """Vehicles made with ``subscribe=False`` hear nothing until the process's one subscriber
    is pumped; then each gets its own frames, and frames for vehicles not registered there are
    counted as foreign."""
    with (
        ZenohServiceTransport(ZenohConfig.embedded_service(port)) as service,
        open_session(ZenohConfig.embedded_vehicle(port)) as session,
        ZenohFleetInbox(session) as inbox,
        ZenohVehicleTransport(None, "lander1", session=session, subscribe=False) as one,
        ZenohVehicleTransport(None, "lander2", session=session, subscribe=False) as two,
    ):
        inbox.register(one)
        inbox.register(two)
        for name in ("lander1", "lander2", "lander3"):
            service.wait_matched(TIMEOUT_S, name)  # the inbox's pdg/*/mavlink/in matches all
        for name in ("lander1", "lander2", "lander3"):
            service.send(f"for {name}".encode(), name)
        handed, deadline = 0, time.monotonic() + TIMEOUT_S
        while handed + inbox.foreign < 3 and time.monotonic() < deadline:
            inbox.wait(deadline - time.monotonic())  # no polling: woken by the next arrival
            handed += inbox.pump()
        assert (handed, inbox.foreign) == (2, 1)
        for vehicle, payload in ((one, b"for lander1"), (two, b"for lander2")):
            datagram = vehicle.recv(0.0)
            assert (datagram.peer, datagram.payload) == (SERVICE_PEER, payload)
            with pytest.raises(TransportTimeout):
                vehicle.recv(0.0)


@pytest.fixture
def router(port: int) -> Iterator[str]:
    """A router-mode session standing in for zenohd."""
    endpoint = f"tcp/127.0.0.1:{port}"
    session = open_session(ZenohConfig(mode="router", listen=(endpoint,)))
    try:
        yield endpoint
    finally:
        session.close()


def test_zenoh_clients_through_a_router(router: str) -> None:
    with (
        ZenohServiceTransport(ZenohConfig.client(router)) as service,
        ZenohVehicleTransport(ZenohConfig.client(router), "lander7") as vehicle,
    ):
        vehicle.wait_matched(TIMEOUT_S)
        service.wait_matched(TIMEOUT_S, "lander7")
        assert exchange(vehicle, service, "lander7") == "lander7"


def test_zenoh_endpoints_can_share_a_session(port: int) -> None:
    config = ZenohConfig(mode="peer", listen=(f"tcp/127.0.0.1:{port}",))
    with open_session(config) as session:
        with (
            ZenohServiceTransport(None, keys.ALL_VEHICLES_OUT, session=session) as service,
            ZenohVehicleTransport(None, "lander3", session=session) as vehicle,
        ):
            vehicle.wait_matched(TIMEOUT_S)
            assert exchange(vehicle, service, "lander3") == "lander3"
        assert not session.is_closed()  # not theirs to close
        assert isinstance(session, zenoh.Session)


def test_zenoh_config_from_file(tmp_path: Path, port: int) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(
        "{ mode: 'peer', listen: { endpoints: ['tcp/127.0.0.1:" + str(port) + "'] },"
        " scouting: { multicast: { enabled: false } } }"
    )
    with (
        ZenohServiceTransport(ZenohConfig.from_file(path)) as service,
        ZenohVehicleTransport(ZenohConfig.embedded_vehicle(port), "lander4") as vehicle,
    ):
        vehicle.wait_matched(TIMEOUT_S)
        assert exchange(vehicle, service, "lander4") == "lander4"


def test_zenoh_config_is_validated() -> None:
    with pytest.raises(ValueError, match="mode"):
        ZenohConfig(mode="broker")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="listen"):
        ZenohConfig(listen="tcp/127.0.0.1:1")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="exactly one"):
        ZenohVehicleTransport(None, "lander1")


# --- batches, wake-ups, matching, closing -----------------------------------------------------


def test_bounded_inbox_drops_the_oldest_and_takes_in_batches() -> None:
    inbox = BoundedInbox(capacity=3)
    for i in range(5):
        inbox.put(Datagram("p", bytes([i])))
    assert inbox.dropped == 2
    assert [d.payload for d in inbox.get_many(0.0, 2)] == [b"\x02", b"\x03"]
    assert [d.payload for d in inbox.get_many(0.0, 10)] == [b"\x04"]
    assert inbox.get_many(0.01, 10) == []
    with pytest.raises(TransportTimeout):
        inbox.get(0.0)


def test_bounded_inbox_wakes_a_waiting_reader() -> None:
    inbox = BoundedInbox()
    got: list[list[Datagram]] = []
    reader = threading.Thread(target=lambda: got.append(inbox.get_many(TIMEOUT_S, 10)))
    reader.start()
    inbox.put(Datagram("p", b"x"))
    reader.join(TIMEOUT_S)
    assert [[d.payload for d in batch] for batch in got] == [[b"x"]]


def test_memory_and_udp_recv_many() -> None:
    bus = MemoryBus()
    with bus.endpoint(MemoryBus.SERVICE) as service, bus.endpoint("lander1") as vehicle:
        for i in range(4):
            vehicle.send(bytes([i]))
        assert [d.payload for d in service.recv_many(TIMEOUT_S, 3)] == [b"\x00", b"\x01", b"\x02"]
        assert [d.peer for d in service.recv_many(0.0, 3)] == ["lander1"]
        assert service.recv_many(0.01, 3) == []
    with (
        UdpServiceTransport(("127.0.0.1", 0)) as udp,
        UdpVehicleTransport(("127.0.0.1", 0), udp.local_address) as sender,
    ):
        for i in range(5):
            sender.send(bytes([i]))
        taken: list[Datagram] = []
        while len(taken) < 5:
            batch = udp.recv_many(TIMEOUT_S, 3)
            assert 1 <= len(batch) <= 3
            taken += batch
        assert [d.payload for d in taken] == [bytes([i]) for i in range(5)]
        assert udp.recv_many(0.01, 3) == []
    with pytest.raises(TransportClosed):
        udp.recv_many(0.0, 1)


def test_zenoh_recv_many_keeps_the_order_across_wake_ups(port: int) -> None:
    """Bursts with pauses between them: the reader is armed in each pause and hands over the
    first sample of the next burst; every payload comes once, in the order sent."""
    with (
        ZenohServiceTransport(ZenohConfig.embedded_service(port)) as service,
        ZenohVehicleTransport(ZenohConfig.embedded_vehicle(port), "lander1") as vehicle,
    ):
        vehicle.wait_matched(TIMEOUT_S)
        sent = [i.to_bytes(4, "big") for i in range(300)]
        got: list[bytes] = []
        for burst in range(0, 300, 50):
            for payload in sent[burst : burst + 50]:
                vehicle.send(payload)
            while len(got) < burst + 50:
                batch = service.recv_many(TIMEOUT_S, 7)
                assert batch, "timed out"
                assert all(d.peer == "lander1" for d in batch)
                got += [d.payload for d in batch]
            assert service.recv_many(0.01, 7) == []  # empty: the reader is armed again
        assert got == sent


def test_zenoh_recv_and_recv_many_take_turns(port: int) -> None:
    with (
        ZenohServiceTransport(ZenohConfig.embedded_service(port)) as service,
        ZenohVehicleTransport(ZenohConfig.embedded_vehicle(port), "lander2") as vehicle,
    ):
        vehicle.wait_matched(TIMEOUT_S)
        for i in range(6):
            vehicle.send(bytes([i]))
        got = [service.recv(TIMEOUT_S).payload]
        while len(got) < 6:
            got += [d.payload for d in service.recv_many(TIMEOUT_S, 2)]
        assert got == [bytes([i]) for i in range(6)]
        with pytest.raises(TransportTimeout):
            service.recv(0.0)
        service.send(b"a", "lander2")
        service.send(b"b", "lander2")
        answers: list[bytes] = []
        while len(answers) < 2:
            answers += [d.payload for d in vehicle.recv_many(TIMEOUT_S, 10)]
        assert answers == [b"a", b"b"]


def test_zenoh_service_wakes_a_waiting_recv_many(port: int) -> None:
    with (
        ZenohServiceTransport(ZenohConfig.embedded_service(port)) as service,
        ZenohVehicleTransport(ZenohConfig.embedded_vehicle(port), "lander3") as vehicle,
    ):
        vehicle.wait_matched(TIMEOUT_S)
        assert service.recv_many(0.0, 1) == []  # arms the reader
        got: list[list[Datagram]] = []
        waiting = threading.Thread(target=lambda: got.append(service.recv_many(TIMEOUT_S, 5)))
        waiting.start()
        vehicle.send(b"wake")
        waiting.join(TIMEOUT_S + 1.0)
        assert [[d.payload for d in batch] for batch in got] == [[b"wake"]]


def test_closing_the_service_ends_a_waiting_recv(port: int) -> None:
    service = ZenohServiceTransport(ZenohConfig.embedded_service(port))
    outcome: list[str] = []

    def wait() -> None:
        try:
            service.recv_many(TIMEOUT_S, 5)
            outcome.append("returned")
        except TransportClosed:
            outcome.append("closed")

    waiting = threading.Thread(target=wait)
    waiting.start()
    time.sleep(0.05)  # let it wait (either way the outcome below holds)
    service.close()
    waiting.join(TIMEOUT_S)
    assert not waiting.is_alive()
    assert outcome in (["closed"], ["returned"])
    with pytest.raises(TransportClosed):
        service.recv_many(0.0, 1)


def test_an_endpoint_on_a_session_closed_under_it_reports_closed(port: int) -> None:
    session = open_session(ZenohConfig(mode="peer", listen=(f"tcp/127.0.0.1:{port}",)))
    service = ZenohServiceTransport(None, session=session)
    try:
        assert service.recv_many(0.0, 1) == []
        session.close()
        service._reader._thread.join(TIMEOUT_S)  # its helper sees the channel close
        with pytest.raises(TransportClosed):
            service.recv_many(0.05, 1)
    finally:
        service.close()
        session.close()


def test_wait_matched_waits_for_the_other_side(port: int) -> None:
    with ZenohServiceTransport(ZenohConfig.embedded_service(port)) as service:
        with pytest.raises(TransportTimeout):
            service.wait_matched(0.2, "lander5")  # no such vehicle yet
        with ZenohVehicleTransport(ZenohConfig.embedded_vehicle(port), "lander5") as vehicle:
            vehicle.wait_matched(TIMEOUT_S)
            service.wait_matched(TIMEOUT_S, "lander5")
            with pytest.raises(TransportTimeout):
                service.wait_matched(0.2, "lander6")
    with (
        open_session(ZenohConfig(mode="peer", listen=(f"tcp/127.0.0.1:{port}",))) as session,
        ZenohVehicleTransport(None, "lander7", session=session, subscribe=False) as alone,
        pytest.raises(TransportTimeout),
    ):
        alone.wait_matched(0.2)  # nobody hears pdg/lander7/mavlink/out


def test_fleet_inbox_notifies_and_waits_instead_of_polling(port: int) -> None:
    with (
        ZenohServiceTransport(ZenohConfig.embedded_service(port)) as service,
        open_session(ZenohConfig.embedded_vehicle(port)) as session,
        ZenohFleetInbox(session) as inbox,
        ZenohVehicleTransport(None, "lander1", session=session, subscribe=False) as one,
    ):
        inbox.register(one)
        woken = threading.Event()
        inbox.set_notify(woken.set)
        service.wait_matched(TIMEOUT_S, "lander1")
        assert inbox.pump() == 0  # nothing yet: the next arrival notifies
        assert not inbox.wait(0.01)
        service.send(b"first", "lander1")
        assert woken.wait(TIMEOUT_S)
        assert inbox.wait(0.0)
        assert inbox.pump() == 1
        assert one.recv(0.0).payload == b"first"
        woken.clear()
        service.send(b"second", "lander1")
        assert inbox.wait(TIMEOUT_S)
        assert woken.wait(TIMEOUT_S)
        assert [(n, p) for n, p in inbox.drain()] == [("lander1", b"second")]
        inbox.set_notify(None)
