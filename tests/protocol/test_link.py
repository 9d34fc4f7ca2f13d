"""MavlinkLink's batch calls: ``recv_many`` decodes and pairs exactly as ``recv`` does, over
any transport (those with ``recv_many`` and a wrapper without it); ``send_many`` sends what
``send`` would, mirrors every frame, and lets no bad message hold back the others."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.codec import Codec, wire_setpoint, wire_state
from protocol.errors import EncodeError, TransportTimeout
from protocol.faults import FaultyTransport
from protocol.link import MavlinkLink, Received
from protocol.messages import Heartbeat, Message, Setpoint, StatusText, VehicleState
from protocol.transport import Datagram, MemoryBus, MemoryTransport, recv_many

pytestmark = pytest.mark.timeout(30)

VEHICLE_IDS, SERVICE_IDS = (7, 1), (250, 191)


def state(k: int) -> VehicleState:
    return VehicleState(
        0.1 * k, np.array([-100.0 + k, 1500.0]), np.array([3.0, -40.0]), 1800.0, 300.0
    )


def setpoint(k: int) -> Setpoint:
    return Setpoint(0.1 * k, np.array([-500.0, 9000.0 + k]))


def pair() -> tuple[MavlinkLink, MavlinkLink, list[bytes], list[bytes]]:
    """A vehicle's link and the service's, each mirroring its frames into a list."""
    bus = MemoryBus()
    vehicle_frames: list[bytes] = []
    service_frames: list[bytes] = []
    vehicle = MavlinkLink(bus.endpoint("lander1"), Codec(*VEHICLE_IDS), vehicle_frames.append)
    service = MavlinkLink(
        bus.endpoint(MemoryBus.SERVICE), Codec(*SERVICE_IDS), service_frames.append
    )
    return vehicle, service, vehicle_frames, service_frames


def messages(batch: list[Received]) -> list[object]:
    return [rx.message for rx in batch]


def same(got: object, sent: object) -> bool:
    """``got`` is what ``sent`` arrives as (at wire resolution)."""
    if isinstance(sent, VehicleState):
        sent = wire_state(sent)
    elif isinstance(sent, Setpoint):
        sent = wire_setpoint(sent)
    if isinstance(sent, VehicleState | Setpoint):
        return type(got) is type(sent) and repr(got) == repr(sent)
    return got == sent


def test_recv_many_takes_everything_queued_after_one_wait() -> None:
    vehicle, service, _, _ = pair()
    sent: list[Message] = [state(1), Heartbeat(False, True), state(2), StatusText(6, "go")]
    for message in sent:
        vehicle.send(message)
    batch = service.recv_many(1.0)
    assert all(rx.peer == "lander1" and rx.system_id == VEHICLE_IDS[0] for rx in batch)
    got = messages(batch)
    assert len(got) == len(sent)
    assert all(same(a, b) for a, b in zip(got, sent, strict=True))
    assert service.recv_many(0.01) == []


def test_recv_many_respects_max_n_and_keeps_the_rest() -> None:
    vehicle, service, _, _ = pair()
    for k in range(5):
        vehicle.send(state(k))
    first = service.recv_many(1.0, max_n=2)
    rest = service.recv_many(0.0)
    got = messages(first) + messages(rest)
    assert all(same(a, state(k)) for k, a in enumerate(got))
    assert len(got) == 5
    assert len(first) == 2


def test_recv_many_pairs_halves_sent_apart_and_counts_rejections() -> None:
    """The two halves of a state in two payloads, a garbage payload and an unpaired half
    between them: one state comes out, the rejections are counted as ``recv`` counts them."""
    bus = MemoryBus()
    codec = Codec(*VEHICLE_IDS)
    raw = bus.endpoint("lander1")
    service = MavlinkLink(bus.endpoint(MemoryBus.SERVICE), Codec(*SERVICE_IDS))
    position, mass = codec.encode(state(3))
    raw.send(position)
    raw.send(b"\xfd garbage")
    raw.send(codec.encode(state(4))[0])  # a half whose partner never comes
    raw.send(mass)
    batch = service.recv_many(1.0)
    assert len(batch) == 1
    assert same(batch[0].message, state(3))
    assert service.rejections["truncated"] + service.rejections["bad_crc"] == 1


def test_recv_many_and_recv_share_a_partly_read_payload() -> None:
    """``recv`` leaves the rest of a multi-frame payload pending; ``recv_many`` takes it first."""
    bus = MemoryBus()
    codec = Codec(*VEHICLE_IDS)
    raw = bus.endpoint("lander1")
    service = MavlinkLink(bus.endpoint(MemoryBus.SERVICE), Codec(*SERVICE_IDS))
    frames = codec.encode(Heartbeat(False, True)) + codec.encode(StatusText(5, "one"))
    raw.send(b"".join(frames + codec.encode(state(1))))
    assert service.recv(1.0).message == Heartbeat(False, True)
    rest = messages(service.recv_many(0.0))
    assert rest[0] == StatusText(5, "one")
    assert same(rest[1], state(1))


def test_recv_many_over_a_wrapper_without_it() -> None:
    """A FaultyTransport has only ``recv``: the link falls back to recv, then recv(0)."""
    bus = MemoryBus()
    faulty = FaultyTransport(bus.endpoint(MemoryBus.SERVICE), None, None, np.random.default_rng(0))
    assert not hasattr(faulty, "recv_many")
    vehicle = MavlinkLink(bus.endpoint("lander1"), Codec(*VEHICLE_IDS))
    service = MavlinkLink(faulty, Codec(*SERVICE_IDS))
    for k in range(3):
        vehicle.send(state(k))
    assert len(service.recv_many(1.0)) == 3
    assert service.recv_many(0.01) == []


def test_recv_many_helper_on_a_plain_recv_transport() -> None:
    class OnlyRecv:
        def __init__(self, n: int) -> None:
            self.left = n

        def recv(self, timeout_s: float) -> Datagram:
            if not self.left:
                raise TransportTimeout("none")
            self.left -= 1
            return Datagram("p", bytes([self.left]))

    assert [d.payload for d in recv_many(OnlyRecv(5), 0.0, 3)] == [b"\x04", b"\x03", b"\x02"]  # type: ignore[arg-type]
    assert recv_many(OnlyRecv(0), 0.0, 3) == []  # type: ignore[arg-type]


def test_send_many_sends_what_send_sends_and_mirrors_every_frame() -> None:
    bus = MemoryBus()
    one_by_one: list[bytes] = []
    batched: list[bytes] = []
    single = MavlinkLink(bus.endpoint(MemoryBus.SERVICE), Codec(*SERVICE_IDS), one_by_one.append)
    items: list[tuple[Message, str | None, int]] = [
        (setpoint(1), "lander1", 7),
        (Heartbeat(True, True), "lander2", 0),
        (setpoint(2), "lander1", 7),
    ]
    for message, peer, target in items:
        single.send(message, peer, target)
    expected = {name: bus.endpoint(name).recv_many(0.0, 100) for name in ("lander1", "lander2")}
    bus2 = MemoryBus()
    many = MavlinkLink(bus2.endpoint(MemoryBus.SERVICE), Codec(*SERVICE_IDS), batched.append)
    many.send_many(items)
    got = {name: bus2.endpoint(name).recv_many(0.0, 100) for name in ("lander1", "lander2")}
    assert got == expected
    assert batched == one_by_one
    assert len(batched) == 3


def test_send_many_sends_the_others_then_raises_the_first_encode_error() -> None:
    bus = MemoryBus()
    link = MavlinkLink(bus.endpoint(MemoryBus.SERVICE), Codec(*SERVICE_IDS))
    bad = Setpoint(0.1, np.array([np.nan, 1.0]))
    with pytest.raises(EncodeError) as err:
        link.send_many([(setpoint(1), "a", 1), (bad, "a", 1), (setpoint(2), "b", 1)])
    assert err.value.reason == "non_finite"
    vehicle: dict[str, MemoryTransport] = {n: bus.endpoint(n) for n in ("a", "b")}
    assert len(vehicle["a"].recv_many(0.0, 10)) == 1
    assert len(vehicle["b"].recv_many(0.0, 10)) == 1


def test_the_vehicle_side_round_trip_in_batches() -> None:
    vehicle, service, vehicle_frames, service_frames = pair()
    for k in range(4):
        vehicle.send(state(k))
    batch = service.recv_many(1.0)
    service.send_many([(setpoint(k), rx.peer, rx.system_id) for k, rx in enumerate(batch)])
    answers = vehicle.recv_many(1.0)
    assert [m.value[1] for m in messages(answers)] == [9000.0 + k for k in range(4)]  # type: ignore[attr-defined]
    assert len(vehicle_frames) == 8 + 4  # sent halves, then the setpoints received
    assert len(service_frames) == 8 + 4
