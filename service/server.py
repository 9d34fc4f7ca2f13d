"""The guidance service: one process, one link, any number of vehicles.

Vehicles are discovered from their traffic. Each gets a :class:`~service.session.Session` when
its announcement arrives; the service then starts its mission with COMMAND_LONG
(MISSION_START) and answers every accepted state with a setpoint that echoes its stamp (and,
at 1 Hz, the law's diagnostics as PDG_GUIDANCE_DIAG).
Nothing that arrives can raise out of the loop: bad frames and bad states are counted by
reason and reported with STATUSTEXT. Each vehicle's HEARTBEAT keeps its own phase in the
period, spread over it, so the service never stops to greet a whole fleet at once.
"""

from __future__ import annotations

import heapq
import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

from protocol.errors import TransportTimeout
from protocol.link import MavlinkLink, Received
from protocol.messages import (
    Announcement,
    Command,
    CommandAck,
    CommandRequest,
    CommandResult,
    GuidanceDiagnostics,
    Heartbeat,
    StatusText,
    VehicleState,
)
from service.config import ServiceConfig
from service.guidance import make_law
from service.session import Session

log = logging.getLogger(__name__)

MAV_SEVERITY_WARNING = 4
STATUS_INTERVAL_S = 1.0
MAX_BATCH = 1024
"""At most this many queued messages are taken in at once (and searched for superseded
states)."""
GOLDEN_FRACTION = (math.sqrt(5.0) - 1.0) / 2.0
"""Vehicle k's heartbeat phase is k times this, modulo one period: any number of vehicles
discovered together still get phases spread evenly over the period."""


@dataclass
class Peer:
    """What the service knows of one vehicle, before and after it has a session."""

    name: str
    system_id: int
    session: Session | None = None
    started: bool = False
    last_status_s: float = -1e9
    last_request_s: float = -1e9
    last_diag_s: float = -1e9
    rejections: Counter[str] = field(default_factory=Counter)
    superseded: int = 0  # states skipped because a newer one was already queued
    first_state_s: float | None = None  # sim time of the first state this service received
    first_setpoint_s: float | None = None  # sim time of the first state it answered


@dataclass(frozen=True)
class ServiceStats:
    """What a service run did: vehicles heard, setpoints sent, and every rejection by reason
    (per vehicle for state checks, per link for undecodable frames); wall times are monotonic
    seconds of the service process."""

    vehicles: int
    setpoints: int
    rejections: dict[str, dict[str, int]]
    superseded: int
    first_state_s: dict[str, float | None]
    first_setpoint_s: dict[str, float | None]
    decode_rejections: dict[str, int]
    errors: dict[str, int]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class GuidanceServer:
    def __init__(
        self,
        config: ServiceConfig,
        link: MavlinkLink,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config, self.link, self._clock = config, link, clock
        self.peers: dict[str, Peer] = {}
        self.errors: Counter[str] = Counter()
        self._heartbeats: list[tuple[float, int, str]] = []
        """(due time, discovery index, vehicle): a heap, one entry per vehicle."""

    # -- the loop --------------------------------------------------------------------------
    def serve(self, stop: threading.Event, poll_s: float = 0.05) -> None:
        """Run until ``stop`` is set. Returns within about ``poll_s`` of it."""
        log.info("guidance service up (default law %s)", self.config.default_law)
        while not stop.is_set():
            self._heartbeat()
            try:
                batch = self._receive_batch(poll_s)
            except Exception:
                self.errors["transport"] += 1
                log.exception("transport error")
                continue
            for rx in self._superseding(batch):
                try:
                    self.handle(rx)
                except Exception:  # never let one message take the service down
                    self.errors["handler"] += 1
                    log.exception("error handling %s from %s", type(rx.message).__name__, rx.peer)
        log.info("guidance service stopping: %s", self.stats())

    def _receive_batch(self, poll_s: float) -> list[Received]:
        """The next message (waiting up to ``poll_s``) and whatever else is already queued."""
        try:
            batch = [self.link.recv(poll_s)]
        except TransportTimeout:
            return []
        while len(batch) < MAX_BATCH:
            try:
                batch.append(self.link.recv(0.0))
            except TransportTimeout:
                break
        return batch

    def _superseding(self, batch: list[Received]) -> list[Received]:
        """``batch`` without the states that a newer state of the same vehicle, queued with
        them, supersedes: a service that fell behind answers the freshest state, not a backlog.
        Each dropped state is counted as ``superseded`` for its vehicle."""
        newest: dict[str, float] = {}
        for rx in batch:
            if isinstance(rx.message, VehicleState):
                newest[rx.peer] = max(newest.get(rx.peer, -math.inf), rx.message.time_s)
        kept = []
        for rx in batch:
            msg = rx.message
            if isinstance(msg, VehicleState) and msg.time_s < newest[rx.peer]:
                self._peer(rx).superseded += 1
                continue
            kept.append(rx)
        return kept

    def _heartbeat(self) -> None:
        """A HEARTBEAT to each vehicle whose turn has come: every ``heartbeat_s``, in its own
        phase (the first within one period of its discovery)."""
        now, period = self._clock(), self.config.heartbeat_s
        while self._heartbeats and self._heartbeats[0][0] <= now:
            due, index, name = self._heartbeats[0]
            self.link.send(Heartbeat(is_guidance=True, active=self.peers[name].started), name)
            due += period * (math.floor((now - due) / period) + 1)  # next in phase after now
            heapq.heapreplace(self._heartbeats, (max(due, now + 1e-9), index, name))

    # -- dispatch --------------------------------------------------------------------------
    def _peer(self, rx: Received) -> Peer:
        peer = self.peers.get(rx.peer)
        if peer is None:
            peer = self.peers[rx.peer] = Peer(rx.peer, rx.system_id)
            index = len(self.peers) - 1
            phase = (index * GOLDEN_FRACTION) % 1.0 * self.config.heartbeat_s
            heapq.heappush(self._heartbeats, (self._clock() + phase, index, rx.peer))
            log.info("discovered vehicle %s (system %d)", rx.peer, rx.system_id)
        return peer

    def handle(self, rx: Received) -> None:
        peer = self._peer(rx)
        msg = rx.message
        if rx.system_id != peer.system_id:  # one vehicle name, one MAVLink system
            self._reject(peer, "wrong_system")
            return
        if isinstance(msg, VehicleState):
            self._on_state(peer, msg)
        elif isinstance(msg, Announcement):
            self._on_announcement(peer, msg)
        elif isinstance(msg, CommandAck):
            if msg.command is Command.MISSION_START and msg.result is CommandResult.ACCEPTED:
                peer.started = True
        elif isinstance(msg, CommandRequest):
            result = CommandResult.UNSUPPORTED
            if msg.command is Command.ABORT and peer.session is not None:
                peer.session, peer.started, result = None, False, CommandResult.ACCEPTED
            self.link.send(CommandAck(msg.command, result), peer.name, rx.system_id)

    def _on_announcement(self, peer: Peer, msg: Announcement) -> None:
        if peer.session is None or peer.session.announcement != msg:
            law_name, params = self.config.law_for(peer.name)
            peer.session = Session(peer.name, law_name, make_law(law_name, **params), msg)
            log.info("vehicle %s: session opened with law %s", peer.name, law_name)
        if not peer.started:
            self.link.send(
                CommandRequest(Command.MISSION_START, peer.system_id), peer.name, peer.system_id
            )

    def _on_state(self, peer: Peer, msg: VehicleState) -> None:
        if peer.first_state_s is None:
            peer.first_state_s = msg.time_s
        session = peer.session
        if session is None:
            self._reject(peer, "no_announcement")
            now = self._clock()
            if now - peer.last_request_s >= 0.5:  # a restarted service asks, at a bounded rate
                peer.last_request_s = now
                self.link.send(
                    CommandRequest(Command.REQUEST_ANNOUNCEMENT, peer.system_id),
                    peer.name,
                    peer.system_id,
                )
            return
        peer.started = True
        setpoint, reason = session.on_state(msg)
        if setpoint is None:
            self._reject(peer, reason or "rejected")
            return
        self.link.send(setpoint, peer.name, peer.system_id)
        if peer.first_setpoint_s is None:
            peer.first_setpoint_s = msg.time_s
        info = session.last_info
        now = self._clock()
        if info is not None and info.residual is not None and now - peer.last_diag_s >= 1.0:
            peer.last_diag_s = now
            self.link.send(
                GuidanceDiagnostics(msg.time_s, info.residual, sum(peer.rejections.values())),
                peer.name,
                peer.system_id,
            )

    def _reject(self, peer: Peer, reason: str) -> None:
        peer.rejections[reason] += 1
        now = self._clock()
        if now - peer.last_status_s >= STATUS_INTERVAL_S:
            peer.last_status_s = now
            self.link.send(
                StatusText(MAV_SEVERITY_WARNING, f"guidance rejected state: {reason}"),
                peer.name,
                peer.system_id,
            )

    def stats(self) -> ServiceStats:
        peers = self.peers.values()
        return ServiceStats(
            vehicles=len(self.peers),
            setpoints=sum(p.session.setpoints_sent for p in peers if p.session),
            rejections={p.name: dict(p.rejections) for p in peers},
            superseded=sum(p.superseded for p in peers),
            first_state_s={p.name: p.first_state_s for p in peers},
            first_setpoint_s={p.name: p.first_setpoint_s for p in peers},
            decode_rejections=dict(self.link.rejections),
            errors=dict(self.errors),
        )
