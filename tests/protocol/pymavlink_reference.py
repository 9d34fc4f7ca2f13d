"""The reference the codec's decoder is checked against: pymavlink's own ``MAVLink.decode``,
then the domain conversion the codec did on pymavlink's message objects before it had a
decode path of its own (``git log -p protocol/codec.py``: ``_to_domain``), kept here for the
tests only. Slow, and independent of :mod:`protocol.codec`'s tables."""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from hypothesis import strategies as st

from protocol.codec import (
    GUIDANCE_AUTOPILOT,
    GUIDANCE_MAV_TYPE,
    MAGIC_V1,
    VEHICLE_AUTOPILOT,
    VEHICLE_MAV_TYPE,
    MassPart,
    MissionPart,
    Other,
    PositionPart,
    VehiclePart,
)
from protocol.dialect.generated import pdg as mav
from protocol.messages import (
    Command,
    CommandAck,
    CommandRequest,
    CommandResult,
    GuidanceDiagnostics,
    Heartbeat,
    Setpoint,
    SetpointKind,
    StatusText,
)

_IGNORE_POSITION_VELOCITY = 0b111111
_IGNORE_AX_AZ = mav.POSITION_TARGET_TYPEMASK_AX_IGNORE | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
_COMMANDS = {int(c) for c in Command}
_RESULTS = {int(r) for r in CommandResult}


class Rejected(Exception):
    """The reference refuses the frame: ``reason`` is the codec's label for why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class Reference:
    """What the reference makes of one frame (the codec's :class:`~protocol.codec.Decoded`)."""

    system_id: int
    component_id: int
    seq: int
    signed: bool
    message: object


def parser(key: bytes | None) -> Any:
    """A pymavlink receiver: signatures checked by pymavlink itself when ``key`` is given."""
    receiver = mav.MAVLink(None)
    if key is not None:
        receiver.signing.secret_key = key  # no allow_unsigned_callback: unsigned is refused
    return receiver


def reference_decode(
    frame: bytes, system_id: int, component_id: int, key: bytes | None = None
) -> Reference:
    """Decode ``frame`` as a receiver ``system_id``/``component_id`` (signing with ``key``) with
    pymavlink; raises :class:`Rejected`. What pymavlink accepts but the codec refuses by
    policy (MAVLink 1, unknown incompat flags, unknown ids) is refused with the codec's label;
    everything else pymavlink refuses is ``"pymavlink"``."""
    if frame and frame[0] == MAGIC_V1:
        raise Rejected("mavlink1")
    try:
        msg = parser(key).decode(bytearray(frame))
    except (mav.MAVError, IndexError, struct.error) as exc:
        raise Rejected("pymavlink") from exc
    if frame[2] & ~mav.MAVLINK_IFLAG_SIGNED:
        raise Rejected("bad_flags")
    if isinstance(msg, mav.MAVLink_unknown):
        raise Rejected("unknown_message")
    header = msg.get_header()
    _check_addressed_to(msg, system_id, component_id)
    return Reference(
        header.srcSystem,
        header.srcComponent,
        header.seq,
        bool(header.incompat_flags & mav.MAVLINK_IFLAG_SIGNED),
        _to_domain(msg),
    )


def _check_addressed_to(msg: Any, system_id: int, component_id: int) -> None:
    system = getattr(msg, "target_system", 0)
    component = getattr(msg, "target_component", 0)
    if system not in (0, system_id) or component not in (0, component_id):
        raise Rejected("wrong_target")


def _finite(*values: float) -> None:
    if not all(math.isfinite(v) for v in values):
        raise Rejected("non_finite")


def _to_domain(msg: Any) -> object:
    name = msg.get_type()
    if name == "LOCAL_POSITION_NED":
        _finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        if msg.y != 0.0 or msg.vy != 0.0:
            raise Rejected("out_of_plane")
        return PositionPart(
            msg.time_boot_ms,
            np.array([msg.x, -msg.z], dtype=np.float64),
            np.array([msg.vx, -msg.vz], dtype=np.float64),
        )
    if name == "PDG_MASS":
        _finite(msg.mass_kg, msg.propellant_kg)
        return MassPart(msg.time_boot_ms, float(msg.mass_kg), float(msg.propellant_kg))
    if name == "PDG_VEHICLE":
        part = VehiclePart(
            msg.wet_mass_kg, msg.dry_mass_kg, msg.exhaust_velocity_m_s, msg.fx_max_n, msg.fz_max_n
        )
        _finite(*vars(part).values())
        return part
    if name == "PDG_MISSION":
        mission = MissionPart(
            msg.tf_s, msg.zf_m, msg.glide_slope_rad, msg.gravity_m_s2, msg.target_x_m, msg.dt_s
        )
        _finite(*vars(mission).values())
        return mission
    if name == "SET_POSITION_TARGET_LOCAL_NED":
        if msg.coordinate_frame != mav.MAV_FRAME_LOCAL_NED:
            raise Rejected("unsupported_setpoint")
        mask = msg.type_mask
        if mask & _IGNORE_POSITION_VELOCITY != _IGNORE_POSITION_VELOCITY or mask & _IGNORE_AX_AZ:
            raise Rejected("unsupported_setpoint")
        _finite(msg.afx, msg.afy, msg.afz)
        if msg.afy != 0.0:
            raise Rejected("out_of_plane")
        force = mask & mav.POSITION_TARGET_TYPEMASK_FORCE_SET
        kind = SetpointKind.FORCE if force else SetpointKind.ACCELERATION
        return Setpoint(msg.time_boot_ms / 1000.0, np.array([msg.afx, -msg.afz]), kind)
    if name == "HEARTBEAT":
        active = msg.system_status == mav.MAV_STATE_ACTIVE
        if msg.type == GUIDANCE_MAV_TYPE and msg.autopilot == GUIDANCE_AUTOPILOT:
            return Heartbeat(is_guidance=True, active=active)
        if msg.type == VEHICLE_MAV_TYPE and msg.autopilot == VEHICLE_AUTOPILOT:
            return Heartbeat(is_guidance=False, active=active)
    elif name == "COMMAND_LONG":
        if msg.command in _COMMANDS:
            command = Command(msg.command)
            modelled = not (
                (command is Command.ABORT and not msg.param1 > 0.5)
                or (
                    command is Command.REQUEST_ANNOUNCEMENT
                    and msg.param1 != mav.MAVLINK_MSG_ID_PDG_VEHICLE
                )
            )
            if modelled:
                return CommandRequest(command, msg.target_system)
    elif name == "COMMAND_ACK":
        if msg.command in _COMMANDS and msg.result in _RESULTS:
            return CommandAck(Command(msg.command), CommandResult(msg.result))
    elif name == "STATUSTEXT":  # the raw bytes as UTF-8, not pymavlink's ASCII
        return StatusText(
            msg.severity, msg._text_raw.split(b"\x00", 1)[0].decode("utf-8", "replace")
        )
    elif name == "PDG_GUIDANCE_DIAG":
        return GuidanceDiagnostics(
            msg.time_boot_ms / 1000.0, float(msg.residual), msg.rejected_total
        )
    fields = msg.to_dict()
    fields.pop("mavpackettype", None)
    return Other(name, msg.get_msgId(), fields)


# --- comparing what the two decoders give -----------------------------------------------------


def canonical(value: object) -> object:
    """``value`` with every float as its bits (NaN equals NaN, 0.0 differs from -0.0), arrays
    as their dtype and bits, dataclasses and mappings field by field: for ``==``."""
    if isinstance(value, float):
        return ("float", struct.pack("<d", value))
    if isinstance(value, np.ndarray):
        return ("array", str(value.dtype), value.shape, value.tobytes())
    if isinstance(value, dict):
        return ("dict", tuple((k, canonical(v)) for k, v in value.items()))
    if isinstance(value, list | tuple):
        return (type(value).__name__, tuple(canonical(v) for v in value))
    if hasattr(value, "__dataclass_fields__"):
        return (
            type(value).__name__,
            tuple((f, canonical(getattr(value, f))) for f in value.__dataclass_fields__),
        )
    return (type(value).__name__, value)


# --- random messages of every type, packed by pymavlink ---------------------------------------

_INTEGER_RANGES = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}
INTERESTING: dict[tuple[str, str], list[Any]] = {
    ("HEARTBEAT", "type"): [GUIDANCE_MAV_TYPE, VEHICLE_MAV_TYPE],
    ("HEARTBEAT", "autopilot"): [GUIDANCE_AUTOPILOT, VEHICLE_AUTOPILOT],
    ("HEARTBEAT", "system_status"): [mav.MAV_STATE_ACTIVE, mav.MAV_STATE_STANDBY],
    ("COMMAND_LONG", "command"): sorted(_COMMANDS),
    ("COMMAND_LONG", "param1"): [0.0, 0.5, 1.0, float(mav.MAVLINK_MSG_ID_PDG_VEHICLE)],
    ("COMMAND_ACK", "command"): sorted(_COMMANDS),
    ("COMMAND_ACK", "result"): sorted(_RESULTS),
    ("SET_POSITION_TARGET_LOCAL_NED", "coordinate_frame"): [mav.MAV_FRAME_LOCAL_NED],
    ("SET_POSITION_TARGET_LOCAL_NED", "type_mask"): [3647, 3135, 3583, 3071],
    ("SET_POSITION_TARGET_LOCAL_NED", "afy"): [0.0],
    ("LOCAL_POSITION_NED", "y"): [0.0],
    ("LOCAL_POSITION_NED", "vy"): [0.0],
}
"""Values the domain conversion looks for, drawn often so that its every branch is reached."""
TARGETS = ([0, 1], [0, 1], [2, 255])
"""target_system/target_component values: broadcast or the receiver (1/1) twice as often as
another system or component."""


def wire_formats(msg_type: Any) -> dict[str, tuple[int, str]]:
    """Each field's ``struct`` count and code, by name (``16s``: 16 bytes; ``8B``: 8 items)."""
    codes = re.findall(r"(\d*)([a-zA-Z?])", msg_type.unpacker.format.lstrip("<"))
    names = msg_type.ordered_fieldnames
    assert len(codes) == len(names), msg_type.msgname
    return {n: (int(count or 1), code) for n, (count, code) in zip(names, codes, strict=True)}


def _scalar(kind: str, interesting: list[Any]) -> st.SearchStrategy[Any]:
    if kind == "float":
        base: st.SearchStrategy[Any] = st.floats(width=32)
    elif kind == "double":
        base = st.floats()
    else:
        low, high = _INTEGER_RANGES[kind]
        base = st.integers(low, high)
    zero = st.just(0.0 if kind in ("float", "double") else 0)
    if interesting:  # three times in five
        return st.one_of(*[st.sampled_from(interesting)] * 3, zero, base)
    return st.one_of(zero, base)


def field_values(msg_type: Any) -> st.SearchStrategy[list[Any]]:
    """Declared-order arguments for ``msg_type(...)``: any value each field can carry, zeros
    often (the wire trims trailing zero bytes), and the values in :data:`INTERESTING`."""
    formats = wire_formats(msg_type)
    strategies = []
    for name, kind in zip(msg_type.fieldnames, msg_type.fieldtypes, strict=True):
        count, code = formats[name]
        interesting = INTERESTING.get((msg_type.msgname, name), [])
        if name in ("target_system", "target_component"):  # mostly for the receiver
            strategies.append(st.one_of(*(st.sampled_from(t) for t in TARGETS)))
            continue
        if code == "s":  # a char array: any bytes, NULs and non-ASCII included
            strategies.append(
                st.one_of(st.binary(max_size=count), st.text(max_size=count).map(_utf8(count)))
            )
        elif count > 1:
            strategies.append(st.lists(_scalar(kind, []), min_size=count, max_size=count))
        else:
            strategies.append(_scalar(kind, interesting))
    return st.tuples(*strategies).map(list)


def _utf8(limit: int) -> Callable[[str], bytes]:
    return lambda text: text.encode("utf-8")[:limit]


def pymavlink_sender(system_id: int, component_id: int, key: bytes | None, timestamp: int) -> Any:
    """A pymavlink packer, signing with ``key`` (from ``timestamp``) when given."""
    sender = mav.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    if key is not None:
        sender.signing.secret_key = key
        sender.signing.link_id = 3
        sender.signing.sign_outgoing = True
        sender.signing.timestamp = timestamp
    return sender


def fix_crc(frame: bytearray) -> None:
    """Recompute a frame's CRC after its header or payload was edited (known ids only)."""
    n = frame[1]
    extra = mav.mavlink_map[frame[7] | (frame[8] << 8) | (frame[9] << 16)].crc_extra
    crc = mav.x25crc(bytes(frame[1 : 10 + n]))
    crc.accumulate(bytes((extra,)))
    struct.pack_into("<H", frame, 10 + n, crc.crc)
