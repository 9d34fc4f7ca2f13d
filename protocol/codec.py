"""The codec between domain messages and MAVLink 2 frames: the one place frames and units change.

Frames. Inside: the paper's 2-D frame, x downrange, z up. On the wire: NED with
north = x, east = 0, down = -z, for positions, velocities and forces alike
(``afx = Fx``, ``afy = 0``, ``afz = -Fz``). A frame with a non-zero east component is rejected
(``"out_of_plane"``): it cannot be represented inside.

Resolution. LOCAL_POSITION_NED, PDG_MASS and SET_POSITION_TARGET_LOCAL_NED carry float32 values
and a millisecond stamp; PDG_VEHICLE and PDG_MISSION carry doubles. ``decode(encode(m))``
equals :func:`wire_state` / :func:`wire_setpoint` of ``m`` exactly, so an in-process loop that
applies those helpers reproduces a lockstep SITL run bit for bit.

Decoding is per frame (:func:`split_frames` cuts a payload into its frames): anything but one
whole frame (short, long, garbage) is rejected with a :class:`DecodeError` whose ``reason`` is
a stable label. No exception other than :class:`DecodeError` leaves :meth:`Codec.decode`. It
reads every message of the dialect itself, as pymavlink's ``MAVLink.decode`` reads it (the
payload unpacked with its trailing zeros restored, CRC-16/MCRF4XX in compiled code via
:func:`x25_crc`), straight into the domain types, with no pymavlink message object (measured
against the pymavlink path: a state's two frames 1.5 times faster, a setpoint twice, the other
messages 2.5 to 4 times); ``tests/protocol/test_codec_decode_parity.py`` compares the two frame
by frame for every message type, and on hostile frames.

Ground tools. Messages the runtimes do not model decode to :class:`Other`, and
:meth:`Codec.encode_raw`, :meth:`Codec.encode_param_value`, :meth:`Codec.encode_sys_status` and
:meth:`Codec.encode_position` produce what a ground tool expects to see.

A :class:`Codec` is not thread-safe: use one per thread, or lock around it.
"""

from __future__ import annotations

import binascii
import dataclasses
import functools
import math
import operator
import struct
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any, overload

import numpy as np

from protocol.dialect.generated import pdg as mav
from protocol.errors import DecodeError, EncodeError
from protocol.keystore import Keystore, VehicleKey
from protocol.messages import (
    Announcement,
    Array,
    Command,
    CommandAck,
    CommandRequest,
    CommandResult,
    GuidanceDiagnostics,
    Heartbeat,
    Message,
    Setpoint,
    SetpointKind,
    StatusText,
    VehicleState,
)
from protocol.signing import SIGNATURE_BLOCK_LEN, SignatureChecker, Signing

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
HEADER_LEN = 10
CRC_LEN = 2
MIN_FRAME_LEN = HEADER_LEN + CRC_LEN
IFLAG_SIGNED = 0x01
STATUSTEXT_MAX_BYTES = 50
PARAM_ID_MAX_BYTES = 16

VEHICLE_MAV_TYPE = mav.MAV_TYPE_ROCKET
VEHICLE_AUTOPILOT = mav.MAV_AUTOPILOT_GENERIC
GUIDANCE_MAV_TYPE = mav.MAV_TYPE_ONBOARD_CONTROLLER
GUIDANCE_AUTOPILOT = mav.MAV_AUTOPILOT_INVALID
ACTIVE_BASE_MODE = mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_GUIDED_ENABLED

_IGNORE_POSITION_VELOCITY = (
    mav.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
_IGNORE_AX_AZ = mav.POSITION_TARGET_TYPEMASK_AX_IGNORE | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
SETPOINT_TYPE_MASK_ACCELERATION = (
    _IGNORE_POSITION_VELOCITY
    | mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
"""type_mask of an acceleration setpoint (3135): position, velocity, yaw and yaw rate ignored."""
SETPOINT_TYPE_MASK_FORCE = SETPOINT_TYPE_MASK_ACCELERATION | mav.POSITION_TARGET_TYPEMASK_FORCE_SET
"""type_mask of a force setpoint (3647): the acceleration mask plus the FORCE bit (512)."""

_UINT32_MAX = 2**32 - 1
_F32 = struct.Struct("<f")


# --- wire resolution --------------------------------------------------------------------------


@overload
def wire_float32(x: float) -> float: ...
@overload
def wire_float32(x: Array) -> Array: ...
def wire_float32(x: float | Array) -> float | Array:
    """``x`` rounded to the nearest float32 (as float64): what a float32 wire field carries.

    Values beyond the float32 range become ``inf``, which the codec refuses to encode.
    """
    if isinstance(x, np.ndarray):
        with np.errstate(over="ignore"):
            return np.asarray(x, dtype=np.float64).astype(np.float32).astype(np.float64)
    try:  # the same C cast as numpy's, without its error-state context: this runs per field
        return float(_F32.unpack(_F32.pack(x))[0])
    except OverflowError:  # beyond float32: numpy gives inf
        return math.inf if x > 0 else -math.inf


def time_ms(time_s: float) -> int:
    """The wire stamp of sim time ``time_s``: whole milliseconds, ``round(time_s * 1000)``."""
    return round(time_s * 1000.0)


def wire_time_s(time_s: float) -> float:
    """Sim time as it arrives: ``time_ms(time_s) / 1000``."""
    return time_ms(time_s) / 1000.0


def wire_state(state: VehicleState) -> VehicleState:
    """``state`` at wire resolution: what ``decode(encode(state))`` assembles to."""
    return VehicleState(
        wire_time_s(state.time_s),
        wire_float32(np.asarray(state.r_m, dtype=np.float64)),
        wire_float32(np.asarray(state.v_m_s, dtype=np.float64)),
        wire_float32(float(state.mass_kg)),
        wire_float32(float(state.propellant_kg)),
    )


def wire_setpoint(setpoint: Setpoint) -> Setpoint:
    """``setpoint`` at wire resolution: what ``decode(encode(setpoint))`` gives."""
    return Setpoint(
        wire_time_s(setpoint.time_s),
        wire_float32(np.asarray(setpoint.value, dtype=np.float64)),
        setpoint.kind,
    )


# --- decoded types ----------------------------------------------------------------------------


@dataclass(frozen=True)
class PositionPart:
    """LOCAL_POSITION_NED in the internal frame: one half of a :class:`VehicleState`."""

    time_ms: int
    r_m: Array
    v_m_s: Array


@dataclass(frozen=True)
class MassPart:
    """PDG_MASS: the other half of a :class:`VehicleState`, with the same stamp."""

    time_ms: int
    mass_kg: float
    propellant_kg: float


@dataclass(frozen=True)
class VehiclePart:
    """PDG_VEHICLE: the limits half of an :class:`Announcement`."""

    wet_mass_kg: float
    dry_mass_kg: float
    exhaust_velocity_m_s: float
    fx_max_n: float
    fz_max_n: float


@dataclass(frozen=True)
class MissionPart:
    """PDG_MISSION: the mission half of an :class:`Announcement`."""

    tf_s: float
    zf_m: float
    glide_slope_rad: float
    gravity_m_s2: float
    target_x_m: float
    dt_s: float


@dataclass(frozen=True)
class Other:
    """A valid MAVLink message the runtimes do not model (e.g. a ground tool's PARAM_REQUEST_LIST).

    ``fields`` is pymavlink's view of the payload (char arrays as ``str``).
    """

    name: str
    msg_id: int
    fields: Mapping[str, Any]


Part = PositionPart | MassPart | VehiclePart | MissionPart
Incoming = Message | Other
"""What :class:`Assembler` hands on: a whole domain message, or an :class:`Other`."""


@dataclass(frozen=True)
class Decoded:
    """One decoded frame: who sent it (MAVLink system/component id) and what it says."""

    system_id: int
    component_id: int
    message: Incoming | Part
    seq: int = 0
    signed: bool = False


# --- the codec --------------------------------------------------------------------------------


class _FrameSink:
    """The file-like object the encoding MAVLink instance writes each packed frame into."""

    def __init__(self) -> None:
        self._frames: list[bytes] = []

    def write(self, data: bytes) -> None:
        self._frames.append(bytes(data))

    def take(self) -> bytes:
        if len(self._frames) != 1:
            raise EncodeError("internal", f"expected one packed frame, got {len(self._frames)}")
        return self._frames.pop()


def _check_id(name: str, value: int) -> int:
    if not isinstance(value, int) or not 1 <= value <= 255:
        raise ValueError(f"{name} {value!r} must be an int in 1..255")
    return value


def _check_target(name: str, value: int) -> int:
    if not isinstance(value, int) or not 0 <= value <= 255:
        raise EncodeError("out_of_range", f"{name} {value!r} must be in 0..255")
    return value


def _stamp(time_s: float) -> int:
    if not math.isfinite(time_s):
        raise EncodeError("non_finite", f"time_s {time_s!r}")
    ms = time_ms(time_s)
    if not 0 <= ms <= _UINT32_MAX:
        raise EncodeError("out_of_range", f"time_s {time_s!r} does not fit a uint32 ms stamp")
    return ms


def _f32(name: str, value: float) -> float:
    """A finite float32 value for the wire, or :class:`EncodeError`."""
    if not math.isfinite(value):
        raise EncodeError("non_finite", f"{name} = {value!r}")
    rounded = wire_float32(float(value))
    if not math.isfinite(rounded):
        raise EncodeError("out_of_range", f"{name} = {value!r} overflows float32")
    return rounded


def _plane(name: str, value: Array) -> tuple[float, float]:
    """A 2-vector (x downrange, z up) as finite float32 values."""
    vec = np.asarray(value, dtype=np.float64)
    if vec.shape != (2,):
        raise EncodeError("bad_shape", f"{name} has shape {vec.shape}, expected (2,)")
    return _f32(f"{name}[0]", float(vec[0])), _f32(f"{name}[1]", float(vec[1]))


def _f64(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise EncodeError("non_finite", f"{name} = {value!r}")
    return value


def _utf8_prefix(text: str, limit: int) -> bytes:
    """The longest prefix of ``text`` whose UTF-8 encoding fits ``limit`` bytes."""
    return text.encode("utf-8")[:limit].decode("utf-8", "ignore").encode("utf-8")


def split_frames(payload: bytes) -> list[bytes]:
    """The MAVLink 2 frames packed back to back in one transport payload (as MAVLink over UDP
    packs them), cut by the length each header declares. Whatever does not start with a whole
    v2 header, or runs short, is returned as one last piece for the decoder to reject."""
    frames, start, n = [], 0, len(payload)
    while start < n:
        if payload[start] != MAGIC_V2 or n - start < MIN_FRAME_LEN:
            frames.append(payload[start:])
            break
        length = HEADER_LEN + payload[start + 1] + CRC_LEN
        if payload[start + 2] & IFLAG_SIGNED:
            length += SIGNATURE_BLOCK_LEN
        frames.append(payload[start : start + length])
        start += length
    return frames


class Codec:
    """Encodes domain messages as MAVLink 2 frames from ``system_id``/``component_id``, and
    decodes frames addressed to it.

    ``signing``: when given, every outgoing frame is signed, and :meth:`decode` accepts only
    frames correctly signed with the same key, not ahead of the clock and newer than the last one
    of their stream (``"unsigned"``, ``"bad_signature"``, ``"future"``, ``"replay"``). Without
    it, frames are sent unsigned and signatures on received frames are not checked.

    ``keystore``: one key per vehicle (:mod:`protocol.keystore`), for the guidance service.
    Each frame is signed with the key of the vehicle it goes to, and checked with the key of the
    vehicle it comes from, each vehicle's streams apart; ``signing`` then only gives the link
    id, clock and windows (its key is not used). The vehicle is the ``peer`` given to
    :meth:`encode`/:meth:`decode` when the transport names its peers, else the frame's system
    id: ``"unknown_vehicle"`` when the store has none, ``"wrong_system"`` when a named vehicle's
    frame carries another system id.
    """

    def __init__(
        self,
        system_id: int,
        component_id: int,
        signing: Signing | None = None,
        keystore: Keystore | None = None,
    ) -> None:
        self.system_id = _check_id("system_id", system_id)
        self.component_id = _check_id("component_id", component_id)
        self.signing = signing
        self.keystore = keystore
        self._sink = _FrameSink()
        self._mav = mav.MAVLink(self._sink, srcSystem=system_id, srcComponent=component_id)
        self._tx = signing  # the outgoing frame's signing: per vehicle with a keystore
        if signing is not None:
            self._mav.signing.secret_key = signing.key
            self._mav.signing.link_id = signing.link_id
            self._mav.signing.sign_outgoing = True
        self._checker = SignatureChecker(signing) if signing is not None else None
        self._checkers: dict[str, tuple[VehicleKey, SignatureChecker]] = {}
        self._signings: dict[str, Signing] = {}

    # --- encoding -----------------------------------------------------------------------------

    def encode(
        self,
        message: Message,
        *,
        target_system: int = 0,
        target_component: int = 0,
        peer: str | None = None,
    ) -> list[bytes]:
        """The frames that carry ``message``, in sending order.

        VehicleState: LOCAL_POSITION_NED then PDG_MASS, both stamped ``round(time_s * 1000)`` ms,
        values in float32 (see :func:`wire_state`). Announcement: PDG_VEHICLE then PDG_MISSION,
        doubles. Setpoint: SET_POSITION_TARGET_LOCAL_NED, float32 (see :func:`wire_setpoint`).
        Every other message is one frame. Values the wire cannot carry raise
        :class:`EncodeError` (non-finite, float32 overflow, stamp outside uint32 ms).
        ``target_system``/``target_component`` address the frames that have target fields
        (SET_POSITION_TARGET_LOCAL_NED, COMMAND_LONG, COMMAND_ACK); 0 means broadcast. A
        :class:`CommandRequest` carries its own ``target_system``, which wins over a zero
        ``target_system``; a different non-zero one is an :class:`EncodeError`. With a keystore,
        ``peer`` (or else the target system) names the vehicle whose key signs the frames.
        """
        _check_target("target_system", target_system)
        _check_target("target_component", target_component)
        if isinstance(message, CommandRequest) and target_system == 0:
            self._select_tx(peer, message.target_system)
        else:
            self._select_tx(peer, target_system)
        m = self._mav
        if isinstance(message, VehicleState):
            return [self.encode_position(message), self._mass_frame(message)]
        if isinstance(message, Announcement):
            return [
                self._pack(
                    m.pdg_vehicle_encode(
                        _f64("wet_mass_kg", message.wet_mass_kg),
                        _f64("dry_mass_kg", message.dry_mass_kg),
                        _f64("exhaust_velocity_m_s", message.exhaust_velocity_m_s),
                        _f64("fx_max_n", message.fx_max_n),
                        _f64("fz_max_n", message.fz_max_n),
                    )
                ),
                self._pack(
                    m.pdg_mission_encode(
                        _f64("tf_s", message.tf_s),
                        _f64("zf_m", message.zf_m),
                        _f64("glide_slope_rad", message.glide_slope_rad),
                        _f64("gravity_m_s2", message.gravity_m_s2),
                        _f64("target_x_m", message.target_x_m),
                        _f64("dt_s", message.dt_s),
                    )
                ),
            ]
        if isinstance(message, Setpoint):
            return [self._setpoint_frame(message, target_system, target_component)]
        if isinstance(message, Heartbeat):
            if message.is_guidance:
                kind, autopilot = GUIDANCE_MAV_TYPE, GUIDANCE_AUTOPILOT
            else:
                kind, autopilot = VEHICLE_MAV_TYPE, VEHICLE_AUTOPILOT
            base_mode = ACTIVE_BASE_MODE if message.active else 0
            status = mav.MAV_STATE_ACTIVE if message.active else mav.MAV_STATE_STANDBY
            return [self._pack(m.heartbeat_encode(kind, autopilot, base_mode, 0, status, 3))]
        if isinstance(message, CommandRequest):
            return [self._pack(self._command_msg(message, target_system, target_component))]
        if isinstance(message, CommandAck):
            return [
                self._pack(
                    m.command_ack_encode(
                        int(message.command),
                        int(message.result),
                        0,
                        0,
                        target_system,
                        target_component,
                    )
                )
            ]
        if isinstance(message, StatusText):
            if not 0 <= message.severity <= 7:
                raise EncodeError("out_of_range", f"severity {message.severity} not in 0..7")
            text = _utf8_prefix(message.text, STATUSTEXT_MAX_BYTES)
            return [self._pack(m.statustext_encode(message.severity, text))]
        if isinstance(message, GuidanceDiagnostics):
            if not 0 <= message.rejected_total <= _UINT32_MAX:
                raise EncodeError("out_of_range", f"rejected_total {message.rejected_total}")
            return [
                self._pack(
                    m.pdg_guidance_diag_encode(
                        _stamp(message.time_s),
                        wire_float32(float(message.residual)),  # NaN/inf allowed: diagnostics
                        int(message.rejected_total),
                    )
                )
            ]
        raise EncodeError("unsupported", f"cannot encode {type(message).__name__}")

    def encode_position(self, state: VehicleState) -> bytes:
        """LOCAL_POSITION_NED alone (the first frame of ``encode(state)``), for ground tools."""
        self._select_tx(None, 0)
        x, z = _plane("r_m", state.r_m)
        vx, vz = _plane("v_m_s", state.v_m_s)
        return self._frame(
            mav.MAVLink_local_position_ned_message, (_stamp(state.time_s), x, 0.0, -z, vx, 0.0, -vz)
        )

    def encode_param_value(self, param_id: str, value: float, index: int, count: int) -> bytes:
        """PARAM_VALUE (REAL32) answering a ground tool's PARAM_REQUEST_LIST/READ."""
        name = param_id.encode("ascii", "replace")
        if not param_id.isascii() or not 1 <= len(name) <= PARAM_ID_MAX_BYTES:
            raise EncodeError("bad_param_id", f"{param_id!r}: 1..16 ASCII characters")
        self._select_tx(None, 0)
        return self._pack(
            self._mav.param_value_encode(
                name, _f32(param_id, value), mav.MAV_PARAM_TYPE_REAL32, count, index
            )
        )

    def encode_sys_status(self, *, battery_remaining_pct: int = -1) -> bytes:
        """SYS_STATUS with no sensors reported and unknown battery voltage/current."""
        unknown_voltage, unknown_current = 0xFFFF, -1
        counters = (0, 0, 0, 0, 0, 0)  # drop rate, comm errors, error counts 1..4
        self._select_tx(None, 0)
        return self._pack(
            self._mav.sys_status_encode(
                0, 0, 0, 0, unknown_voltage, unknown_current, battery_remaining_pct, *counters
            )
        )

    def encode_raw(self, name: str, /, **fields: Any) -> bytes:
        """Escape hatch: any message of the dialect by its MAVLink name, fields as pymavlink
        expects them (char arrays as ``bytes``, no frame conversion). For ground-tool traffic
        only; domain messages go through :meth:`encode`."""
        builder = getattr(self._mav, f"{name.lower()}_encode", None)
        if builder is None:
            raise EncodeError("unknown_message", name)
        try:
            message = builder(**fields)
        except TypeError as exc:
            raise EncodeError("bad_fields", f"{name}: {exc}") from None
        self._select_tx(None, 0)
        return self._pack(message)

    def _mass_frame(self, state: VehicleState) -> bytes:
        return self._frame(
            mav.MAVLink_pdg_mass_message,
            (
                _stamp(state.time_s),
                _f32("mass_kg", state.mass_kg),
                _f32("propellant_kg", state.propellant_kg),
            ),
        )

    def _setpoint_frame(self, sp: Setpoint, target_system: int, target_component: int) -> bytes:
        fx, fz = _plane("value", sp.value)
        if sp.kind is SetpointKind.FORCE:
            mask = SETPOINT_TYPE_MASK_FORCE
        elif sp.kind is SetpointKind.ACCELERATION:
            mask = SETPOINT_TYPE_MASK_ACCELERATION
        else:
            raise EncodeError("unsupported", f"setpoint kind {sp.kind!r}")
        return self._frame(
            mav.MAVLink_set_position_target_local_ned_message,
            (
                _stamp(sp.time_s),
                target_system,
                target_component,
                mav.MAV_FRAME_LOCAL_NED,
                mask,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                fx,
                0.0,
                -fz,
                0.0,
                0.0,
            ),
        )

    def _command_msg(self, cmd: CommandRequest, target_system: int, target_component: int) -> Any:
        system = _check_target("target_system", cmd.target_system)
        if target_system not in (0, system):
            raise EncodeError("target_conflict", f"{target_system} vs {system}")
        params = [0.0] * 7
        if cmd.command is Command.ABORT:
            params[0] = 1.0  # MAV_CMD_DO_FLIGHTTERMINATION: terminate when param1 > 0.5
        elif cmd.command is Command.REQUEST_ANNOUNCEMENT:
            params[0] = float(mav.MAVLINK_MSG_ID_PDG_VEHICLE)
        return self._mav.command_long_encode(system, target_component, int(cmd.command), 0, *params)

    def _select_tx(self, peer: str | None, target_system: int) -> None:
        """With a keystore, sign what is encoded next with the key of vehicle ``peer`` (or
        ``target_system``); an :class:`EncodeError` ``unknown_vehicle`` when it has none. One
        timestamp counter serves every vehicle: monotonic overall, so per stream too."""
        if self.keystore is None:
            return
        entry = self.keystore.entry_for(peer, target_system)
        if entry is None:
            raise EncodeError("unknown_vehicle", f"no key for {peer or target_system}")
        tx = self._signings.get(entry.name)
        if tx is None:
            base = self.signing or Signing(entry.key)
            tx = self._signings[entry.name] = replace(base, key=entry.key)
        self._tx = tx
        self._mav.signing.secret_key = tx.key
        self._mav.signing.sign_outgoing = True

    def _advance_signing_clock(self) -> None:
        tx = self._tx
        if tx is not None:
            # Outgoing timestamps are monotonic: pymavlink adds 1 per signed frame, and the
            # wall clock only ever moves the counter forward.
            self._mav.signing.timestamp = max(self._mav.signing.timestamp, tx.timestamp_now())

    def _pack(self, message: Any) -> bytes:
        self._advance_signing_clock()
        try:
            self._mav.send(message)
        except (struct.error, OverflowError, TypeError, ValueError) as exc:
            raise EncodeError("out_of_range", f"{message.get_type()}: {exc}") from None
        return self._sink.take()

    def _frame(self, msg_type: Any, fields: tuple[Any, ...]) -> bytes:
        """The frame ``self._mav.send(msg_type(*fields))`` writes (``fields`` in declared
        order), for the messages of every control sample: the same payload truncation, header,
        CRC, signature and sequence and timestamp counters, without building pymavlink's
        message object (a quarter of the cost of a state, measured). Messages without array
        fields only; tests compare it with :meth:`_pack` byte for byte."""
        self._advance_signing_clock()
        m = self._mav
        try:
            payload = msg_type.unpacker.pack(*(fields[i] for i in _declared_of_wire(msg_type)))
        except (struct.error, OverflowError, TypeError, ValueError) as exc:
            raise EncodeError("out_of_range", f"{msg_type.msgname}: {exc}") from None
        payload = payload.rstrip(b"\0") or payload[:1]  # MAVLink 2 drops trailing zeros
        tx = self._tx
        flags = IFLAG_SIGNED if tx is not None else 0  # as sign_outgoing
        msg_id = msg_type.id
        frame = _HEADER.pack(
            MAGIC_V2,
            len(payload),
            flags,
            0,
            m.seq,
            m.srcSystem,
            m.srcComponent,
            msg_id & 0xFFFF,
            msg_id >> 16,
        )
        frame += payload
        crc = x25_crc(frame[1:] + bytes((msg_type.crc_extra,)))
        frame += _CRC.pack(crc)
        if tx is not None:
            state = m.signing
            frame += _SIGN_BLOCK.pack(state.link_id, state.timestamp)[:7]
            frame += tx.signature(frame)
            state.timestamp += 1
        m.seq = (m.seq + 1) % 256
        return frame

    # --- decoding -----------------------------------------------------------------------------

    def decode(self, frame: bytes, peer: str | None = None) -> Decoded:
        """Decode exactly one whole MAVLink 2 frame; anything else is a :class:`DecodeError`.
        With a keystore, ``peer`` (or else the frame's system id) names the vehicle whose key
        checks it."""
        try:
            return self._decode(bytes(frame), peer)
        except DecodeError:
            raise
        except Exception as exc:  # hostile input: a label, never a crash
            raise DecodeError("malformed", f"{type(exc).__name__}: {exc}") from None

    def _decode(self, frame: bytes, peer: str | None = None) -> Decoded:
        """Header, length, message id, CRC and signature checks, then the message's own
        :class:`_Layout`: the payload unpacked with trailing zeros restored (as pymavlink's
        decode does it) and turned into the domain type directly, with no pymavlink message
        object. ``tests/protocol/test_codec_decode_parity.py`` checks it against pymavlink's
        decode, frame by frame."""
        n = len(frame)
        if n < MIN_FRAME_LEN or frame[0] != MAGIC_V2:
            raise _framing_error(frame)
        (_, payload_len, incompat, _, seq, system_id, component_id, id_low, id_high) = (
            _HEADER.unpack_from(frame)
        )
        if incompat & ~IFLAG_SIGNED:
            raise DecodeError("bad_flags", f"incompat_flags 0x{incompat:02x}")
        signed = incompat == IFLAG_SIGNED
        end = HEADER_LEN + payload_len
        expected = end + CRC_LEN + SIGNATURE_BLOCK_LEN if signed else end + CRC_LEN
        if n != expected:
            if n < expected:
                raise DecodeError("truncated", f"{n} of {expected} bytes")
            raise DecodeError("trailing_bytes", f"{n - expected} bytes after the frame")
        msg_id = id_low | (id_high << 16)
        layout = _LAYOUTS.get(msg_id)
        if layout is None:
            raise DecodeError("unknown_message", f"message id {msg_id}")
        if x25_crc(frame[1:end] + layout.crc_extra) != frame[end] | (frame[end + 1] << 8):
            raise DecodeError("bad_crc", f"message id {msg_id}")
        if self.keystore is not None:
            self._vehicle_checker(peer, system_id).check(frame, signed, system_id, component_id)
        elif self._checker is not None:
            self._checker.check(frame, signed, system_id, component_id)
        size = layout.size
        payload = frame[HEADER_LEN:end]
        if payload_len != size:  # MAVLink 2 trims trailing zeros (and ignores any excess)
            payload = payload[:size].ljust(size, b"\0")
        values = layout.unpack(payload)
        if layout.targets:
            self._check_addressed_to_me(layout, values)
        return Decoded(system_id, component_id, layout.convert(values), seq, signed)

    def _vehicle_checker(self, peer: str | None, system_id: int) -> SignatureChecker:
        """The signature state of the vehicle a frame comes from (see :meth:`decode`)."""
        assert self.keystore is not None
        name = peer if peer is not None else f"#{system_id}"
        known = self._checkers.get(name)
        if known is None:
            entry = self.keystore.entry_for(peer, system_id)
            if entry is None:
                raise DecodeError("unknown_vehicle", f"no key for {peer or system_id}")
            base = self.signing or Signing(entry.key)
            known = self._checkers[name] = (entry, SignatureChecker(replace(base, key=entry.key)))
        entry, checker = known
        if entry.system_id != system_id:
            raise DecodeError(
                "wrong_system", f"{entry.name} is system {entry.system_id}, not {system_id}"
            )
        return checker

    def _check_addressed_to_me(self, layout: _Layout, values: tuple[Any, ...]) -> None:
        system = values[layout.target_system] if layout.target_system >= 0 else 0
        component = values[layout.target_component] if layout.target_component >= 0 else 0
        if system not in (0, self.system_id) or component not in (0, self.component_id):
            raise DecodeError(
                "wrong_target",
                f"{layout.name} for {system}/{component}, I am "
                f"{self.system_id}/{self.component_id}",
            )


_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_SIGN_BLOCK = struct.Struct("<BQ")


@functools.cache
def _declared_of_wire(msg_type: Any) -> tuple[int, ...]:
    """For each wire position of ``msg_type``'s fields, the declared position it holds."""
    orders = msg_type.orders  # orders[declared] = wire position
    return tuple(orders.index(wire) for wire in range(len(orders)))


def _framing_error(frame: bytes) -> DecodeError:
    """Why a frame shorter than a header and CRC, or not starting with the v2 magic, fails."""
    if not frame:
        return DecodeError("truncated", "empty frame")
    if frame[0] == MAGIC_V1:
        return DecodeError("mavlink1", "MAVLink 1 frames are not accepted")
    if frame[0] != MAGIC_V2:
        return DecodeError("bad_magic", f"first byte 0x{frame[0]:02x}")
    return DecodeError("truncated", f"{len(frame)} bytes")


# --- the CRC ----------------------------------------------------------------------------------

_REVERSED_BITS = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def _x25_crc_by_crc_hqx(data: bytes) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 CRC) from the standard library's CRC-CCITT:
    ``binascii.crc_hqx`` has the same polynomial (0x1021) and initial value, but runs MSB
    first where MAVLink's CRC is reflected, so the bytes go in and the result comes out
    bit-reversed. The fallback where fastcrc is missing (pymavlink 2.4.41, which this
    project allows, does not require it); about twice fastcrc's cost."""
    crc = binascii.crc_hqx(data.translate(_REVERSED_BITS), 0xFFFF)
    return (_REVERSED_BITS[crc & 0xFF] << 8) | _REVERSED_BITS[crc >> 8]


def _fastest_x25_crc() -> Callable[[bytes], int]:
    try:
        from fastcrc.crc16 import mcrf4xx  # compiled; its default initial value is 0xFFFF
    except ImportError:  # pragma: no cover - an older pymavlink, without fastcrc
        return _x25_crc_by_crc_hqx
    return mcrf4xx


x25_crc = _fastest_x25_crc()
"""``x25_crc(data)``: MAVLink's CRC-16/MCRF4XX of ``data`` (initial value 0xFFFF), as pymavlink's
``x25crc(data).crc`` but without its per-call object."""


# --- per message type: how its payload becomes a domain message -------------------------------

Values = tuple[Any, ...]
"""A payload unpacked by its message type's ``struct``: the fields in wire order."""


class _Layout:
    """What decoding needs of one message type, computed once from pymavlink's generated class:
    its CRC extra byte, payload size and ``struct`` unpacker, the wire positions of its target
    fields (-1: none), and ``convert``, which turns the unpacked fields into what
    :meth:`Codec.decode` returns (a domain message, a state or announcement half, or
    :class:`Other`), raising :class:`DecodeError` for content it refuses."""

    __slots__ = (
        "convert",
        "crc_extra",
        "msg_id",
        "msg_type",
        "name",
        "size",
        "target_component",
        "target_system",
        "targets",
        "unpack",
    )

    def __init__(self, msg_type: Any) -> None:
        self.msg_type = msg_type
        self.name: str = msg_type.msgname
        self.msg_id: int = msg_type.id
        self.crc_extra = bytes((msg_type.crc_extra,))
        self.size: int = msg_type.unpacker.size
        self.unpack: Callable[[bytes], Values] = msg_type.unpacker.unpack
        wire = _wire_positions(msg_type)
        self.target_system = wire.get("target_system", -1)
        self.target_component = wire.get("target_component", -1)
        self.targets = self.target_system >= 0 or self.target_component >= 0
        self.convert: Callable[[Values], Incoming | Part] = _other_converter(msg_type)


def _wire_positions(msg_type: Any) -> dict[str, int]:
    """Each field's position in the unpacked tuple (array fields: their first element)."""
    positions, at = {}, 0
    for name, length in zip(msg_type.ordered_fieldnames, msg_type.lengths, strict=True):
        positions[name] = at
        at += length
    return positions


def _other_converter(msg_type: Any) -> Callable[[Values], Other]:
    """:class:`Other` with pymavlink's view of the fields, the view ``msg.to_dict()`` gives after
    ``MAVLink.decode``: declared order; an array as a list; a char array as the ASCII text
    before its first NUL, undecodable bytes replaced (what the generated ``__init__`` does)."""
    name, msg_id = msg_type.msgname, msg_type.id
    wire = _wire_positions(msg_type)
    lengths = dict(zip(msg_type.ordered_fieldnames, msg_type.lengths, strict=True))
    kinds = dict(zip(msg_type.fieldnames, msg_type.fieldtypes, strict=True))
    fields: list[tuple[str, int, int, bool]] = [
        (field, wire[field], lengths[field], kinds[field] == "char")
        for field in msg_type.fieldnames
    ]
    if all(length == 1 and not char for _, _, length, char in fields):
        names = tuple(field for field, *_ in fields)
        positions = [at for _, at, _, _ in fields]
        pick = operator.itemgetter(*positions) if len(positions) > 1 else None

        def scalars(values: Values) -> Other:
            picked = pick(values) if pick is not None else [values[p] for p in positions]
            return Other(name, msg_id, dict(zip(names, picked, strict=True)))

        return scalars

    def general(values: Values) -> Other:
        out: dict[str, Any] = {}
        for field, at, length, char in fields:
            if char:
                out[field] = values[at].split(b"\0", 1)[0].decode("ascii", "replace")
            elif length == 1:
                out[field] = values[at]
            else:
                out[field] = list(values[at : at + length])
        return Other(name, msg_id, out)

    return general


def _picker(msg_type: Any, *names: str) -> Callable[[Values], Any]:
    """The named scalar fields of an unpacked payload, in the order named."""
    wire = _wire_positions(msg_type)
    return operator.itemgetter(*(wire[name] for name in names))


def _position_converter() -> Callable[[Values], PositionPart]:
    pick = _picker(
        mav.MAVLink_local_position_ned_message, "time_boot_ms", "x", "y", "z", "vx", "vy", "vz"
    )
    isfinite = math.isfinite

    def position(values: Values) -> PositionPart:
        time_boot_ms, x, y, z, vx, vy, vz = pick(values)
        if not isfinite(x + y + z + vx + vy + vz):  # float32 values: the sum cannot overflow
            raise DecodeError("non_finite", "LOCAL_POSITION_NED")
        if y != 0.0 or vy != 0.0:
            raise DecodeError("out_of_plane", f"LOCAL_POSITION_NED east {y}, {vy}")
        return PositionPart(time_boot_ms, np.array((x, -z)), np.array((vx, -vz)))

    return position


def _mass_converter() -> Callable[[Values], MassPart]:
    pick = _picker(mav.MAVLink_pdg_mass_message, "time_boot_ms", "mass_kg", "propellant_kg")
    isfinite = math.isfinite

    def mass(values: Values) -> MassPart:
        time_boot_ms, mass_kg, propellant_kg = pick(values)
        if not isfinite(mass_kg + propellant_kg):  # float32 values: cannot overflow
            raise DecodeError("non_finite", "PDG_MASS")
        return MassPart(time_boot_ms, mass_kg, propellant_kg)

    return mass


def _setpoint_converter() -> Callable[[Values], Setpoint]:
    name = "SET_POSITION_TARGET_LOCAL_NED"
    pick = _picker(
        mav.MAVLink_set_position_target_local_ned_message,
        "time_boot_ms",
        "coordinate_frame",
        "type_mask",
        "afx",
        "afy",
        "afz",
    )
    isfinite = math.isfinite
    force_bit = mav.POSITION_TARGET_TYPEMASK_FORCE_SET

    def setpoint(values: Values) -> Setpoint:
        time_boot_ms, frame, mask, afx, afy, afz = pick(values)
        if frame != mav.MAV_FRAME_LOCAL_NED:
            raise DecodeError("unsupported_setpoint", f"coordinate_frame {frame}")
        if mask & _IGNORE_POSITION_VELOCITY != _IGNORE_POSITION_VELOCITY or mask & _IGNORE_AX_AZ:
            raise DecodeError("unsupported_setpoint", f"type_mask {mask}: need afx/afz only")
        if not isfinite(afx + afy + afz):  # float32 values: the sum cannot overflow
            raise DecodeError("non_finite", name)
        if afy != 0.0:
            raise DecodeError("out_of_plane", f"{name} afy {afy}")
        kind = SetpointKind.FORCE if mask & force_bit else SetpointKind.ACCELERATION
        return Setpoint(time_boot_ms / 1000.0, np.array((afx, -afz)), kind)

    return setpoint


def _doubles_converter(
    msg_type: Any, part: type[VehiclePart] | type[MissionPart]
) -> Callable[[Values], VehiclePart | MissionPart]:
    """PDG_VEHICLE or PDG_MISSION: the part's fields are the message's, in the same order."""
    names = tuple(f.name for f in dataclasses.fields(part))
    pick = _picker(msg_type, *names)
    isfinite, msgname = math.isfinite, msg_type.msgname

    def doubles(values: Values) -> VehiclePart | MissionPart:
        picked = pick(values)
        if not all(isfinite(v) for v in picked):
            raise DecodeError("non_finite", msgname)
        return part(*picked)

    return doubles


def _heartbeat_converter() -> Callable[[Values], Heartbeat | Other]:
    msg_type = mav.MAVLink_heartbeat_message
    pick = _picker(msg_type, "type", "autopilot", "system_status")
    other = _other_converter(msg_type)
    guidance = (GUIDANCE_MAV_TYPE, GUIDANCE_AUTOPILOT)
    vehicle = (VEHICLE_MAV_TYPE, VEHICLE_AUTOPILOT)

    def heartbeat(values: Values) -> Heartbeat | Other:
        kind, autopilot, status = pick(values)
        if (kind, autopilot) == guidance:
            return Heartbeat(is_guidance=True, active=status == mav.MAV_STATE_ACTIVE)
        if (kind, autopilot) == vehicle:
            return Heartbeat(is_guidance=False, active=status == mav.MAV_STATE_ACTIVE)
        return other(values)  # a ground tool's

    return heartbeat


def _command_long_converter() -> Callable[[Values], CommandRequest | Other]:
    msg_type = mav.MAVLink_command_long_message
    pick = _picker(msg_type, "command", "param1", "target_system")
    other = _other_converter(msg_type)

    def command_long(values: Values) -> CommandRequest | Other:
        command, param1, target_system = pick(values)
        if command not in _COMMANDS:
            return other(values)
        modelled = Command(command)
        if modelled is Command.ABORT and not param1 > 0.5:
            return other(values)
        if modelled is Command.REQUEST_ANNOUNCEMENT and param1 != mav.MAVLINK_MSG_ID_PDG_VEHICLE:
            return other(values)
        return CommandRequest(modelled, target_system)

    return command_long


def _command_ack_converter() -> Callable[[Values], CommandAck | Other]:
    msg_type = mav.MAVLink_command_ack_message
    pick = _picker(msg_type, "command", "result")
    other = _other_converter(msg_type)

    def command_ack(values: Values) -> CommandAck | Other:
        command, result = pick(values)
        if command in _COMMANDS and result in _RESULTS:
            return CommandAck(Command(command), CommandResult(result))
        return other(values)

    return command_ack


def _statustext_converter() -> Callable[[Values], StatusText]:
    pick = _picker(mav.MAVLink_statustext_message, "severity", "text")

    def statustext(values: Values) -> StatusText:
        severity, raw = pick(values)
        # pymavlink decodes the text as ASCII; ours is UTF-8, cut at the first NUL.
        return StatusText(severity, raw.split(b"\0", 1)[0].decode("utf-8", "replace"))

    return statustext


def _diagnostics_converter() -> Callable[[Values], GuidanceDiagnostics]:
    pick = _picker(
        mav.MAVLink_pdg_guidance_diag_message, "time_boot_ms", "residual", "rejected_total"
    )

    def diagnostics(values: Values) -> GuidanceDiagnostics:
        time_boot_ms, residual, rejected_total = pick(values)
        return GuidanceDiagnostics(time_boot_ms / 1000.0, residual, rejected_total)

    return diagnostics


_COMMANDS = frozenset(int(c) for c in Command)
_RESULTS = frozenset(int(r) for r in CommandResult)


def _layouts() -> dict[int, _Layout]:
    """A :class:`_Layout` for every message of the dialect; the runtimes' messages convert
    straight to their domain types, the rest to :class:`Other`."""
    layouts = {msg_id: _Layout(msg_type) for msg_id, msg_type in mav.mavlink_map.items()}
    domain: dict[int, Callable[[Values], Incoming | Part]] = {
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _position_converter(),
        mav.MAVLINK_MSG_ID_PDG_MASS: _mass_converter(),
        mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: _setpoint_converter(),
        mav.MAVLINK_MSG_ID_PDG_VEHICLE: _doubles_converter(
            mav.MAVLink_pdg_vehicle_message, VehiclePart
        ),
        mav.MAVLINK_MSG_ID_PDG_MISSION: _doubles_converter(
            mav.MAVLink_pdg_mission_message, MissionPart
        ),
        mav.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat_converter(),
        mav.MAVLINK_MSG_ID_COMMAND_LONG: _command_long_converter(),
        mav.MAVLINK_MSG_ID_COMMAND_ACK: _command_ack_converter(),
        mav.MAVLINK_MSG_ID_STATUSTEXT: _statustext_converter(),
        mav.MAVLINK_MSG_ID_PDG_GUIDANCE_DIAG: _diagnostics_converter(),
    }
    for msg_id, convert in domain.items():
        layouts[msg_id].convert = convert
    return layouts


_LAYOUTS = _layouts()
DOMAIN_MESSAGE_IDS = frozenset(
    (
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mav.MAVLINK_MSG_ID_PDG_MASS,
        mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
        mav.MAVLINK_MSG_ID_PDG_VEHICLE,
        mav.MAVLINK_MSG_ID_PDG_MISSION,
        mav.MAVLINK_MSG_ID_HEARTBEAT,
        mav.MAVLINK_MSG_ID_COMMAND_LONG,
        mav.MAVLINK_MSG_ID_COMMAND_ACK,
        mav.MAVLINK_MSG_ID_STATUSTEXT,
        mav.MAVLINK_MSG_ID_PDG_GUIDANCE_DIAG,
    )
)
"""The messages that decode to a domain type (or a half of one) when they carry what the
runtimes model; every other message of the dialect decodes to :class:`Other`."""


# --- pairing halves ---------------------------------------------------------------------------


class Assembler:
    """Pairs the two halves of a state (by source and stamp) and of an announcement (by source).

    ``feed`` returns the whole :class:`VehicleState`/:class:`Announcement` once both halves of it
    have arrived, any other decoded message unchanged, and None while a half waits for its
    partner. A source is (system id, component id). Memory is bounded: at most ``max_pending``
    unpaired stamps per source (the oldest stamp is evicted first) and ``max_sources`` sources
    (least recently heard evicted first); ``evicted`` counts what was dropped that way. Pure:
    no I/O, no clock.
    """

    def __init__(self, max_pending: int = 4, max_sources: int = 64) -> None:
        if max_pending < 1 or max_sources < 1:
            raise ValueError("max_pending and max_sources must be >= 1")
        self.max_pending, self.max_sources = max_pending, max_sources
        self._states: OrderedDict[
            tuple[int, int], dict[int, tuple[PositionPart | None, MassPart | None]]
        ] = OrderedDict()
        self._announcements: OrderedDict[
            tuple[int, int], tuple[VehiclePart | None, MissionPart | None]
        ] = OrderedDict()
        self.evicted = 0

    def feed(self, decoded: Decoded) -> Incoming | None:
        msg = decoded.message
        source = (decoded.system_id, decoded.component_id)
        if isinstance(msg, PositionPart | MassPart):
            return self._feed_state(source, msg)
        if isinstance(msg, VehiclePart | MissionPart):
            return self._feed_announcement(source, msg)
        return msg

    def _feed_state(
        self, source: tuple[int, int], part: PositionPart | MassPart
    ) -> Incoming | None:
        pending = self._states.get(source)
        if pending is None:
            pending = self._states[source] = {}
            self._bound_sources(self._states)
        self._states.move_to_end(source)
        position, mass = pending.pop(part.time_ms, (None, None))
        if isinstance(part, PositionPart):
            position = part
        else:
            mass = part
        if position is not None and mass is not None:
            if not pending:  # nothing left waiting: the source needs no slot
                del self._states[source]
            return VehicleState(
                position.time_ms / 1000.0,
                position.r_m,
                position.v_m_s,
                mass.mass_kg,
                mass.propellant_kg,
            )
        pending[part.time_ms] = (position, mass)
        while len(pending) > self.max_pending:
            del pending[min(pending)]  # keep the newest stamps
            self.evicted += 1
        return None

    def _feed_announcement(
        self, source: tuple[int, int], part: VehiclePart | MissionPart
    ) -> Incoming | None:
        if source not in self._announcements:
            self._announcements[source] = (None, None)
            self._bound_sources(self._announcements)
        self._announcements.move_to_end(source)
        vehicle, mission = self._announcements[source]
        if isinstance(part, VehiclePart):
            vehicle = part
        else:
            mission = part
        if vehicle is None or mission is None:
            self._announcements[source] = (vehicle, mission)
            return None
        del self._announcements[source]
        return Announcement(**vars(vehicle), **vars(mission))

    def _bound_sources(self, table: OrderedDict[tuple[int, int], Any]) -> None:
        while len(table) > self.max_sources:
            table.popitem(last=False)
            self.evicted += 1
