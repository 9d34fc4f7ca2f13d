"""The codec packs the per-sample messages (state halves, setpoints) itself; the bytes must be
exactly what pymavlink's own packing writes, signed or not, frame after frame (sequence numbers
and signing timestamps included)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.codec import SETPOINT_TYPE_MASK_ACCELERATION, SETPOINT_TYPE_MASK_FORCE, Codec
from protocol.dialect.generated import pdg as mav
from protocol.messages import Setpoint, SetpointKind, VehicleState
from protocol.signing import Signing
from tests.protocol.conftest import raw_setpoint, setpoints, vehicle_states

pytestmark = pytest.mark.timeout(60)

KEY = bytes(range(32))


def codec_pair(signed: bool) -> tuple[Codec, Codec]:
    """Two codecs in the same state: same ids, same signing clock (fixed), seq 0."""

    def make() -> Codec:
        signing = Signing(KEY, 7, clock=lambda: 1.8e9) if signed else None
        return Codec(42, 3, signing)

    return make(), make()


def by_pymavlink(codec: Codec, message: VehicleState | Setpoint, target: int) -> list[bytes]:
    """The same frames through pymavlink's message classes (``encode_raw``)."""
    if isinstance(message, VehicleState):
        [x, z], [vx, vz] = message.r_m.tolist(), message.v_m_s.tolist()
        ms = round(message.time_s * 1000)
        return [
            codec.encode_raw(
                "LOCAL_POSITION_NED", time_boot_ms=ms, x=x, y=0.0, z=-z, vx=vx, vy=0.0, vz=-vz
            ),
            codec.encode_raw(
                "PDG_MASS",
                time_boot_ms=ms,
                mass_kg=message.mass_kg,
                propellant_kg=message.propellant_kg,
            ),
        ]
    fx, fz = message.value.tolist()
    mask = SETPOINT_TYPE_MASK_FORCE
    if message.kind is SetpointKind.ACCELERATION:
        mask = SETPOINT_TYPE_MASK_ACCELERATION
    return [
        raw_setpoint(
            codec,
            time_boot_ms=round(message.time_s * 1000),
            target_system=target,
            target_component=0,
            frame=mav.MAV_FRAME_LOCAL_NED,
            mask=mask,
            afx=fx,
            afy=0.0,
            afz=-fz,
        )
    ]


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.one_of(vehicle_states, setpoints), min_size=1, max_size=6),
    st.booleans(),
    st.integers(0, 255),
)
def test_fast_frames_are_pymavlinks_bytes(
    messages: list[VehicleState | Setpoint], signed: bool, target: int
) -> None:
    fast, reference = codec_pair(signed)
    for message in messages:
        assert fast.encode(message, target_system=target) == by_pymavlink(
            reference, message, target
        )


def test_sequence_numbers_wrap_as_pymavlinks() -> None:
    fast, reference = codec_pair(True)
    state = VehicleState(1.0, np.array([1.0, 2.0]), np.array([0.0, -1.0]), 1000.0, 100.0)
    for _ in range(130):  # 260 frames: the sequence number passes 255
        assert fast.encode(state) == by_pymavlink(reference, state, 0)
    assert fast.encode(state)[0][4] == 260 % 256
