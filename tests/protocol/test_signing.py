"""MAVLink 2 signing: signed frames pass; unsigned, forged and replayed frames do not."""

from __future__ import annotations

import struct
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from pdg_errors import ConfigError
from protocol.codec import HEADER_LEN, IFLAG_SIGNED, Codec
from protocol.dialect.generated import pdg as mav
from protocol.errors import DecodeError
from protocol.links import SERVICE_COMPONENT_ID, SERVICE_SYSTEM_ID, VEHICLE_COMPONENT_ID
from protocol.messages import Heartbeat, Message, Setpoint, VehicleState
from protocol.signing import (
    SIGNATURE_BLOCK_LEN,
    SIGNING_EPOCH_UNIX_S,
    Signing,
    configured_key,
    generate_key,
    load_key,
    signature_block,
)

pytestmark = pytest.mark.timeout(30)

KEY = bytes.fromhex("5f" * 32)
OTHER_KEY = bytes.fromhex("a0" * 32)
SETPOINT = Setpoint(1.0, np.array([100.0, 2000.0]))


class FakeClock:
    def __init__(self, t: float = 1.8e9) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def pair(
    sender_key: bytes = KEY, receiver_key: bytes | None = KEY, clock: FakeClock | None = None
) -> tuple[Codec, Codec]:
    clock = clock or FakeClock()
    sender = Codec(245, 190, Signing(sender_key, link_id=3, clock=clock))
    receiver_signing = None if receiver_key is None else Signing(receiver_key, 1, clock=clock)
    return sender, Codec(1, 1, receiver_signing)


def reason(codec: Codec, frame: bytes) -> str:
    with pytest.raises(DecodeError) as err:
        codec.decode(frame)
    return err.value.reason


def test_signed_round_trip() -> None:
    sender, receiver = pair()
    for _ in range(3):
        (frame,) = sender.encode(SETPOINT, target_system=1, target_component=1)
        decoded = receiver.decode(frame)
        assert decoded.signed
        assert isinstance(decoded.message, Setpoint)


def test_pymavlink_accepts_our_signatures() -> None:
    sender, _ = pair()
    (frame,) = sender.encode(Heartbeat(is_guidance=True, active=True))
    parser = mav.MAVLink(None)
    parser.signing.secret_key = KEY
    assert parser.decode(bytearray(frame)).get_signed()


def test_unsigned_frames_are_rejected() -> None:
    (frame,) = Codec(245, 190).encode(SETPOINT)
    _, receiver = pair()
    assert reason(receiver, frame) == "unsigned"


def test_forged_frames_are_rejected() -> None:
    forger, receiver = pair(sender_key=OTHER_KEY)
    (frame,) = forger.encode(SETPOINT)
    assert reason(receiver, frame) == "bad_signature"
    # A forged frame does not move the stream's clock: the genuine sender still gets through.
    genuine, _ = pair()
    assert receiver.decode(genuine.encode(SETPOINT)[0]).signed


def test_replayed_frames_are_rejected() -> None:
    sender, receiver = pair()
    first, second = sender.encode(SETPOINT)[0], sender.encode(SETPOINT)[0]
    receiver.decode(second)
    assert reason(receiver, second) == "replay"
    assert reason(receiver, first) == "replay"  # older than the last seen
    # Streams are per (system, component, link): another component starts its own.
    other = Codec(245, 191, Signing(KEY, link_id=3, clock=FakeClock()))
    assert receiver.decode(other.encode(SETPOINT)[0]).signed


def test_a_new_stream_may_not_start_in_the_past() -> None:
    clock = FakeClock()
    sender, receiver = pair(clock=clock)
    (recorded,) = sender.encode(SETPOINT)
    clock.t += 61.0  # replayed a minute later to a receiver that never heard the stream
    assert reason(receiver, recorded) == "replay"


def test_unsigning_receiver_ignores_signatures() -> None:
    sender, receiver = pair(receiver_key=None)
    assert receiver.decode(sender.encode(SETPOINT)[0]).signed


def test_outgoing_timestamps_are_monotonic_even_if_the_clock_steps_back() -> None:
    clock = FakeClock()
    sender, _ = pair(clock=clock)
    stamps = []
    for step in (0.0, 0.0, -5.0, 10.0):
        clock.t += step
        (frame,) = sender.encode(SETPOINT)
        link_id, stamp = signature_block(frame)
        assert link_id == 3
        stamps.append(stamp)
    assert stamps == sorted(set(stamps))
    assert stamps[0] == int((1.8e9 - SIGNING_EPOCH_UNIX_S) * 100_000)


def test_keys_come_from_a_file_or_the_environment(tmp_path: Path) -> None:
    text = generate_key()
    assert len(text) == 64
    assert generate_key() != text
    key_file = tmp_path / "mavlink.key"
    key_file.write_text(text + "\n")
    key_file.chmod(0o600)
    assert load_key(key_file) == bytes.fromhex(text)
    assert load_key(None, environ={"PDG_MAVLINK_KEY": text}) == bytes.fromhex(text)
    assert load_key(None, "OTHER", environ={"OTHER": f"  {text} "}) == bytes.fromhex(text)
    assert configured_key(None, environ={}) is None
    with pytest.raises(ConfigError, match="signing_key"):
        load_key(None, environ={})
    with pytest.raises(ConfigError, match="32 bytes"):
        load_key(None, environ={"PDG_MAVLINK_KEY": "abcd"})
    with pytest.raises(ConfigError, match="not hex"):
        load_key(None, environ={"PDG_MAVLINK_KEY": "zz" * 32})
    with pytest.raises(ConfigError, match="cannot read"):
        load_key(tmp_path / "missing.key")


def test_signing_config_is_validated_and_hides_the_key() -> None:
    with pytest.raises(ValueError, match="32 bytes"):
        Signing(b"short")
    with pytest.raises(ValueError, match="link_id"):
        Signing(KEY, link_id=256)
    assert KEY.hex() not in repr(Signing(KEY))


def test_pymavlink_callback_would_pass_a_forged_frame_that_we_reject() -> None:
    """Why the codec verifies itself: with ``allow_unsigned_callback`` returning True (to let
    unsigned frames in), pymavlink also lets through a frame signed with the wrong key."""
    forger, receiver = pair(sender_key=OTHER_KEY)
    (forged,) = forger.encode(SETPOINT, target_system=1, target_component=1)
    parser = mav.MAVLink(None)
    parser.signing.secret_key = KEY
    parser.signing.allow_unsigned_callback = lambda _mav, _msg_id: True
    assert parser.decode(bytearray(forged)).get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert reason(receiver, forged) == "bad_signature"


# --- the measurement: 10^4 valid frames, and every kind of bad one, through Codec.decode -------

VALID_FRAMES = 10_000
HOSTILE_PER_KIND = 250
EXPECTED_REASON = {
    "unsigned": "unsigned",  # sent by a codec without the key
    "stripped": "unsigned",  # a genuine frame with its signature cut off, CRC fixed
    "wrong_key": "bad_signature",
    "signature_altered": "bad_signature",  # one byte of the 13-byte block changed
    "payload_altered": "bad_signature",  # one payload byte changed, CRC fixed
    "resent": "replay",  # an exact copy of a frame already accepted
    "delayed": "replay",  # a genuine frame held back and delivered after newer ones
}


def _fix_crc(frame: bytearray) -> bytes:
    """``frame`` with its CRC recomputed, as anyone can (the CRC is not secret)."""
    n = HEADER_LEN + frame[1]
    msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
    crc = mav.x25crc(bytes(frame[1:n]))
    crc.accumulate(bytes((mav.mavlink_map[msg_id].crc_extra,)))
    struct.pack_into("<H", frame, n, crc.crc)
    return bytes(frame)


def _tamper(kind: str, frame: bytes, rng: np.random.Generator) -> bytes:
    out = bytearray(frame)
    flip = int(rng.integers(1, 256))
    if kind == "stripped":
        out[2] &= ~IFLAG_SIGNED
        return _fix_crc(out[:-SIGNATURE_BLOCK_LEN])
    if kind == "signature_altered":
        out[-int(rng.integers(1, SIGNATURE_BLOCK_LEN + 1))] ^= flip
        return bytes(out)
    assert kind == "payload_altered"
    out[HEADER_LEN + int(rng.integers(0, out[1]))] ^= flip
    return _fix_crc(out)


class LinkUnderTest:
    """The two senders of one guidance link, signing with ``key``: the vehicle (system 1)
    sends states and heartbeats, the service setpoints and heartbeats. ``key=None``: the same
    senders without a key; another key: forgers."""

    KINDS = ("state", "setpoint", "vehicle_heartbeat", "service_heartbeat")

    def __init__(self, clock: FakeClock, key: bytes | None = KEY) -> None:
        def codec(system: int, component: int, link_id: int) -> Codec:
            signing = None if key is None else Signing(key, link_id, clock=clock)
            return Codec(system, component, signing)

        self.vehicle = codec(1, VEHICLE_COMPONENT_ID, 1)
        self.service = codec(SERVICE_SYSTEM_ID, SERVICE_COMPONENT_ID, 0)

    def frames(self, kind: str, t_s: float) -> tuple[str, list[bytes]]:
        """The frames of one message of ``kind``, and the end that receives them."""
        state = VehicleState(
            t_s, np.array([-2000.0, 1500.0]), np.array([90.0, -70.0]), 1900.0, 300.0
        )
        message: Message = {
            "state": state,
            "setpoint": Setpoint(t_s, np.array([1.0e4, 2.0e4])),
            "vehicle_heartbeat": Heartbeat(is_guidance=False, active=True),
            "service_heartbeat": Heartbeat(is_guidance=True, active=True),
        }[kind]
        if kind in ("state", "vehicle_heartbeat"):
            return "service", self.vehicle.encode(message)
        return "vehicle", self.service.encode(message, target_system=1, target_component=1)


@pytest.mark.timeout(120)
def test_no_false_rejections_and_every_bad_frame_rejected_by_its_reason() -> None:
    """Both ends of a signed link take 10^4 genuine frames of mixed kinds with 1750 hostile
    ones interleaved (250 of each kind in EXPECTED_REASON): every genuine frame is accepted, and
    every hostile one rejected with its kind's reason."""
    rng = np.random.default_rng(5)
    clock = FakeClock()
    genuine, unkeyed, forger = (LinkUnderTest(clock, k) for k in (KEY, None, OTHER_KEY))
    receivers = {
        "vehicle": Codec(1, VEHICLE_COMPONENT_ID, Signing(KEY, 1, clock=clock)),
        "service": Codec(SERVICE_SYSTEM_ID, SERVICE_COMPONENT_ID, Signing(KEY, 0, clock=clock)),
    }
    # 2000 states (two frames each), 4000 setpoints, 1000 heartbeats each way: 10^4 frames.
    kinds = (
        ["state"] * 2000 + ["setpoint"] * 4000 + ["vehicle_heartbeat", "service_heartbeat"] * 1000
    )
    rng.shuffle(kinds)
    hostile = [k for k in EXPECTED_REASON for _ in range(HOSTILE_PER_KIND)]
    rng.shuffle(hostile)
    # How many hostile frames follow each step: none after the first (nothing to resend yet)
    # nor after the last 100, so that genuine frames newer than every held-back one follow.
    at = Counter(rng.integers(1, len(kinds) - 100, len(hostile)).tolist())

    accepted: Counter[str] = Counter()
    false_rejections: Counter[str] = Counter()
    rejected: Counter[tuple[str, str]] = Counter()
    history: dict[str, list[bytes]] = {"vehicle": [], "service": []}
    held_back: list[tuple[str, bytes]] = []

    def attack(kind: str, t_s: float) -> None:
        if kind == "resent":
            end = str(rng.choice([e for e, seen in history.items() if seen]))
            deliver(kind, end, history[end][int(rng.integers(0, len(history[end])))])
            return
        sender = {"unsigned": unkeyed, "wrong_key": forger}.get(kind, genuine)
        end, frames = sender.frames(str(rng.choice(LinkUnderTest.KINDS)), t_s)
        frame = frames[int(rng.integers(0, len(frames)))]
        if kind == "delayed":
            held_back.append((end, frame))  # delivered at the end, after newer frames
            return
        if kind in ("stripped", "signature_altered", "payload_altered"):
            frame = _tamper(kind, frame, rng)
        deliver(kind, end, frame)

    def deliver(kind: str, end: str, frame: bytes) -> None:
        try:
            receivers[end].decode(frame)
        except DecodeError as err:
            rejected[kind, err.reason] += 1
        else:
            rejected[kind, "ACCEPTED"] += 1

    for step, kind in enumerate(kinds):
        clock.t += 0.01
        t_s = 0.1 * step
        end, frames = genuine.frames(kind, t_s)
        for frame in frames:
            try:
                decoded = receivers[end].decode(frame)
            except DecodeError as err:
                false_rejections[err.reason] += 1
            else:
                assert decoded.signed
                accepted[type(decoded.message).__name__] += 1
                history[end].append(frame)
        for _ in range(at[step]):
            attack(hostile.pop(), t_s)
    for end, frame in held_back:
        deliver("delayed", end, frame)

    print(f"accepted {dict(accepted)}; false rejections {dict(false_rejections)}")
    print(f"rejected {dict(rejected)}")
    assert sum(accepted.values()) == VALID_FRAMES
    assert accepted == {"PositionPart": 2000, "MassPart": 2000, "Setpoint": 4000, "Heartbeat": 2000}
    assert false_rejections == {}
    assert rejected == {(kind, why): HOSTILE_PER_KIND for kind, why in EXPECTED_REASON.items()}
    by_reason: Counter[str] = Counter()
    for (_, why), n in rejected.items():
        by_reason[why] += n
    assert by_reason == {"unsigned": 500, "bad_signature": 750, "replay": 500}
