"""MAVLink 2 signing: signed frames pass; unsigned, forged and replayed frames do not."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pdg.errors import ConfigError
from protocol.codec import Codec
from protocol.dialect.generated import pdg as mav
from protocol.errors import DecodeError
from protocol.messages import Heartbeat, Setpoint
from protocol.signing import (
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
