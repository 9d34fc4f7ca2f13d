"""Shared helpers for the protocol tests: free loopback ports, domain-message strategies and
raw SET_POSITION_TARGET_LOCAL_NED frames."""

from __future__ import annotations

import socket

import numpy as np
from hypothesis import strategies as st

from protocol.codec import Codec
from protocol.messages import (
    Announcement,
    Command,
    CommandAck,
    CommandRequest,
    CommandResult,
    GuidanceDiagnostics,
    Heartbeat,
    Setpoint,
    SetpointKind,
    StatusText,
    VehicleState,
)

F32_MAX = float(np.finfo(np.float32).max)


def raw_setpoint(
    codec: Codec,
    *,
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    frame: int,
    mask: int,
    afx: float,
    afy: float,
    afz: float,
) -> bytes:
    """SET_POSITION_TARGET_LOCAL_NED through pymavlink's message class, every other field 0."""
    return codec.encode_raw(
        "SET_POSITION_TARGET_LOCAL_NED",
        time_boot_ms=time_boot_ms,
        target_system=target_system,
        target_component=target_component,
        coordinate_frame=frame,
        type_mask=mask,
        x=0.0,
        y=0.0,
        z=0.0,
        vx=0.0,
        vy=0.0,
        vz=0.0,
        afx=afx,
        afy=afy,
        afz=afz,
        yaw=0.0,
        yaw_rate=0.0,
    )


def free_tcp_port() -> int:
    """A loopback TCP port that was free a moment ago (bind port 0, then release)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# Finite values that float32 can hold (anything beyond overflows and is refused on encode).
f32_value = st.one_of(
    st.floats(-1e7, 1e7, allow_nan=False),
    st.floats(-F32_MAX, F32_MAX, allow_nan=False),
    st.sampled_from([0.0, -0.0, 1e-45, -1e-45, 0.1, 1.0 / 3.0]),
)
f64_value = st.floats(allow_nan=False, allow_infinity=False)
time_s = st.one_of(
    st.floats(0.0, 4.2e6, allow_nan=False),  # uint32 ms reaches 4.29e6 s
    st.integers(0, 100_000).map(lambda k: k * 0.1),  # a 10 Hz loop's stamps
)
plane = st.tuples(f32_value, f32_value).map(lambda t: np.array(t, dtype=np.float64))

vehicle_states = st.builds(
    VehicleState, time_s, plane, plane, st.floats(0.0, 1e6), st.floats(0.0, 1e6)
)
setpoints = st.builds(Setpoint, time_s, plane, st.sampled_from(SetpointKind))
announcements = st.builds(Announcement, *([f64_value] * 11))
heartbeats = st.builds(Heartbeat, st.booleans(), st.booleans())
command_requests = st.builds(CommandRequest, st.sampled_from(Command), st.integers(1, 255))
command_acks = st.builds(CommandAck, st.sampled_from(Command), st.sampled_from(CommandResult))
status_texts = st.builds(
    StatusText,
    st.integers(0, 7),
    st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=80),
)
diagnostics = st.builds(
    GuidanceDiagnostics,
    time_s,
    st.floats(width=32) | st.floats(-1e6, 1e6),
    st.integers(0, 2**32 - 1),
)
