"""Hostile input: decode raises DecodeError with the right reason, and never anything else."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.codec import Codec, Other
from protocol.dialect.generated import pdg as mav
from protocol.errors import DecodeError
from protocol.messages import Heartbeat, Setpoint, StatusText, VehicleState
from protocol.signing import Signing
from tests.protocol.conftest import raw_setpoint
from tests.protocol.pymavlink_reference import Rejected, reference_decode

pytestmark = pytest.mark.timeout(60)

VEHICLE, GUIDANCE = (1, 1), (245, 190)
KEY = bytes(range(32))
CLOCK = 1.8e9  # a fixed wall clock keeps these tests deterministic

STATE = VehicleState(2.5, np.array([-100.0, 1500.0]), np.array([3.0, -40.0]), 1800.0, 300.0)
SETPOINT = Setpoint(2.5, np.array([-500.0, 9000.0]))


def valid_frames(signed: bool) -> list[bytes]:
    signing = Signing(KEY, 7, clock=lambda: CLOCK) if signed else None
    vehicle, guidance = Codec(*VEHICLE, signing), Codec(*GUIDANCE, signing)
    return [
        *vehicle.encode(STATE),
        *guidance.encode(SETPOINT, target_system=1, target_component=1),
        *vehicle.encode(Heartbeat(is_guidance=False, active=True)),
        *vehicle.encode(StatusText(4, "engine start")),
    ]


UNSIGNED = valid_frames(signed=False)
SIGNED = valid_frames(signed=True)
REASONS = {
    "truncated",
    "trailing_bytes",
    "bad_magic",
    "mavlink1",
    "bad_flags",
    "bad_crc",
    "unknown_message",
    "malformed",
    "unsigned",
    "bad_signature",
    "replay",
    "wrong_target",
    "non_finite",
    "out_of_plane",
    "unsupported_setpoint",
}


def decode_or_reason(codec: Codec, frame: bytes) -> str | None:
    """The rejection reason, or None if the frame decodes. Any other exception fails the test."""
    try:
        codec.decode(frame)
    except DecodeError as err:
        reason = err.reason
    else:
        return None
    assert reason in REASONS
    return reason


def fresh_receiver(signed: bool) -> Codec:
    # Component 1 of system 1 and of system 245: every valid frame above is addressed to it.
    signing = Signing(KEY, 0, clock=lambda: CLOCK) if signed else None
    return Codec(1, 1, signing)


@settings(max_examples=2000, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_raise_anything_but_decode_error(data: bytes) -> None:
    decode_or_reason(fresh_receiver(signed=False), data)


@settings(max_examples=1000, deadline=None)
@given(st.binary(max_size=290).map(lambda b: b"\xfd" + b))
def test_random_bytes_after_the_v2_magic_are_rejected(data: bytes) -> None:
    """Each is rejected with a known reason: a random frame passes the length, message id and
    16-bit CRC checks together with odds far below one in a million (none in 350,000 tried)."""
    assert decode_or_reason(fresh_receiver(signed=False), data) is not None


@settings(max_examples=1500, deadline=None)
@given(st.sampled_from(range(len(UNSIGNED))), st.data())
def test_bit_flips_in_valid_frames_are_rejected(index: int, data: st.DataObject) -> None:
    frame = bytearray(UNSIGNED[index])
    bit = data.draw(st.integers(0, 8 * len(frame) - 1))
    frame[bit // 8] ^= 1 << (bit % 8)
    reason = decode_or_reason(fresh_receiver(signed=False), bytes(frame))
    assert reason is not None
    byte = bit // 8
    if byte == 0:
        assert reason in {"bad_magic", "mavlink1"}
    elif byte == 1:  # payload length
        assert reason in {"truncated", "trailing_bytes"}
    elif byte == 2:  # incompat flags: the signed bit changes the expected length
        assert reason in {"bad_flags", "truncated"}
    elif byte in (7, 8, 9):  # message id
        assert reason in {"unknown_message", "bad_crc"}
    else:  # compat flags, seq, ids, payload, CRC: all under the CRC
        assert reason == "bad_crc"


@settings(max_examples=1000, deadline=None)
@given(st.sampled_from(range(len(SIGNED))), st.data())
def test_bit_flips_in_signed_frames_are_rejected(index: int, data: st.DataObject) -> None:
    frame = bytearray(SIGNED[index])
    bit = data.draw(st.integers(0, 8 * len(frame) - 1))
    frame[bit // 8] ^= 1 << (bit % 8)
    reason = decode_or_reason(fresh_receiver(signed=True), bytes(frame))
    assert reason is not None
    if bit // 8 >= len(frame) - 13:  # the signature block is not under the CRC
        assert reason == "bad_signature"


@pytest.mark.parametrize("signed", [False, True])
def test_every_truncation_is_truncated(signed: bool) -> None:
    for frame in SIGNED if signed else UNSIGNED:
        for n in range(len(frame)):
            assert decode_or_reason(fresh_receiver(signed), frame[:n]) == "truncated"


def test_one_frame_per_datagram() -> None:
    codec = fresh_receiver(signed=False)
    assert decode_or_reason(codec, UNSIGNED[0] + UNSIGNED[1]) == "trailing_bytes"
    assert decode_or_reason(codec, UNSIGNED[0] + b"\x00") == "trailing_bytes"
    assert decode_or_reason(codec, b"\x00" + UNSIGNED[0]) == "bad_magic"


def test_partial_bytes_do_not_leak_into_the_next_frame() -> None:
    codec = fresh_receiver(signed=False)
    assert decode_or_reason(codec, UNSIGNED[2][:7]) == "truncated"
    decoded = codec.decode(UNSIGNED[2])  # parsed on its own, not glued to the prefix
    assert isinstance(decoded.message, Setpoint)


def test_mavlink1_and_unknown_ids_and_flags() -> None:
    codec = fresh_receiver(signed=False)
    v1_heartbeat = bytes.fromhex("fe09000101000000000009080000035937")
    assert decode_or_reason(codec, v1_heartbeat) == "mavlink1"
    unknown = bytearray(UNSIGNED[3])
    unknown[7:10] = (60999).to_bytes(3, "little")
    assert decode_or_reason(codec, bytes(unknown)) == "unknown_message"
    flagged = bytearray(UNSIGNED[3])
    flagged[2] = 0x02
    assert decode_or_reason(codec, bytes(flagged)) == "bad_flags"


def test_content_checks() -> None:
    sender, receiver = Codec(*VEHICLE), Codec(*GUIDANCE)
    nan_state = sender.encode_raw(
        "LOCAL_POSITION_NED", time_boot_ms=1, x=float("nan"), y=0.0, z=0.0, vx=0, vy=0, vz=0
    )
    assert decode_or_reason(receiver, nan_state) == "non_finite"
    east = sender.encode_raw(
        "LOCAL_POSITION_NED", time_boot_ms=1, x=0.0, y=2.0, z=0.0, vx=0, vy=0, vz=0
    )
    assert decode_or_reason(receiver, east) == "out_of_plane"
    inf_mass = sender.encode_raw(
        "PDG_MASS", time_boot_ms=1, mass_kg=float("inf"), propellant_kg=1.0
    )
    assert decode_or_reason(receiver, inf_mass) == "non_finite"

    def setpoint(mask: int, frame: int = 1, afx: float = 1.0, afy: float = 0.0) -> bytes:
        return raw_setpoint(
            receiver,
            time_boot_ms=1,
            target_system=1,
            target_component=1,
            frame=frame,
            mask=mask,
            afx=afx,
            afy=afy,
            afz=-2.0,
        )

    assert isinstance(sender.decode(setpoint(3647)).message, Setpoint)
    assert decode_or_reason(sender, setpoint(3647, afx=float("inf"))) == "non_finite"
    assert decode_or_reason(sender, setpoint(3647, afy=1.0)) == "out_of_plane"
    assert decode_or_reason(sender, setpoint(0b110111111000)) == "unsupported_setpoint"
    assert decode_or_reason(sender, setpoint(3647 | 64)) == "unsupported_setpoint"
    assert decode_or_reason(sender, setpoint(3647, frame=8)) == "unsupported_setpoint"
    assert decode_or_reason(Codec(2, 1), setpoint(3647)) == "wrong_target"
    assert decode_or_reason(Codec(1, 2), setpoint(3647)) == "wrong_target"


def test_ground_tool_messages_decode_to_other() -> None:
    gcs, vehicle = Codec(255, 190), Codec(*VEHICLE)
    request = gcs.encode_raw("PARAM_REQUEST_LIST", target_system=1, target_component=1)
    got = vehicle.decode(request).message
    assert isinstance(got, Other)
    assert got.name == "PARAM_REQUEST_LIST"
    assert got.msg_id == 21
    gcs_heartbeat = gcs.encode_raw(
        "HEARTBEAT", type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4
    )
    got = vehicle.decode(gcs_heartbeat).message
    assert isinstance(got, Other)
    assert got.fields["type"] == 6
    other_command = gcs.encode_raw(
        "COMMAND_LONG",
        target_system=1,
        target_component=1,
        command=512,
        confirmation=0,
        param1=33.0,
        param2=0.0,
        param3=0.0,
        param4=0.0,
        param5=0.0,
        param6=0.0,
        param7=0.0,
    )
    got = vehicle.decode(other_command).message
    assert isinstance(got, Other)
    assert got.fields["param1"] == 33.0
    param = vehicle.decode(vehicle.encode_param_value("PDG_DT_S", 0.1, 3, 9)).message
    assert isinstance(param, Other)
    assert param.fields["param_id"] == "PDG_DT_S"
    assert param.fields["param_index"] == 3
    assert isinstance(gcs.decode(vehicle.encode_sys_status()).message, Other)


# --- the setpoint decodes as pymavlink's generic decode reads it -------------------------------

SETPOINT_TYPE = mav.MAVLink_set_position_target_local_ned_message
F32 = st.one_of(st.just(0.0), st.floats(width=32, allow_nan=True, allow_infinity=True))


def _domain_or_reason(frame: bytes, *, generic: bool) -> object:
    if generic:  # pymavlink's decode, then the conversion the codec made of its message
        try:
            return reference_decode(frame, *VEHICLE).message
        except Rejected as rejected:
            return rejected.reason
    try:
        return Codec(*VEHICLE).decode(frame).message
    except DecodeError as err:
        return err.reason


@settings(max_examples=300, deadline=None)
@given(
    time_boot_ms=st.integers(0, 2**32 - 1),
    fields=st.lists(F32, min_size=11, max_size=11),
    type_mask=st.sampled_from([3647, 3135, 0, 65535, 3583]),
    target=st.sampled_from([(1, 1), (0, 0), (2, 1), (1, 7)]),
    frame_id=st.sampled_from([mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_NED]),
    zero_tail=st.booleans(),
)
def test_setpoint_decode_matches_pymavlink_decode(
    time_boot_ms: int,
    fields: list[float],
    type_mask: int,
    target: tuple[int, int],
    frame_id: int,
    zero_tail: bool,
) -> None:
    if zero_tail:  # trailing zero bytes are trimmed on the wire and must come back
        fields[-2:] = [0.0, 0.0]
        target = (0, 0)
    sender = mav.MAVLink(None, srcSystem=GUIDANCE[0], srcComponent=GUIDANCE[1])
    msg = SETPOINT_TYPE(time_boot_ms, *target, frame_id, type_mask, *fields)
    frame = bytes(msg.pack(sender))
    fast = _domain_or_reason(frame, generic=False)
    generic = _domain_or_reason(frame, generic=True)
    if isinstance(fast, Setpoint) and isinstance(generic, Setpoint):
        assert (fast.time_s, fast.kind) == (generic.time_s, generic.kind)
        np.testing.assert_array_equal(fast.value, generic.value)
    else:
        assert fast == generic
