"""The codec's own decoder against pymavlink's, frame by frame: every message type of the dialect,
random field values packed by pymavlink's generated classes, signed and unsigned, decode to the
same fields (domain messages, halves and :class:`~protocol.codec.Other` alike); hostile frames
get the same verdict, and a :class:`DecodeError` reason, never another exception."""

from __future__ import annotations

import random
import struct

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from protocol.codec import DOMAIN_MESSAGE_IDS, Codec, Decoded, _x25_crc_by_crc_hqx, x25_crc
from protocol.dialect.generated import pdg as mav
from protocol.errors import DecodeError
from protocol.messages import CommandRequest, Message
from protocol.signing import Signing
from tests.protocol.conftest import (
    announcements,
    command_acks,
    command_requests,
    diagnostics,
    heartbeats,
    setpoints,
    status_texts,
    vehicle_states,
)
from tests.protocol.pymavlink_reference import (
    Reference,
    Rejected,
    canonical,
    field_values,
    fix_crc,
    pymavlink_sender,
    reference_decode,
)

pytestmark = pytest.mark.timeout(120)

KEY = bytes(range(32))
CLOCK = 1.8e9  # a fixed wall clock: the signing window is deterministic
RECEIVER = (1, 1)
SENDER = (42, 7)
MESSAGE_TYPES = sorted(mav.mavlink_map.values(), key=lambda t: t.id)
DOMAIN_TYPES = [t for t in MESSAGE_TYPES if t.id in DOMAIN_MESSAGE_IDS]
FRAMING_REASONS = {
    "truncated",
    "trailing_bytes",
    "bad_magic",
    "mavlink1",
    "bad_flags",
    "bad_crc",
    "unknown_message",
    "unsigned",
    "bad_signature",
    "replay",
}
"""What the codec may answer where pymavlink itself refuses a frame."""


def signing(signed: bool) -> Signing | None:
    return Signing(KEY, 0, clock=lambda: CLOCK) if signed else None


def pack(msg_type: object, values: list[object], signed: bool) -> bytes:
    timestamp = Signing(KEY, clock=lambda: CLOCK).timestamp_now()
    sender = pymavlink_sender(*SENDER, KEY if signed else None, timestamp)
    return bytes(msg_type(*values).pack(sender))  # type: ignore[operator]


def verdict(frame: bytes, signed: bool) -> Decoded | str:
    """The codec's decode (a fresh receiver), or its rejection reason; nothing else escapes."""
    try:
        return Codec(*RECEIVER, signing(signed)).decode(frame)
    except DecodeError as err:
        return err.reason


def reference(frame: bytes, signed: bool) -> Reference | str:
    try:
        return reference_decode(frame, *RECEIVER, KEY if signed else None)
    except Rejected as rejected:
        return rejected.reason


def assert_same(frame: bytes, signed: bool) -> Decoded | str:
    """The codec and the reference agree on ``frame``: the same fields, or both refuse it
    (with the same reason where the reason is the codec's own policy or content check)."""
    ours, theirs = verdict(frame, signed), reference(frame, signed)
    if isinstance(theirs, Reference):
        assert isinstance(ours, Decoded), (ours, theirs)
        assert (ours.system_id, ours.component_id, ours.seq, ours.signed) == (
            theirs.system_id,
            theirs.component_id,
            theirs.seq,
            theirs.signed,
        )
        assert canonical(ours.message) == canonical(theirs.message)
    elif theirs == "pymavlink":  # pymavlink refuses it: so must we, for a framing reason
        assert ours in FRAMING_REASONS, (ours, frame.hex())
    else:
        assert ours == theirs, frame.hex()
    return ours


# --- valid frames of every type ---------------------------------------------------------------


@pytest.mark.parametrize("signed", [False, True])
def test_every_message_type_all_zeros_and_all_ones(signed: bool) -> None:
    """Each type once with every field 0 (the whole payload trimmed to one byte) and once with
    every byte 0xFF, decoded by both: no type of the dialect is left to chance."""
    for msg_type in MESSAGE_TYPES:
        size = msg_type.unpacker.size
        for fill in (b"\x00", b"\xff"):
            values = list(msg_type.unpacker.unpack(fill * size))
            declared = _declared(msg_type, values)
            assert_same(pack(msg_type, declared, signed), signed)


def _declared(msg_type: object, wire: list[object]) -> list[object]:
    """Constructor arguments (declared order, arrays as lists) from a wire-order tuple."""
    out, at = {}, 0
    for name, length in zip(msg_type.ordered_fieldnames, msg_type.lengths, strict=True):  # type: ignore[attr-defined]
        out[name] = wire[at] if length == 1 else list(wire[at : at + length])
        at += length
    return [out[name] for name in msg_type.fieldnames]  # type: ignore[attr-defined]


@settings(max_examples=600, deadline=None)
@given(st.sampled_from(MESSAGE_TYPES).flatmap(lambda t: st.tuples(st.just(t), field_values(t))))
def test_random_messages_of_every_type_decode_as_pymavlink(drawn: tuple[object, list]) -> None:
    msg_type, values = drawn
    for signed in (False, True):
        assert_same(pack(msg_type, values, signed), signed)


@settings(max_examples=600, deadline=None)
@given(st.sampled_from(DOMAIN_TYPES).flatmap(lambda t: st.tuples(st.just(t), field_values(t))))
def test_random_domain_messages_decode_as_pymavlink(drawn: tuple[object, list]) -> None:
    """The messages the runtimes model, more often: their values steer every branch."""
    msg_type, values = drawn
    for signed in (False, True):
        assert_same(pack(msg_type, values, signed), signed)


@settings(max_examples=300, deadline=None)
@given(
    st.one_of(
        vehicle_states,
        setpoints,
        announcements,
        heartbeats,
        command_requests,
        command_acks,
        status_texts,
        diagnostics,
    ),
    st.sampled_from([0, 1, 2]),
    st.booleans(),
)
def test_the_runtimes_messages_decode_as_pymavlink(
    message: Message, target: int, signed: bool
) -> None:
    """What the runtimes send (the codec's own encoding): every accepted branch is reached."""
    sender = Codec(*SENDER, Signing(KEY, 3, clock=lambda: CLOCK) if signed else None)
    if isinstance(message, CommandRequest):
        message = CommandRequest(message.command, target or message.target_system)
    for frame in sender.encode(message, target_system=target):
        assert_same(frame, signed)


# --- hostile frames ---------------------------------------------------------------------------


def valid_frame(data: st.DataObject, signed: bool, types: list[object] = MESSAGE_TYPES) -> bytes:
    msg_type = data.draw(st.sampled_from(types))
    return pack(msg_type, data.draw(field_values(msg_type)), signed)


@settings(max_examples=500, deadline=None)
@given(st.data(), st.booleans())
def test_bit_flips_get_pymavlinks_verdict(data: st.DataObject, signed: bool) -> None:
    frame = bytearray(valid_frame(data, signed))
    for _ in range(data.draw(st.integers(1, 3))):
        bit = data.draw(st.integers(0, 8 * len(frame) - 1))
        frame[bit // 8] ^= 1 << (bit % 8)
    assert_same(bytes(frame), signed)


@settings(max_examples=600, deadline=None)
@given(st.data())
def test_edited_payloads_with_a_fixed_crc_get_pymavlinks_fields(data: st.DataObject) -> None:
    """Bytes of the payload changed and the CRC recomputed (unsigned): both decode the frame,
    and the content checks (non-finite, out of plane, wrong target, ...) agree."""
    frame = bytearray(valid_frame(data, False, DOMAIN_TYPES + MESSAGE_TYPES[:40]))
    n = frame[1]
    for _ in range(data.draw(st.integers(1, 4))):
        at = 10 + data.draw(st.integers(0, n - 1))
        frame[at] = data.draw(
            st.sampled_from([0x00, 0xFF, 0x7F, 0x80, 0xC0, data.draw(st.integers(0, 255))])
        )
    fix_crc(frame)
    assert_same(bytes(frame), False)


@settings(max_examples=300, deadline=None)
@given(st.data(), st.booleans())
def test_truncated_and_extended_frames_get_pymavlinks_verdict(
    data: st.DataObject, signed: bool
) -> None:
    frame = valid_frame(data, signed)
    cut = data.draw(st.integers(0, len(frame) - 1))
    assert isinstance(assert_same(frame[:cut], signed), str)
    extra = data.draw(st.binary(min_size=1, max_size=20))
    assert isinstance(assert_same(frame + extra, signed), str)


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_a_declared_length_past_the_type_is_read_as_pymavlink_reads_it(
    data: st.DataObject,
) -> None:
    """A payload longer than its type's: pymavlink reads its first bytes; so does the codec."""
    frame = bytearray(valid_frame(data, False))
    room = min(20, 255 - frame[1])
    assume(room > 0)
    extra = data.draw(st.binary(min_size=1, max_size=room))
    frame[10 + frame[1] : 10 + frame[1]] = extra
    frame[1] += len(extra)
    fix_crc(frame)
    assert_same(bytes(frame), False)


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=280).map(lambda b: b"\xfd" + b), st.booleans())
def test_random_bytes_get_pymavlinks_verdict(data: bytes, signed: bool) -> None:
    assert_same(data, signed)


# --- the CRC ----------------------------------------------------------------------------------


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=300))
def test_both_crcs_are_pymavlinks(data: bytes) -> None:
    expected = mav.x25crc(data).crc
    assert x25_crc(data) == expected
    assert _x25_crc_by_crc_hqx(data) == expected


def test_crc_of_every_byte_value() -> None:
    rng = random.Random(0)
    for value in range(256):
        data = bytes([value]) + rng.randbytes(rng.randrange(40))
        assert _x25_crc_by_crc_hqx(data) == mav.x25crc(data).crc == x25_crc(data)
    assert struct.pack("<H", x25_crc(b"")) == b"\xff\xff"
