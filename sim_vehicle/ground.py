"""A UDP MAVLink 2 endpoint for ground tools (MAVProxy, QGroundControl, MAVSDK), apart from the
guidance link.

The vehicle runtime feeds :meth:`GroundStation.on_sample` once per control sample. The station
streams HEARTBEAT and SYS_STATUS at 1 Hz (wall clock) and LOCAL_POSITION_NED at up to 10 Hz to
``remote`` (like an autopilot's ``udpout`` to a GCS) and to every ground tool it has heard
from, then answers what those tools asked in the meantime. It is read-only: parameters cannot
be set, a mission cannot be uploaded, and the mission commands the guidance uses
(MISSION_START, DO_FLIGHTTERMINATION) are DENIED here: they belong to the guidance link.

Signing. Ground tools usually hold no key, so with a key configured (``signing``) the station:

- signs everything it sends (link id :data:`GROUND_LINK_ID`): a keyed GCS can authenticate
  the telemetry, and unkeyed MAVLink 2 parsers (pymavlink, MAVSDK) read signed frames as usual;
- accepts a correctly signed frame as from a keyed tool, and rejects frames with a bad
  signature or a replayed timestamp (counted in ``rejected``, the sender not learned);
- accepts an unsigned frame as from an unkeyed tool (counted in ``unsigned``), but only for
  reading: the requests that change what the station does (SET_MESSAGE_INTERVAL, a mission
  upload or clear) are then DENIED. PARAM_SET is refused READ_ONLY to everyone.

Without ``signing`` (``--insecure-no-signing``) nothing is signed and every request is served.

What it answers is what the clients were seen to send when they connect (see the tests):

- MAVSDK 4: MAV_CMD_REQUEST_MESSAGE for AUTOPILOT_VERSION, then for HOME_POSITION (at about
  2 Hz until it gets one), MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES when AUTOPILOT_VERSION is
  slow, PING; its param plugin sends PARAM_REQUEST_READ/LIST/SET (a PARAM_SET is answered
  with PARAM_ERROR READ_ONLY and the unchanged PARAM_VALUE);
- MAVProxy: a MAVFTP open of ``@PARAM/param.pck`` (NAKed, so it falls back to
  PARAM_REQUEST_LIST), MAV_CMD_GET_HOME_POSITION until answered;
- generally: SET_MESSAGE_INTERVAL for the streamed messages, TIMESYNC, MISSION_REQUEST_LIST
  (an empty mission).

Frames the codec rejects are counted by reason. A MAVLink 1 frame or one addressed to another
system still makes its sender a peer, so a tool that starts in MAVLink 1 hears the station's
MAVLink 2 and switches.

Not thread-safe: one thread (the vehicle's) calls it. Every encoding goes through
:class:`~protocol.codec.Codec`.
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import time
from collections import Counter, OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from protocol.closing import Closing
from protocol.codec import Codec, Decoded, Other
from protocol.errors import DecodeError, EncodeError, TransportError, TransportTimeout
from protocol.messages import (
    Command,
    CommandRequest,
    Heartbeat,
    StatusText,
    VehicleState,
)
from protocol.signing import Signing
from protocol.udp_transport import UdpServiceTransport, format_peer
from sim_vehicle.scenario import Scenario

log = logging.getLogger(__name__)

Address = tuple[str, int]
Fields = Mapping[str, Any]

GROUND_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1: MAVSDK looks for an autopilot there
GROUND_LINK_ID = 0  # vehicle s signs its guidance link as link s (1..255): streams stay apart

# MAVLink ids used here (common.xml).
_MSG_HEARTBEAT = 0
_MSG_SYS_STATUS = 1
_MSG_LOCAL_POSITION_NED = 32
_MSG_AUTOPILOT_VERSION = 148
_MSG_HOME_POSITION = 242
_CMD_GET_HOME_POSITION = 410
_CMD_REQUEST_MESSAGE = 512
_CMD_SET_MESSAGE_INTERVAL = 511
_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
_RESULT_ACCEPTED, _RESULT_DENIED, _RESULT_UNSUPPORTED = 0, 2, 3
_MISSION_ACCEPTED, _MISSION_DENIED = 0, 14
_CAPABILITY_MAVLINK2 = 8192
_SEVERITY_INFO = 6
_PARAM_ERROR_READ_ONLY = 5

# MAVLink FTP (https://mavlink.io/en/services/ftp.html): payload header and codes.
_FTP_HEADER = struct.Struct("<HBBBBBBI")
_FTP_PAYLOAD_LEN = 251
_FTP_ACK, _FTP_NAK = 128, 129
_FTP_TERMINATE_SESSION, _FTP_RESET_SESSIONS = 1, 2
_FTP_READ_OPS = frozenset({3, 4, 5, 14, 15, 16})  # list, open RO, read, CRC, burst read, list+t
_FTP_ERR_UNKNOWN_COMMAND, _FTP_ERR_FILE_NOT_FOUND = 7, 10

_DEFAULT_INTERVALS_S = {_MSG_LOCAL_POSITION_NED: 0.1, _MSG_SYS_STATUS: 1.0}
_MISSION_WRITES = frozenset({"MISSION_COUNT", "MISSION_CLEAR_ALL"})
_MIN_INTERVAL_S = 0.01


def ground_params(system_id: int, hold_s: float, scenario: Scenario) -> dict[str, float]:
    """The read-only parameters a ground tool lists: identity, failsafe and vehicle limits."""
    vehicle, mission = scenario.vehicle, scenario.mission
    return {
        "PDG_SYSID": float(system_id),
        "PDG_HOLD_S": float(hold_s),
        "PDG_WET_MASS_KG": vehicle.wet_mass_kg,
        "PDG_PROP_KG": vehicle.propellant_kg,
        "PDG_ISP_S": vehicle.isp_s,
        "PDG_FX_MAX_N": vehicle.fx_max_n,
        "PDG_FZ_MAX_N": vehicle.fz_max_n,
        "PDG_TF_S": mission.tf_s,
        "PDG_DT_S": mission.dt_s,
    }


@dataclass
class GroundCounters:
    """What the station heard and did, by MAVLink message name (or reason, for rejections)."""

    received: Counter[str] = field(default_factory=Counter)
    """Whole frames decoded, by message name."""
    answered: Counter[str] = field(default_factory=Counter)
    """Requests answered, by the request's name (COMMAND_LONG as ``COMMAND_LONG:<id>``)."""
    ignored: Counter[str] = field(default_factory=Counter)
    """Decoded frames that ask for nothing or for what does not exist (unknown parameter)."""
    rejected: Counter[str] = field(default_factory=Counter)
    """Frames the codec refused, by :class:`~protocol.errors.DecodeError` reason."""
    unsigned: Counter[str] = field(default_factory=Counter)
    """With a key: frames taken unsigned (read-only requests), by message name."""
    sent: Counter[str] = field(default_factory=Counter)
    """Frames sent, by message name (once per destination)."""
    errors: Counter[str] = field(default_factory=Counter)
    """``send``, ``encode`` or ``internal`` failures, none of which leave :meth:`on_sample`."""

    def as_dict(self) -> dict[str, dict[str, int]]:
        return {name: dict(sorted(c.items())) for name, c in vars(self).items()}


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


def _message_name(decoded: Decoded) -> str:
    msg = decoded.message
    if isinstance(msg, Other):
        return msg.name
    return _DOMAIN_NAMES.get(type(msg).__name__, type(msg).__name__)


def _int_param(value: Any) -> int | None:
    """A COMMAND_LONG float parameter as an int, or None when it is not a finite whole number."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    if not math.isfinite(number) or number != int(number):
        return None
    return int(number)


def _resolve(address: Address, family: socket.AddressFamily) -> str:
    try:
        infos = socket.getaddrinfo(address[0], address[1], family, socket.SOCK_DGRAM)
    except OSError as exc:
        raise TransportError(f"cannot resolve {address}: {exc}") from None
    sockaddr = infos[0][4]
    return format_peer((str(sockaddr[0]), int(sockaddr[1])))


class GroundStation(Closing):
    """A ground-tool endpoint for vehicle ``system_id``: a context manager owning one UDP socket.

    ``bind``: the local address (port 0: a free one, see :attr:`local_address`). ``remote``:
    where telemetry goes unasked, typically a GCS listening on 14550; None sends only to tools
    that have sent something here. ``signing``: the key and link id to sign with and verify
    (module docstring); None: unsigned. :attr:`codec` is ``Codec(system_id, 1, signing)``,
    separate from the guidance link's. ``params``: the read-only
    parameters, in index order (default: just ``PDG_SYSID``). ``clock``: wall time for the
    stream rates, ``time.monotonic`` by default. Tools not heard from for ``peer_timeout_s``
    are dropped; at most ``max_peers`` are kept, and at most ``max_frames_per_sample`` frames
    are read per sample, so one sample's cost stays bounded under a flood.
    """

    def __init__(
        self,
        system_id: int,
        bind: Address = ("127.0.0.1", 0),
        remote: Address | None = ("127.0.0.1", 14550),
        signing: Signing | None = None,
        *,
        params: Mapping[str, float] | None = None,
        clock: Callable[[], float] = time.monotonic,
        peer_timeout_s: float = 10.0,
        max_peers: int = 8,
        max_frames_per_sample: int = 64,
    ) -> None:
        self.codec = Codec(system_id, GROUND_COMPONENT_ID, signing)
        # With a key, unsigned frames are read again by a codec that checks no signature.
        self._unkeyed = None if signing is None else Codec(system_id, GROUND_COMPONENT_ID)
        if params is None:
            params = {"PDG_SYSID": float(system_id)}
        self._params = tuple((str(k), float(v)) for k, v in params.items())
        self._param_index = {name: i for i, (name, _) in enumerate(self._params)}
        for name, value in self._params:
            self.codec.encode_param_value(name, value, 0, 1)  # fail here, not per request
        self._clock = clock
        self._peer_timeout_s = peer_timeout_s
        self._max_peers = max_peers
        self._max_frames = max_frames_per_sample
        self.counters = GroundCounters()
        self._transport = UdpServiceTransport(bind)
        try:
            host = self._transport.local_address[0]
            family = socket.AF_INET6 if ":" in host else socket.AF_INET
            self.remote = None if remote is None else _resolve(remote, family)
        except BaseException:
            self._transport.close()
            raise
        self._peers: OrderedDict[str, float] = OrderedDict()
        self._intervals_s = dict(_DEFAULT_INTERVALS_S)
        self._last_sent: dict[int, float] = {}
        self._mode: str | None = None
        self._closed = False

    # --- public -------------------------------------------------------------------------------

    @property
    def local_address(self) -> Address:
        """The bound (host, port): where a ground tool can send to reach this station."""
        return self._transport.local_address

    @property
    def peers(self) -> tuple[str, ...]:
        """The ground tools heard from recently, as ``"host:port"``."""
        return tuple(self._peers)

    def on_sample(self, state: VehicleState, mode: str) -> None:
        """Stream telemetry for ``state`` (flown in failsafe ``mode``) and answer requests.

        Never raises: failures are counted in :attr:`counters` ``.errors``.
        """
        if self._closed:
            return
        try:
            now = self._clock()
            self._drain(now)
            self._stream(state, mode, now)
        except Exception:  # the vehicle loop must never see a ground-tool failure
            if not self.counters.errors["internal"]:
                log.exception("ground station %d failed", self.codec.system_id)
            self.counters.errors["internal"] += 1

    def poll(self) -> None:
        """Answer pending requests without streaming (e.g. while waiting for the mission)."""
        if self._closed:
            return
        try:
            self._drain(self._clock())
        except Exception:
            self.counters.errors["internal"] += 1

    def close(self) -> None:
        self._closed = True
        self._transport.close()

    # --- streaming ----------------------------------------------------------------------------

    def _due(self, msg_id: int, interval_s: float, now: float) -> bool:
        last = self._last_sent.get(msg_id)
        if interval_s < 0.0 or (last is not None and now - last < interval_s - 1e-9):
            return False
        self._last_sent[msg_id] = now
        return True

    def _stream(self, state: VehicleState, mode: str, now: float) -> None:
        self._expire_peers(now)
        if self._due(_MSG_HEARTBEAT, 1.0, now):
            for frame in self.codec.encode(Heartbeat(is_guidance=False, active=True)):
                self._broadcast(frame, "HEARTBEAT")
        if mode != self._mode:
            self._mode = mode
            for frame in self.codec.encode(StatusText(_SEVERITY_INFO, f"mode: {mode}")):
                self._broadcast(frame, "STATUSTEXT")
        if self._due(_MSG_SYS_STATUS, self._intervals_s[_MSG_SYS_STATUS], now):
            self._broadcast(self.codec.encode_sys_status(), "SYS_STATUS")
        if self._due(_MSG_LOCAL_POSITION_NED, self._intervals_s[_MSG_LOCAL_POSITION_NED], now):
            try:
                frame = self.codec.encode_position(state)
            except EncodeError:
                self.counters.errors["encode"] += 1
                del self._last_sent[_MSG_LOCAL_POSITION_NED]  # the next sample may do better
            else:
                self._broadcast(frame, "LOCAL_POSITION_NED")

    def _destinations(self) -> list[str]:
        peers = [p for p in self._peers if p != self.remote]
        return peers if self.remote is None else [self.remote, *peers]

    def _broadcast(self, frame: bytes, name: str) -> None:
        for peer in self._destinations():
            self._send(frame, peer, name)

    def _send(self, frame: bytes, peer: str, name: str) -> None:
        try:
            self._transport.send(frame, peer)
        except TransportError:
            self.counters.errors["send"] += 1
        else:
            self.counters.sent[name] += 1

    def _expire_peers(self, now: float) -> None:
        while self._peers:
            peer, heard = next(iter(self._peers.items()))
            if now - heard <= self._peer_timeout_s:
                return
            del self._peers[peer]

    def _heard(self, peer: str, now: float) -> None:
        self._peers[peer] = now
        self._peers.move_to_end(peer)
        while len(self._peers) > self._max_peers:
            self._peers.popitem(last=False)

    # --- requests -----------------------------------------------------------------------------

    def _drain(self, now: float) -> None:
        for _ in range(self._max_frames):
            try:
                datagram = self._transport.recv(0.0)
            except TransportTimeout:
                return
            except TransportError:
                self.counters.errors["recv"] += 1
                return
            try:
                decoded, trusted = self._decode(datagram.payload)
            except DecodeError as err:
                self.counters.rejected[err.reason] += 1
                if err.reason in ("mavlink1", "wrong_target"):  # a MAVLink speaker all the same
                    self._heard(datagram.peer, now)
                continue
            self._heard(datagram.peer, now)
            name = _message_name(decoded)
            self.counters.received[name] += 1
            if not trusted:
                self.counters.unsigned[name] += 1
            try:
                self._answer(decoded, name, datagram.peer, trusted)
            except EncodeError:
                self.counters.errors["encode"] += 1

    def _decode(self, frame: bytes) -> tuple[Decoded, bool]:
        """The frame, and whether its sender may change anything: it was correctly signed, or
        no key is configured. Only a frame with no signature at all is retried unkeyed."""
        try:
            return self.codec.decode(frame), True
        except DecodeError as err:
            if self._unkeyed is None or err.reason != "unsigned":
                raise
        return self._unkeyed.decode(frame), False

    def _answer(self, decoded: Decoded, name: str, peer: str, trusted: bool) -> None:
        msg = decoded.message
        if name == "HEARTBEAT":
            return  # the peer is learned; nothing to answer
        if isinstance(msg, CommandRequest):  # a guidance command: not from a ground tool
            denied = msg.command in (Command.MISSION_START, Command.ABORT)
            result = _RESULT_DENIED if denied else _RESULT_UNSUPPORTED
            self._ack(decoded, int(msg.command), result, peer)
            self.counters.answered[f"{name}:{int(msg.command)}"] += 1
            return
        label = None
        if isinstance(msg, Other) and not trusted and self._is_write(name, msg.fields):
            label = self._deny(decoded, name, msg.fields, peer)
        elif isinstance(msg, Other) and (handler := self._HANDLERS.get(name)) is not None:
            label = handler(self, decoded, msg.fields, peer)
        if label is None:
            self.counters.ignored[name] += 1
        else:
            self.counters.answered[label] += 1

    @staticmethod
    def _is_write(name: str, f: Fields) -> bool:
        """Whether the request changes what the station does (so needs a signature)."""
        if name in ("COMMAND_LONG", "COMMAND_INT"):
            return _int_param(f.get("command")) == _CMD_SET_MESSAGE_INTERVAL
        return name in _MISSION_WRITES

    def _deny(self, decoded: Decoded, name: str, f: Fields, peer: str) -> str:
        """Refuse an unsigned write request: MISSION_ACK DENIED, or COMMAND_ACK DENIED."""
        if name in _MISSION_WRITES:
            self._mission_ack(decoded, f, peer, _MISSION_DENIED)
            return name
        command = int(f["command"])
        self._ack(decoded, command, _RESULT_DENIED, peer)
        return f"{name}:{command}"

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
        self._send(frame, peer, "COMMAND_ACK")

    # Each handler answers one request and returns what to count it as in ``answered``, or
    # None when there was nothing to answer (counted as ``ignored``).

    def _param_frame(self, index: int) -> bytes:
        name, value = self._params[index]
        return self.codec.encode_param_value(name, value, index, len(self._params))

    def _on_param_request_list(self, decoded: Decoded, f: Fields, peer: str) -> str | None:
        for index in range(len(self._params)):
            self._send(self._param_frame(index), peer, "PARAM_VALUE")
        return "PARAM_REQUEST_LIST"

    def _on_param_request_read(self, decoded: Decoded, f: Fields, peer: str) -> str | None:
        index = int(f.get("param_index", -1))
        if index < 0:  # by name
            found = self._param_index.get(str(f.get("param_id", "")))
        else:
            found = index if index < len(self._params) else None
        if found is None:
            return None
        self._send(self._param_frame(found), peer, "PARAM_VALUE")
        return "PARAM_REQUEST_READ"

    def _on_param_set(self, decoded: Decoded, f: Fields, peer: str) -> str | None:
        found = self._param_index.get(str(f.get("param_id", "")))
        if found is None:
            return None
        error = self.codec.encode_raw(
            "PARAM_ERROR",
            target_system=decoded.system_id,
            target_component=decoded.component_id,
            param_id=self._params[found][0].encode("ascii"),
            param_index=found,
            error=_PARAM_ERROR_READ_ONLY,
        )
        self._send(error, peer, "PARAM_ERROR")
        self._send(self._param_frame(found), peer, "PARAM_VALUE")  # unchanged: read-only
        return "PARAM_SET"

    def _on_command(self, decoded: Decoded, f: Fields, peer: str) -> str | None:
        command = int(f["command"])
        result = _RESULT_UNSUPPORTED
        label = f"{_message_name(decoded)}:{command}"
        if command == _CMD_REQUEST_MESSAGE:
            msg_id = _int_param(f.get("param1"))
            result = self._request_message(msg_id, peer)
            label = f"{label}:{msg_id}"
        elif command == _CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = _RESULT_ACCEPTED
            self._send(self._autopilot_version(), peer, "AUTOPILOT_VERSION")
        elif command == _CMD_GET_HOME_POSITION:
            result = self._request_message(_MSG_HOME_POSITION, peer)
        elif command == _CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(_int_param(f.get("param1")), f.get("param2"))
        self._ack(decoded, command, result, peer)
        return label

    def _request_message(self, msg_id: int | None, peer: str) -> int:
        if msg_id == _MSG_AUTOPILOT_VERSION:
            self._send(self._autopilot_version(), peer, "AUTOPILOT_VERSION")
        elif msg_id == _MSG_HOME_POSITION:
            self._send(self._home_position(), peer, "HOME_POSITION")
        elif msg_id == _MSG_HEARTBEAT:
            for frame in self.codec.encode(Heartbeat(is_guidance=False, active=True)):
                self._send(frame, peer, "HEARTBEAT")
        elif msg_id == _MSG_SYS_STATUS:
            self._send(self.codec.encode_sys_status(), peer, "SYS_STATUS")
        elif msg_id == _MSG_LOCAL_POSITION_NED:
            self._last_sent.pop(_MSG_LOCAL_POSITION_NED, None)  # goes with the next sample
        else:
            return _RESULT_UNSUPPORTED
        return _RESULT_ACCEPTED

    def _set_interval(self, msg_id: int | None, interval_us: Any) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL for a streamed message: -1 off, 0 default, else us."""
        if msg_id not in self._intervals_s:
            return _RESULT_UNSUPPORTED
        interval = _int_param(interval_us)
        if interval is None:
            return _RESULT_DENIED
        if interval == 0:
            self._intervals_s[msg_id] = _DEFAULT_INTERVALS_S[msg_id]
        elif interval < 0:
            self._intervals_s[msg_id] = -1.0
        else:
            self._intervals_s[msg_id] = max(interval * 1e-6, _MIN_INTERVAL_S)
        return _RESULT_ACCEPTED

    def _autopilot_version(self) -> bytes:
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

    def _home_position(self) -> bytes:
        """The landing site: the local frame's origin. No geodetic frame here, so latitude,
        longitude and altitude are 0 (MAVSDK asks for home until it gets one)."""
        return self.codec.encode_raw(
            "HOME_POSITION",
            latitude=0,
            longitude=0,
            altitude=0,
            x=0.0,
            y=0.0,
            z=0.0,
            q=[1.0, 0.0, 0.0, 0.0],
            approach_x=0.0,
            approach_y=0.0,
            approach_z=0.0,
        )

    def _on_mission_request_list(self, decoded: Decoded, f: Fields, peer: str) -> str | None:
        frame = self.codec.encode_raw(
            "MISSION_COUNT",
            target_system=decoded.system_id,
            target_component=decoded.component_id,
            count=0,
            mission_type=int(f.get("mission_type", 0)),
        )
        self._send(frame, peer, "MISSION_COUNT")
        return "MISSION_REQUEST_LIST"

    def _mission_ack(self, decoded: Decoded, f: Fields, peer: str, kind: int) -> None:
        frame = self.codec.encode_raw(
            "MISSION_ACK",
            target_system=decoded.system_id,
            target_component=decoded.component_id,
            type=kind,
            mission_type=int(f.get("mission_type", 0)),
        )
        self._send(frame, peer, "MISSION_ACK")

    def _on_mission_count(self, decoded: Decoded, f: Fields, peer: str) -> str | None:
        empty = int(f.get("count", 0)) == 0  # an upload: only an empty mission is accepted
        self._mission_ack(decoded, f, peer, _MISSION_ACCEPTED if empty else _MISSION_DENIED)
        return "MISSION_COUNT"

    def _on_mission_clear_all(self, decoded: Decoded, f: Fields, peer: str) -> str | None:
        self._mission_ack(decoded, f, peer, _MISSION_ACCEPTED)  # nothing to clear
        return "MISSION_CLEAR_ALL"

    def _on_ping(self, decoded: Decoded, f: Fields, peer: str) -> str | None:
        if f.get("target_system", 0) != 0 or f.get("target_component", 0) != 0:
            return None  # an answer to someone's ping, not a request
        frame = self.codec.encode_raw(
            "PING",
            time_usec=int(f["time_usec"]),
            seq=int(f["seq"]),
            target_system=decoded.system_id,
            target_component=decoded.component_id,
        )
        self._send(frame, peer, "PING")
        return "PING"

    def _on_timesync(self, decoded: Decoded, f: Fields, peer: str) -> str | None:
        if int(f.get("tc1", 0)) != 0:
            return None  # an answer, not a request
        frame = self.codec.encode_raw("TIMESYNC", tc1=time.monotonic_ns(), ts1=int(f["ts1"]))
        self._send(frame, peer, "TIMESYNC")
        return "TIMESYNC"

    def _on_ftp(self, decoded: Decoded, f: Fields, peer: str) -> str | None:
        """No file server: NAK every request (ACK session resets), so MAVProxy falls back from
        its MAVFTP parameter download to PARAM_REQUEST_LIST."""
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
        self._send(frame, peer, "FILE_TRANSFER_PROTOCOL")
        return f"FILE_TRANSFER_PROTOCOL:{opcode}"

    _HANDLERS: Mapping[str, Callable[[GroundStation, Decoded, Fields, str], str | None]] = {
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
