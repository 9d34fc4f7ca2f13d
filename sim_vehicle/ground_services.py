"""The MAVLink microservices a ground tool talks to on the vehicle's ground link: parameters,
commands, the (empty) mission, MAVLink FTP, PING and TIMESYNC.

Each answer follows its microservice's spec (https://mavlink.io/en/services/):

- parameters: PARAM_REQUEST_LIST sends every PARAM_VALUE; PARAM_REQUEST_READ of a name or
  index that does not exist, and PARAM_SET of a name that does not exist, get PARAM_ERROR
  MAV_PARAM_ERROR_DOES_NOT_EXIST; PARAM_SET of one that exists gets PARAM_ERROR READ_ONLY and
  the unchanged PARAM_VALUE (the parameters describe the vehicle: they are read-only);
- commands: every COMMAND_LONG / COMMAND_INT gets one COMMAND_ACK. Read-only requests
  (:data:`READ_ONLY_COMMANDS`: REQUEST_MESSAGE, REQUEST_PROTOCOL_VERSION, GET_HOME_POSITION,
  REQUEST_AUTOPILOT_CAPABILITIES, GET/SET_MESSAGE_INTERVAL) are served signed or not; any other
  command changes the flight, so without a valid signature it is DENIED; with one it is
  UNSUPPORTED, except MISSION_START and DO_FLIGHTTERMINATION, which are DENIED because they
  belong to the guidance link;
- mission: MISSION_REQUEST_LIST gets MISSION_COUNT 0; an upload or a clear needs the key, and
  only an empty mission is accepted;
- MAVLink FTP: no file server; every request is NAKed (session resets ACKed), so MAVProxy
  falls back from its ``@PARAM/param.pck`` download to PARAM_REQUEST_LIST.

:class:`GroundServices` holds no socket: it encodes with the station's codec and hands each
reply to ``reply(frame, peer, name)``. The station owns message intervals and the messages a
REQUEST_MESSAGE can name (:class:`Streams`).
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol

from protocol.codec import Codec, Decoded, Other
from protocol.dialect.generated import pdg as mav
from protocol.messages import Command, CommandRequest

Fields = Mapping[str, Any]
Reply = Callable[[bytes, str, str], None]

RESULT_ACCEPTED, RESULT_DENIED, RESULT_UNSUPPORTED = 0, 2, 3
_MISSION_ACCEPTED, _MISSION_DENIED = 0, 14

READ_ONLY_COMMANDS = frozenset(
    {
        mav.MAV_CMD_REQUEST_MESSAGE,
        mav.MAV_CMD_REQUEST_PROTOCOL_VERSION,
        mav.MAV_CMD_GET_HOME_POSITION,
        mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
        mav.MAV_CMD_GET_MESSAGE_INTERVAL,
        mav.MAV_CMD_SET_MESSAGE_INTERVAL,
    }
)
"""Commands that change nothing about the flight: served without a signature."""
_MISSION_WRITES = frozenset({"MISSION_COUNT", "MISSION_CLEAR_ALL"})
_CAPABILITY_MAVLINK2 = mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2

# MAVLink FTP (https://mavlink.io/en/services/ftp.html): payload header and codes.
_FTP_HEADER = struct.Struct("<HBBBBBBI")
_FTP_PAYLOAD_LEN = 251
_FTP_ACK, _FTP_NAK = 128, 129
_FTP_TERMINATE_SESSION, _FTP_RESET_SESSIONS = 1, 2
_FTP_READ_OPS = frozenset({3, 4, 5, 14, 15, 16})  # list, open RO, read, CRC, burst read, list+t
_FTP_ERR_UNKNOWN_COMMAND, _FTP_ERR_FILE_NOT_FOUND = 7, 10


class Streams(Protocol):
    """What the station streams: intervals, and the messages a request can name."""

    def set_interval(self, msg_id: int | None, interval_us: int | None) -> int: ...

    def interval_us(self, msg_id: int) -> int: ...

    def request_message(self, msg_id: int | None, peer: str) -> int: ...


def int_param(value: Any) -> int | None:
    """A COMMAND_LONG float parameter as an int, or None when it is not a finite whole number."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    if not math.isfinite(number) or number != int(number):
        return None
    return int(number)


class GroundServices:
    """Answers a ground tool's requests for vehicle ``codec.system_id`` (module docstring)."""

    def __init__(
        self, codec: Codec, params: Mapping[str, float], streams: Streams, reply: Reply
    ) -> None:
        self.codec = codec
        self._params = tuple((str(k), float(v)) for k, v in params.items())
        self._param_index = {name: i for i, (name, _) in enumerate(self._params)}
        for name, value in self._params:
            codec.encode_param_value(name, value, 0, 1)  # fail here, not per request
        self._streams = streams
        self._reply = reply

    def answer(self, decoded: Decoded, name: str, peer: str, trusted: bool) -> str | None:
        """Answer one request; returns what to count it as (``answered``), or None when it
        asks for nothing (``ignored``). ``trusted``: validly signed, or no key configured."""
        msg = decoded.message
        if isinstance(msg, CommandRequest):  # a guidance command: not from a ground tool
            denied = msg.command in (Command.MISSION_START, Command.ABORT)
            result = RESULT_DENIED if denied else RESULT_UNSUPPORTED  # the announcement: not here
            self._ack(decoded, int(msg.command), result, peer)
            return f"{name}:{int(msg.command)}"
        if not isinstance(msg, Other):
            return None
        if name in _MISSION_WRITES and not trusted:
            self._mission_ack(decoded, msg.fields, peer, _MISSION_DENIED)
            return name
        handler = self._HANDLERS.get(name)
        if handler is None:
            return None
        return handler(self, decoded, msg.fields, peer, trusted)

    # --- replies ------------------------------------------------------------------------------

    def _ack(self, decoded: Decoded, command: int, result: int, peer: str) -> None:
        frame = self.codec.encode_raw(
            "COMMAND_ACK",
            command=command,
            result=result,
            progress=0,
            result_param2=0,
            target_system=decoded.system_id,
            target_component=decoded.component_id,
        )
        self._reply(frame, peer, "COMMAND_ACK")

    def _param_frame(self, index: int) -> bytes:
        name, value = self._params[index]
        return self.codec.encode_param_value(name, value, index, len(self._params))

    def _param_error(
        self, decoded: Decoded, param_id: str, index: int, error: int, peer: str
    ) -> None:
        frame = self.codec.encode_raw(
            "PARAM_ERROR",
            target_system=decoded.system_id,
            target_component=decoded.component_id,
            param_id=param_id.encode("ascii", "replace")[:16],
            param_index=index,
            error=error,
        )
        self._reply(frame, peer, "PARAM_ERROR")

    def autopilot_version(self) -> bytes:
        return self.codec.encode_raw(
            "AUTOPILOT_VERSION",
            capabilities=_CAPABILITY_MAVLINK2,
            flight_sw_version=0,
            middleware_sw_version=0,
            os_sw_version=0,
            board_version=0,
            flight_custom_version=[0] * 8,
            middleware_custom_version=[0] * 8,
            os_custom_version=[0] * 8,
            vendor_id=0,
            product_id=0,
            uid=self.codec.system_id,
        )

    def protocol_version(self) -> bytes:
        """MAVLink 2 only: version, min and max 200; hashes unknown (zeros)."""
        return self.codec.encode_raw(
            "PROTOCOL_VERSION",
            version=200,
            min_version=200,
            max_version=200,
            spec_version_hash=[0] * 8,
            library_version_hash=[0] * 8,
        )

    def _mission_ack(self, decoded: Decoded, f: Fields, peer: str, kind: int) -> None:
        frame = self.codec.encode_raw(
            "MISSION_ACK",
            target_system=decoded.system_id,
            target_component=decoded.component_id,
            type=kind,
            mission_type=int(f.get("mission_type", 0)),
        )
        self._reply(frame, peer, "MISSION_ACK")

    # --- handlers: each answers one request and returns its ``answered`` label -----------------

    def _on_param_request_list(
        self, decoded: Decoded, f: Fields, peer: str, trusted: bool
    ) -> str | None:
        for index in range(len(self._params)):
            self._reply(self._param_frame(index), peer, "PARAM_VALUE")
        return "PARAM_REQUEST_LIST"

    def _on_param_request_read(
        self, decoded: Decoded, f: Fields, peer: str, trusted: bool
    ) -> str | None:
        index = int(f.get("param_index", -1))
        param_id = _param_id(f)
        if index < 0:  # by name
            found = self._param_index.get(param_id)
        else:
            found = index if index < len(self._params) else None
        if found is None:
            self._param_error(decoded, param_id, index, mav.MAV_PARAM_ERROR_DOES_NOT_EXIST, peer)
            return "PARAM_REQUEST_READ:unknown"
        self._reply(self._param_frame(found), peer, "PARAM_VALUE")
        return "PARAM_REQUEST_READ"

    def _on_param_set(self, decoded: Decoded, f: Fields, peer: str, trusted: bool) -> str | None:
        param_id = _param_id(f)
        found = self._param_index.get(param_id)
        if found is None:
            self._param_error(decoded, param_id, -1, mav.MAV_PARAM_ERROR_DOES_NOT_EXIST, peer)
            return "PARAM_SET:unknown"
        self._param_error(decoded, param_id, found, mav.MAV_PARAM_ERROR_READ_ONLY, peer)
        self._reply(self._param_frame(found), peer, "PARAM_VALUE")  # unchanged: read-only
        return "PARAM_SET"

    def _on_command(self, decoded: Decoded, f: Fields, peer: str, trusted: bool) -> str | None:
        command = int(f["command"])
        label = f"{decoded_name(decoded)}:{command}"
        if command not in READ_ONLY_COMMANDS:
            self._ack(decoded, command, RESULT_UNSUPPORTED if trusted else RESULT_DENIED, peer)
            return label
        result = RESULT_ACCEPTED
        if command == mav.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int_param(f.get("param1"))
            result = self._streams.request_message(msg_id, peer)
            label = f"{label}:{msg_id}"
        elif command == mav.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            self._reply(self.protocol_version(), peer, "PROTOCOL_VERSION")
        elif command == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._reply(self.autopilot_version(), peer, "AUTOPILOT_VERSION")
        elif command == mav.MAV_CMD_GET_HOME_POSITION:
            result = self._streams.request_message(mav.MAVLINK_MSG_ID_HOME_POSITION, peer)
        elif command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._streams.set_interval(
                int_param(f.get("param1")), int_param(f.get("param2"))
            )
        else:  # GET_MESSAGE_INTERVAL
            msg_id = int_param(f.get("param1"))
            interval = 0 if msg_id is None else self._streams.interval_us(msg_id)
            frame = self.codec.encode_raw(
                "MESSAGE_INTERVAL", message_id=msg_id or 0, interval_us=interval
            )
            self._reply(frame, peer, "MESSAGE_INTERVAL")
        self._ack(decoded, command, result, peer)
        return label

    def _on_mission_request_list(
        self, decoded: Decoded, f: Fields, peer: str, trusted: bool
    ) -> str | None:
        frame = self.codec.encode_raw(
            "MISSION_COUNT",
            target_system=decoded.system_id,
            target_component=decoded.component_id,
            count=0,
            mission_type=int(f.get("mission_type", 0)),
        )
        self._reply(frame, peer, "MISSION_COUNT")
        return "MISSION_REQUEST_LIST"

    def _on_mission_count(
        self, decoded: Decoded, f: Fields, peer: str, trusted: bool
    ) -> str | None:
        empty = int(f.get("count", 0)) == 0  # an upload: only an empty mission is accepted
        self._mission_ack(decoded, f, peer, _MISSION_ACCEPTED if empty else _MISSION_DENIED)
        return "MISSION_COUNT"

    def _on_mission_clear_all(
        self, decoded: Decoded, f: Fields, peer: str, trusted: bool
    ) -> str | None:
        self._mission_ack(decoded, f, peer, _MISSION_ACCEPTED)  # nothing to clear
        return "MISSION_CLEAR_ALL"

    def _on_ping(self, decoded: Decoded, f: Fields, peer: str, trusted: bool) -> str | None:
        if f.get("target_system", 0) != 0 or f.get("target_component", 0) != 0:
            return None  # an answer to someone's ping, not a request
        frame = self.codec.encode_raw(
            "PING",
            time_usec=int(f["time_usec"]),
            seq=int(f["seq"]),
            target_system=decoded.system_id,
            target_component=decoded.component_id,
        )
        self._reply(frame, peer, "PING")
        return "PING"

    def _on_timesync(self, decoded: Decoded, f: Fields, peer: str, trusted: bool) -> str | None:
        if int(f.get("tc1", 0)) != 0:
            return None  # an answer, not a request
        frame = self.codec.encode_raw("TIMESYNC", tc1=time.monotonic_ns(), ts1=int(f["ts1"]))
        self._reply(frame, peer, "TIMESYNC")
        return "TIMESYNC"

    def _on_ftp(self, decoded: Decoded, f: Fields, peer: str, trusted: bool) -> str | None:
        request = bytes(f.get("payload", b""))
        if len(request) < _FTP_HEADER.size:
            return None
        seq, session, opcode, *_ = _FTP_HEADER.unpack_from(request)
        if opcode in (_FTP_TERMINATE_SESSION, _FTP_RESET_SESSIONS):
            reply_op, size, data = _FTP_ACK, 0, b""
        else:
            reply_op, size = _FTP_NAK, 1
            error = _FTP_ERR_FILE_NOT_FOUND if opcode in _FTP_READ_OPS else _FTP_ERR_UNKNOWN_COMMAND
            data = bytes((error,))
        header = _FTP_HEADER.pack((seq + 1) % 65536, session, reply_op, size, opcode, 0, 0, 0)
        frame = self.codec.encode_raw(
            "FILE_TRANSFER_PROTOCOL",
            target_network=0,
            target_system=decoded.system_id,
            target_component=decoded.component_id,
            payload=list((header + data).ljust(_FTP_PAYLOAD_LEN, b"\x00")),
        )
        self._reply(frame, peer, "FILE_TRANSFER_PROTOCOL")
        return f"FILE_TRANSFER_PROTOCOL:{opcode}"

    _HANDLERS: Mapping[str, Callable[[GroundServices, Decoded, Fields, str, bool], str | None]] = {
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "COMMAND_LONG": _on_command,
        "COMMAND_INT": _on_command,
        "MISSION_REQUEST_LIST": _on_mission_request_list,
        "MISSION_COUNT": _on_mission_count,
        "MISSION_CLEAR_ALL": _on_mission_clear_all,
        "PING": _on_ping,
        "TIMESYNC": _on_timesync,
        "FILE_TRANSFER_PROTOCOL": _on_ftp,
    }


def _param_id(f: Fields) -> str:
    raw = f.get("param_id", "")
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).rstrip("\x00")


_DOMAIN_NAMES = {
    "Heartbeat": "HEARTBEAT",
    "CommandRequest": "COMMAND_LONG",
    "CommandAck": "COMMAND_ACK",
    "StatusText": "STATUSTEXT",
    "Setpoint": "SET_POSITION_TARGET_LOCAL_NED",
    "GuidanceDiagnostics": "PDG_GUIDANCE_DIAG",
    "PositionPart": "LOCAL_POSITION_NED",
    "MassPart": "PDG_MASS",
    "VehiclePart": "PDG_VEHICLE",
    "MissionPart": "PDG_MISSION",
}


def decoded_name(decoded: Decoded) -> str:
    """The MAVLink name of a decoded frame, domain messages included."""
    msg = decoded.message
    if isinstance(msg, Other):
        return msg.name
    return _DOMAIN_NAMES.get(type(msg).__name__, type(msg).__name__)
