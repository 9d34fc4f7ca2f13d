"""decode(encode(m)) gives m at wire resolution, and the frame conversion is NED on the wire."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.codec import (
    SETPOINT_TYPE_MASK_ACCELERATION,
    SETPOINT_TYPE_MASK_FORCE,
    Assembler,
    Codec,
    MassPart,
    PositionPart,
    wire_float32,
    wire_setpoint,
    wire_state,
    wire_time_s,
)
from protocol.dialect.generated import pdg as mav
from protocol.errors import EncodeError
from protocol.messages import (
    Announcement,
    CommandAck,
    CommandRequest,
    GuidanceDiagnostics,
    Heartbeat,
    Setpoint,
    SetpointKind,
    StatusText,
    VehicleState,
)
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

pytestmark = pytest.mark.timeout(60)
EXAMPLES = settings(max_examples=300, deadline=None)

ANNOUNCEMENT = Announcement(1905.0, 1505.0, 2000.0, 4000.0, 16000.0, 40.0, 0.0, 0.3, 3.71, 0.0, 0.1)
VEHICLE = (1, 1)
GUIDANCE = (245, 190)


def codecs() -> tuple[Codec, Codec]:
    return Codec(*VEHICLE), Codec(*GUIDANCE)


def raw(frame: bytes) -> Any:
    """The frame as pymavlink sees it: wire fields, no conversion."""
    return mav.MAVLink(None).decode(bytearray(frame))


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@EXAMPLES
@given(vehicle_states)
def test_vehicle_state_round_trip_is_wire_exact(state: VehicleState) -> None:
    vehicle, guidance = codecs()
    frames = vehicle.encode(state)
    assert len(frames) == 2
    position, mass = raw(frames[0]), raw(frames[1])
    assert (position.get_type(), mass.get_type()) == ("LOCAL_POSITION_NED", "PDG_MASS")
    stamp = round(state.time_s * 1000)
    assert position.time_boot_ms == mass.time_boot_ms == stamp
    # NED: north = x, east = 0, down = -z, for position and velocity alike.
    assert position.x == wire_float32(float(state.r_m[0]))
    assert position.y == 0.0
    assert position.vy == 0.0
    assert position.z == wire_float32(float(-state.r_m[1]))
    assert position.vx == wire_float32(float(state.v_m_s[0]))
    assert position.vz == wire_float32(float(-state.v_m_s[1]))

    assembler = Assembler()
    decoded = [guidance.decode(f) for f in frames]
    assert isinstance(decoded[0].message, PositionPart)
    assert isinstance(decoded[1].message, MassPart)
    assert assembler.feed(decoded[0]) is None
    whole = assembler.feed(decoded[1])
    assert isinstance(whole, VehicleState)
    expected = wire_state(state)
    assert whole.time_s == expected.time_s == stamp / 1000.0
    assert same_bits(whole.r_m, expected.r_m)
    assert same_bits(whole.v_m_s, expected.v_m_s)
    assert whole.mass_kg == expected.mass_kg
    assert whole.propellant_kg == expected.propellant_kg
    assert {(d.system_id, d.component_id) for d in decoded} == {VEHICLE}


@EXAMPLES
@given(setpoints, st.integers(0, 255), st.integers(0, 255))
def test_setpoint_round_trip_is_wire_exact(sp: Setpoint, system: int, component: int) -> None:
    vehicle, guidance = codecs()
    (frame,) = guidance.encode(sp, target_system=VEHICLE[0], target_component=VEHICLE[1])
    wire = raw(frame)
    assert wire.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (wire.target_system, wire.target_component) == VEHICLE
    assert wire.coordinate_frame == mav.MAV_FRAME_LOCAL_NED
    force = sp.kind is SetpointKind.FORCE
    assert wire.type_mask == (
        SETPOINT_TYPE_MASK_FORCE if force else SETPOINT_TYPE_MASK_ACCELERATION
    )
    assert bool(wire.type_mask & 512) is force
    assert wire.time_boot_ms == round(sp.time_s * 1000)
    assert wire.afx == wire_float32(float(sp.value[0]))
    assert wire.afy == 0.0
    assert wire.afz == wire_float32(float(-sp.value[1]))

    decoded = vehicle.decode(frame)
    assert (decoded.system_id, decoded.component_id) == GUIDANCE
    got = decoded.message
    assert isinstance(got, Setpoint)
    expected = wire_setpoint(sp)
    assert got.time_s == expected.time_s
    assert got.kind is sp.kind
    assert same_bits(got.value, expected.value)

    # Broadcast (0) or the receiver's own id are accepted; see the garbage tests for the rest.
    (broadcast,) = guidance.encode(sp)
    assert isinstance(vehicle.decode(broadcast).message, Setpoint)


@EXAMPLES
@given(announcements)
def test_announcement_round_trip_is_bit_exact(announcement: Announcement) -> None:
    vehicle, guidance = codecs()
    frames = vehicle.encode(announcement)
    assert [raw(f).get_type() for f in frames] == ["PDG_VEHICLE", "PDG_MISSION"]
    assembler = Assembler()
    results = [assembler.feed(guidance.decode(f)) for f in reversed(frames)]  # any order
    assert results[0] is None
    assert results[1] == announcement


@EXAMPLES
@given(st.one_of(heartbeats, command_requests, command_acks))
def test_simple_messages_round_trip(message: Heartbeat | CommandRequest | CommandAck) -> None:
    vehicle, guidance = codecs()
    target = message.target_system if isinstance(message, CommandRequest) else 0
    receiver = Codec(target, 1) if target else vehicle
    (frame,) = guidance.encode(message)
    assert receiver.decode(frame).message == message


@EXAMPLES
@given(status_texts)
def test_status_text_round_trip_truncates_to_50_bytes(message: StatusText) -> None:
    vehicle, guidance = codecs()
    (frame,) = vehicle.encode(message)
    got = guidance.decode(frame).message
    assert isinstance(got, StatusText)
    assert got.severity == message.severity
    assert message.text.startswith(got.text)
    assert len(got.text.encode()) <= 50
    if len(message.text.encode()) <= 50:
        assert got.text == message.text
    else:  # the longest whole-character prefix that fits
        assert len((message.text[: len(got.text) + 1]).encode()) > 50


@EXAMPLES
@given(diagnostics)
def test_guidance_diagnostics_round_trip(message: GuidanceDiagnostics) -> None:
    vehicle, guidance = codecs()
    got = vehicle.decode(guidance.encode(message)[0]).message
    assert isinstance(got, GuidanceDiagnostics)
    assert got.time_s == wire_time_s(message.time_s)
    assert got.rejected_total == message.rejected_total
    expected = wire_float32(message.residual)
    assert got.residual == expected or (math.isnan(got.residual) and math.isnan(expected))


def test_wire_float32_matches_numpy_and_is_idempotent() -> None:
    values = np.array([0.1, -2.5e-8, 1234.5678, 3.0e38, -0.0])
    once = wire_float32(values)
    assert once.dtype == np.float64
    assert np.array_equal(once, values.astype(np.float32).astype(np.float64))
    assert np.array_equal(wire_float32(once), once)
    assert wire_float32(0.1) == float(np.float32(0.1))


def test_ten_hz_stamps_arrive_as_milliseconds() -> None:
    vehicle, guidance = codecs()
    state = VehicleState(3 * 0.1, np.zeros(2), np.zeros(2), 1.0, 0.5)  # 0.30000000000000004
    assembler = Assembler()
    results = [assembler.feed(guidance.decode(f)) for f in vehicle.encode(state)]
    whole = results[-1]
    assert isinstance(whole, VehicleState)
    assert whole.time_s == 0.3 == wire_time_s(state.time_s)


@pytest.mark.parametrize(
    ("message", "reason"),
    [
        (VehicleState(1.0, np.array([np.nan, 0.0]), np.zeros(2), 1.0, 1.0), "non_finite"),
        (VehicleState(1.0, np.array([1e39, 0.0]), np.zeros(2), 1.0, 1.0), "out_of_range"),
        (VehicleState(-1.0, np.zeros(2), np.zeros(2), 1.0, 1.0), "out_of_range"),
        (VehicleState(5e6, np.zeros(2), np.zeros(2), 1.0, 1.0), "out_of_range"),
        (VehicleState(1.0, np.zeros(3), np.zeros(2), 1.0, 1.0), "bad_shape"),
        (Setpoint(1.0, np.array([0.0, np.inf])), "non_finite"),
        (replace(ANNOUNCEMENT, dt_s=float("nan")), "non_finite"),
        (StatusText(9, "bad severity"), "out_of_range"),
        (GuidanceDiagnostics(1.0, 0.0, -1), "out_of_range"),
    ],
)
def test_encode_refuses_what_the_wire_cannot_carry(message: object, reason: str) -> None:
    with pytest.raises(EncodeError) as err:
        Codec(*VEHICLE).encode(message)  # type: ignore[arg-type]
    assert err.value.reason == reason


def test_assembler_pairs_by_stamp_and_bounds_memory() -> None:
    vehicle, guidance = codecs()
    assembler = Assembler(max_pending=2)
    states = [VehicleState(k * 0.1, np.full(2, k), np.zeros(2), 2.0, 1.0) for k in range(4)]
    frames = [vehicle.encode(s) for s in states]
    # Positions of 0..3 arrive first: only the two newest stamps are kept.
    for f in frames:
        assert assembler.feed(guidance.decode(f[0])) is None
    assert assembler.evicted == 2
    assert assembler.feed(guidance.decode(frames[0][1])) is None  # its partner was evicted...
    assert assembler.evicted == 3  # ...and, being older than 2 and 3, it is dropped at once
    whole = assembler.feed(guidance.decode(frames[3][1]))
    assert isinstance(whole, VehicleState)
    assert whole.r_m[0] == 3.0
    # Another source's halves never pair with this one's.
    other = Codec(2, 1).encode(states[2])
    assert assembler.feed(guidance.decode(other[1])) is None
    whole = assembler.feed(guidance.decode(frames[2][1]))
    assert isinstance(whole, VehicleState)
    assert whole.r_m[0] == 2.0
    # Non-part messages pass straight through.
    hb = Heartbeat(is_guidance=False, active=True)
    assert assembler.feed(guidance.decode(vehicle.encode(hb)[0])) == hb


def test_assembler_keeps_no_slot_for_a_source_whose_halves_paired() -> None:
    """A fleet larger than ``max_sources`` sending whole states evicts nothing."""
    assembler = Assembler(max_sources=4)
    guidance = Codec(250, 191)
    state = VehicleState(0.1, np.ones(2), np.zeros(2), 2.0, 1.0)
    for system_id in range(1, 21):
        position, mass = Codec(system_id, 1).encode(state)
        assert assembler.feed(guidance.decode(position)) is None
        assert isinstance(assembler.feed(guidance.decode(mass)), VehicleState)
    assert assembler.evicted == 0
