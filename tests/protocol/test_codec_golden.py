"""Golden MAVLink bytes: fixed messages, fixed ids, no signing, a fresh codec (seq from 0).

If these change, the wire format changed: every deployed peer must change with it.
"""

from __future__ import annotations

import numpy as np
import pytest

from protocol.codec import Assembler, Codec
from protocol.messages import Announcement, Setpoint, SetpointKind, VehicleState

pytestmark = pytest.mark.timeout(30)

STATE = VehicleState(12.3, np.array([-1500.25, 2400.5]), np.array([55.0, -75.125]), 1890.5, 385.25)
STATE_FRAMES = [
    # LOCAL_POSITION_NED (32) from 1/1: t = 12300 ms, x = -1500.25, z = -2400.5, vz = 75.125
    "fd1c00000001012000000c3000000088bbc400000000000816c500005c4200000000004096421060",
    # PDG_MASS (52500): t = 12300 ms, 1890.5 kg, 385.25 kg
    "fd0c000001010114cd000c3000000050ec4400a0c0430317",
]

SETPOINT = Setpoint(12.3, np.array([-2200.0, 14500.5]), SetpointKind.FORCE)
SETPOINT_FRAMES = [
    # SET_POSITION_TARGET_LOCAL_NED (84) from 245/190 to 1/1: afx = -2200, afz = -14500.5,
    # type_mask 3647 (FORCE), MAV_FRAME_LOCAL_NED
    "fd35000000f5be5400000c3000000000000000000000000000000000000000000000000000000080"
    "09c500000000009262c600000000000000003f0e0101013e05",
]

ANNOUNCEMENT = Announcement(
    wet_mass_kg=1905.0,
    dry_mass_kg=1505.0,
    exhaust_velocity_m_s=2000.0,
    fx_max_n=4000.0,
    fz_max_n=16000.0,
    tf_s=40.0,
    zf_m=0.0,
    glide_slope_rad=0.3,
    gravity_m_s2=3.71,
    target_x_m=0.0,
    dt_s=0.1,
)
ANNOUNCEMENT_FRAMES = [
    # PDG_VEHICLE (52501), doubles
    "fd28000000010115cd000000000000c49d4000000000008497400000000000409f40000000000040af4000"
    "0000000040cf4076a3",
    # PDG_MISSION (52502), doubles
    "fd30000001010116cd0000000000000044400000000000000000333333333333d33fae47e17a14ae0d4000"
    "000000000000009a9999999999b93f2b77",
]


def test_vehicle_state_golden_bytes() -> None:
    assert [f.hex() for f in Codec(1, 1).encode(STATE)] == STATE_FRAMES
    assembler = Assembler()
    decoder = Codec(245, 190)
    out = [assembler.feed(decoder.decode(bytes.fromhex(h))) for h in STATE_FRAMES]
    got = out[-1]
    assert isinstance(got, VehicleState)
    assert got.time_s == 12.3
    assert np.array_equal(got.r_m, STATE.r_m)
    assert np.array_equal(got.v_m_s, STATE.v_m_s)
    assert (got.mass_kg, got.propellant_kg) == (STATE.mass_kg, STATE.propellant_kg)


def test_setpoint_golden_bytes() -> None:
    frames = Codec(245, 190).encode(SETPOINT, target_system=1, target_component=1)
    assert [f.hex() for f in frames] == SETPOINT_FRAMES
    decoded = Codec(1, 1).decode(bytes.fromhex(SETPOINT_FRAMES[0]))
    assert (decoded.system_id, decoded.component_id) == (245, 190)
    got = decoded.message
    assert isinstance(got, Setpoint)
    assert got.time_s == 12.3
    assert got.kind is SetpointKind.FORCE
    assert np.array_equal(got.value, SETPOINT.value)


def test_announcement_golden_bytes() -> None:
    assert [f.hex() for f in Codec(1, 1).encode(ANNOUNCEMENT)] == ANNOUNCEMENT_FRAMES
    assembler = Assembler()
    decoder = Codec(245, 190)
    out = [assembler.feed(decoder.decode(bytes.fromhex(h))) for h in ANNOUNCEMENT_FRAMES]
    assert out == [None, ANNOUNCEMENT]
