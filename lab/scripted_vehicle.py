"""What the lab's scripted vehicles share: one recorded descent and the mission handshake,
and the frames of many replayed vehicles made cheaply.

The benchmarks, the capacity search, the transport floor and the fuzzer play vehicles that are
not :class:`~sim_vehicle.runtime.VehicleRuntime`: they replay a recorded descent, so that the
load does not depend on the service's answers. They start their mission as a real vehicle does
(announce until the service's MISSION_START arrives, then accept it).

A load generator playing thousands of such vehicles does not run the codec for every frame:
the real :class:`~protocol.codec.Codec` makes each distinct message once (a
:class:`FrameTemplate`: what a frame carries that does not depend on who sends it or when), and
each vehicle's :class:`FrameStamper` finishes it per send with that vehicle's sequence number,
source ids, signing link id and timestamp (monotonic per stream), CRC and signature: the bytes
the vehicle's own Codec would send (``tests/lab/test_capacity.py`` compares them byte for
byte). :class:`AnswerCheck` checks an answer's CRC and signature and reads its stamp without
decoding the rest.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import hmac
import struct
import time
from dataclasses import dataclass, field
from typing import Any

from protocol.codec import CRC_LEN, HEADER_LEN, IFLAG_SIGNED, MAGIC_V2
from protocol.dialect.generated import pdg as mav
from protocol.errors import TransportTimeout
from protocol.link import MavlinkLink
from protocol.messages import (
    Announcement,
    Command,
    CommandAck,
    CommandRequest,
    CommandResult,
    VehicleState,
)
from protocol.signing import (
    SIGNATURE_BLOCK_LEN,
    SIGNATURE_LEN,
    SIGNING_EPOCH_UNIX_S,
    TIMESTAMP_UNITS_PER_S,
)
from service.announcement import problem_of
from service.guidance import DEFAULT_LAW, make_law
from service.guidance.problem import GuidanceProblem, Observation
from sim_vehicle.announcement import announcement_of
from sim_vehicle.closed_loop import fly, ic_rng
from sim_vehicle.scenario import load_scenario


@dataclass(frozen=True)
class RecordedDescent:
    """One descent as the guidance saw it (``observations``) and as the vehicle sent it
    (``states``), with the vehicle's announcement and the problem the service derives."""

    observations: tuple[Observation, ...]
    states: tuple[VehicleState, ...]
    announcement: Announcement
    problem: GuidanceProblem


@functools.lru_cache(maxsize=1)
def recorded_descent() -> RecordedDescent:
    """The default law's descent of the paper's case 1, middle IC, seed 0, one state per
    control sample up to touchdown."""
    scenario = load_scenario()
    case = scenario.case(1)
    index = len(case.initial_states) // 2
    tr = fly(
        make_law(DEFAULT_LAW),
        scenario.vehicle,
        scenario.mission,
        scenario.disturbance,
        case.initial_states[index],
        ic_rng(0, 1, index),
    ).trajectory
    dry = scenario.vehicle.dry_mass_kg
    samples = [
        (float(tr.t_s[k]), tr.r_m[k], tr.v_m_s[k], float(tr.mass_kg[k])) for k in range(len(tr.t_s))
    ]
    announcement = announcement_of(scenario.vehicle, scenario.mission)
    return RecordedDescent(
        observations=tuple(Observation(*s) for s in samples),
        states=tuple(VehicleState(t, r, v, m, m - dry) for t, r, v, m in samples),
        announcement=announcement,
        problem=problem_of(announcement),
    )


def mission_start_ack(message: Any) -> CommandAck | None:
    """The vehicle's answer to the service's MISSION_START; None for any other message."""
    if isinstance(message, CommandRequest) and message.command is Command.MISSION_START:
        return CommandAck(message.command, CommandResult.ACCEPTED)
    return None


def start_mission(link: MavlinkLink, announcement: Announcement, timeout_s: float) -> None:
    """Announce until the service's MISSION_START arrives on ``link``, and accept it; raise
    :class:`TransportTimeout` when none comes within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        link.send(announcement)
        with contextlib.suppress(TransportTimeout):
            rx = link.recv(0.2)
            ack = mission_start_ack(rx.message)
            if ack is not None:
                link.send(ack, rx.peer, rx.system_id)
                return
    raise TransportTimeout(f"no MISSION_START within {timeout_s} s: is the service up?")


# --- many vehicles' frames, cheaply -----------------------------------------------------------

_CRC = struct.Struct("<H")
_SIGN_BLOCK = struct.Struct("<BQ")  # link id, 48-bit timestamp (the first 7 bytes)
_STAMP = struct.Struct("<I")
_MCRF4XX = getattr(mav, "mcrf4xx", None)  # the C CRC behind pymavlink's x25crc, when present


def _crc(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX of ``data``, as ``mav.x25crc(data).crc``."""
    if _MCRF4XX is not None:
        return int(_MCRF4XX(data, 0xFFFF))
    return int(mav.x25crc(data).crc)


def _frame_struct(payload_len: int) -> struct.Struct:
    """magic, length, incompat flags, compat flags, seq, system, component, message id (3
    bytes), then the payload."""
    return struct.Struct(f"<BBBBBBBHB{payload_len}s")


@dataclass(frozen=True)
class FrameTemplate:
    """What a frame made by the real Codec carries whoever sends it, whenever: its message
    id, its payload (MAVLink 2's trailing zeros already cut), and that message's CRC extra."""

    msg_id: int
    payload: bytes
    crc_extra: bytes
    packer: struct.Struct = field(compare=False, repr=False)
    """The frame up to the payload's end (:func:`_frame_struct`)."""

    @classmethod
    def of(cls, frame: bytes) -> FrameTemplate:
        if frame[0] != MAGIC_V2:
            raise ValueError("not a MAVLink 2 frame")
        msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        payload = bytes(frame[HEADER_LEN : HEADER_LEN + frame[1]])
        extra = bytes((mav.mavlink_map[msg_id].crc_extra,))
        return cls(msg_id, payload, extra, _frame_struct(len(payload)))


def signing_units(wall_s: float) -> int:
    """Wall seconds as a signing timestamp (10 us units since 2015-01-01)."""
    return int((wall_s - SIGNING_EPOCH_UNIX_S) * TIMESTAMP_UNITS_PER_S)


class FrameStamper:
    """One vehicle's outgoing stream (``system_id``, ``component_id``, signed with ``key`` on
    ``link_id``, or unsigned without a key): each :meth:`frame` is the template sent now, with
    the stream's next sequence number and, signed, a timestamp that is the later of the
    clock's (``now_units``, :func:`signing_units`) and one past the stream's last, as
    :class:`~protocol.codec.Codec` stamps them, and the signature of
    :func:`~protocol.signing.signature_of`."""

    def __init__(
        self, system_id: int, component_id: int, key: bytes | None, link_id: int = 0
    ) -> None:
        self.system_id, self.component_id = system_id, component_id
        self._keyed = None if key is None else hashlib.sha256(key)
        self._link_id = link_id
        self._flags = IFLAG_SIGNED if key is not None else 0
        self.seq = 0
        self.timestamp = 0

    def frame(self, template: FrameTemplate, now_units: int) -> bytes:
        payload = template.payload
        msg_id = template.msg_id
        frame = template.packer.pack(
            MAGIC_V2,
            len(payload),
            self._flags,
            0,
            self.seq,
            self.system_id,
            self.component_id,
            msg_id & 0xFFFF,
            msg_id >> 16,
            payload,
        )
        frame += _CRC.pack(_crc(frame[1:] + template.crc_extra))
        if self._keyed is not None:
            self.timestamp = max(self.timestamp, now_units)
            frame += _SIGN_BLOCK.pack(self._link_id, self.timestamp)[:7]
            signature = self._keyed.copy()  # sha256(key + frame), the key hashed once
            signature.update(frame)
            frame += signature.digest()[:SIGNATURE_LEN]
            self.timestamp += 1
        self.seq = (self.seq + 1) % 256
        return frame

    def payload(self, templates: tuple[FrameTemplate, ...], now_units: int) -> bytes:
        """The frames of one message, back to back: one transport payload."""
        if len(templates) == 1:
            return self.frame(templates[0], now_units)
        return b"".join([self.frame(t, now_units) for t in templates])


class AnswerCheck:
    """Reads the stamp of the answers a load generator waits for, checking only what makes
    them genuine: a whole frame of one of ``msg_ids`` (messages whose first wire field is
    ``time_boot_ms``: a setpoint, or a state's LOCAL_POSITION_NED sent back by an echo) with
    a good CRC and, with ``key``, a good signature. The rest is not decoded."""

    def __init__(self, key: bytes | None, msg_ids: frozenset[int]) -> None:
        self._keyed = None if key is None else hashlib.sha256(key)
        self.msg_ids = msg_ids
        self._extra = {i: bytes((mav.mavlink_map[i].crc_extra,)) for i in msg_ids}

    def stamp(self, frame: bytes) -> int | None:
        """``frame``'s stamp, or None when it is not such an answer."""
        n = len(frame)
        if n < HEADER_LEN + CRC_LEN or frame[0] != MAGIC_V2:
            return None
        extra = self._extra.get(frame[7] | (frame[8] << 8) | (frame[9] << 16))
        if extra is None:
            return None
        signed = frame[2] & IFLAG_SIGNED
        end = HEADER_LEN + frame[1]
        if n != end + CRC_LEN + (SIGNATURE_BLOCK_LEN if signed else 0):
            return None
        if _crc(frame[1:end] + extra) != _CRC.unpack_from(frame, end)[0]:
            return None
        if self._keyed is not None:
            if not signed:
                return None
            signature = self._keyed.copy()
            signature.update(frame[:-SIGNATURE_LEN])
            if not hmac.compare_digest(signature.digest()[:SIGNATURE_LEN], frame[-SIGNATURE_LEN:]):
                return None
        if end - HEADER_LEN < 4:  # trailing zeros were cut
            return int(_STAMP.unpack((frame[HEADER_LEN:end] + bytes(4))[:4])[0])
        return int(_STAMP.unpack_from(frame, HEADER_LEN)[0])
