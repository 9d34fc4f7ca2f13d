"""Every transport carries MAVLink frames both ways, names its peers, and closes cleanly."""

from __future__ import annotations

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
from protocol.transport import MemoryBus, Transport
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
            handed += inbox.pump()
            time.sleep(0.001)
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
