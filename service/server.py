"""The guidance service: one process, one link, any number of vehicles.

Vehicles are discovered from their traffic. Each gets a :class:`~service.session.Session` when
its announcement arrives; the service then starts its mission with COMMAND_LONG
(MISSION_START) and answers every accepted state with a setpoint that echoes its stamp (and,
at 1 Hz, the law's diagnostics as PDG_GUIDANCE_DIAG).
The loop is a batched tick: it waits for traffic, takes everything queued, admits each state
through its vehicle's gate, steps each law once over all the vehicles that fly it
(:class:`~service.law_group.LawGroup`), and sends every answer of the tick together.
Nothing that arrives can raise out of the loop: bad frames and bad states are counted by
reason and reported with STATUSTEXT. Each vehicle's HEARTBEAT keeps its own phase in the
period, spread over it, so the service never stops to greet a whole fleet at once.
"""

from __future__ import annotations

import heapq
import json
import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from protocol.link import MavlinkLink, Received
from protocol.messages import (
    Announcement,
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
from service.config import ServiceConfig
from service.guidance import make_law
from service.guidance.batch import ObservationBatch
from service.law_group import LawGroup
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
    setpoints: int = 0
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
        self._groups: dict[tuple[str, str], LawGroup] = {}
        self._outgoing: list[tuple[Message, str, int]] = []

    # -- the loop --------------------------------------------------------------------------
    def serve(self, stop: threading.Event, poll_s: float = 0.05) -> None:
        """Run until ``stop`` is set. Returns within about ``poll_s`` of it."""
        log.info("guidance service up (default law %s)", self.config.default_law)
        while not stop.is_set():
            self._heartbeat()
            try:
                batch = self.link.recv_many(poll_s, MAX_BATCH)
            except Exception:
                self.errors["transport"] += 1
                log.exception("transport error")
                continue
            self.tick(batch)
        log.info("guidance service stopping: %s", self.stats())

    def tick(self, batch: list[Received]) -> None:
        """Handle one batch of received messages: every state admitted is stepped with the
        others of its law group in one ``step_many``, and all the answers go out together."""
        states: dict[LawGroup, list[tuple[Peer, VehicleState]]] = {}
        for rx in self._superseding(batch):
            try:
                peer = self._peer(rx)
                if isinstance(rx.message, VehicleState) and rx.system_id == peer.system_id:
                    admitted = self._admit_state(peer, rx.message)
                    if admitted is not None:
                        states.setdefault(admitted.group, []).append((peer, rx.message))
                else:
                    self._handle(peer, rx)
            except Exception:  # never let one message take the service down
                self.errors["handler"] += 1
                log.exception("error handling %s from %s", type(rx.message).__name__, rx.peer)
        for group, members in states.items():
            try:
                self._step_group(group, members)
            except Exception:
                self.errors["handler"] += 1
                log.exception("error stepping law %s", group.law.name)
        if self._outgoing:
            outgoing, self._outgoing = self._outgoing, []
            try:
                self.link.send_many(outgoing)
            except Exception:
                self.errors["transport"] += 1
                log.exception("transport error")

    def handle(self, rx: Received) -> None:
        """Handle one received message at once (a tick of one)."""
        self.tick([rx])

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

    def _handle(self, peer: Peer, rx: Received) -> None:
        """Any message but an admissible state."""
        msg = rx.message
        if rx.system_id != peer.system_id:  # one vehicle name, one MAVLink system
            self._reject(peer, "wrong_system")
        elif isinstance(msg, Announcement):
            self._on_announcement(peer, msg)
        elif isinstance(msg, CommandAck):
            if msg.command is Command.MISSION_START and msg.result is CommandResult.ACCEPTED:
                peer.started = True
        elif isinstance(msg, CommandRequest):
            result = CommandResult.UNSUPPORTED
            if msg.command is Command.ABORT and peer.session is not None:
                peer.session, peer.started, result = None, False, CommandResult.ACCEPTED
            self._send(CommandAck(msg.command, result), peer)

    def _send(self, message: Message, peer: Peer) -> None:
        """Queue ``message`` for ``peer``; the tick sends all it queued together."""
        self._outgoing.append((message, peer.name, peer.system_id))

    def _group(self, law_name: str, params: Mapping[str, Any]) -> LawGroup:
        """The group of ``law_name`` with ``params``: vehicles with equal laws share one."""
        key = (law_name, json.dumps(params, sort_keys=True, default=repr))
        group = self._groups.get(key)
        if group is None:
            group = self._groups[key] = LawGroup(make_law(law_name, **params))
        return group

    def _on_announcement(self, peer: Peer, msg: Announcement) -> None:
        if peer.session is None or peer.session.announcement != msg:
            law_name, params = self.config.law_for(peer.name)
            peer.session = Session(peer.name, law_name, self._group(law_name, params), msg)
            log.info("vehicle %s: session opened with law %s", peer.name, law_name)
        if not peer.started:
            self._send(CommandRequest(Command.MISSION_START, peer.system_id), peer)

    def _admit_state(self, peer: Peer, msg: VehicleState) -> Session | None:
        """The session that is to answer ``msg``, or None (rejected, or no session yet)."""
        if peer.first_state_s is None:
            peer.first_state_s = msg.time_s
        session = peer.session
        if session is None:
            self._reject(peer, "no_announcement")
            now = self._clock()
            if now - peer.last_request_s >= 0.5:  # a restarted service asks, at a bounded rate
                peer.last_request_s = now
                self._send(CommandRequest(Command.REQUEST_ANNOUNCEMENT, peer.system_id), peer)
            return None
        peer.started = True
        reason = session.admit(msg)
        if reason is not None:
            self._reject(peer, reason)
            return None
        return session

    def _step_group(self, group: LawGroup, members: list[tuple[Peer, VehicleState]]) -> None:
        """One ``step_many`` for the admitted states of ``group``'s vehicles, and their
        setpoints (and, at 1 Hz per vehicle, the law's diagnostics)."""
        observations = ObservationBatch(
            np.array([s.time_s for _, s in members]),
            np.array([s.r_m for _, s in members], dtype=float).reshape(-1, 2),
            np.array([s.v_m_s for _, s in members], dtype=float).reshape(-1, 2),
            np.array([s.mass_kg for _, s in members]),
        )
        step = group.step([peer.name for peer, _ in members], observations)
        now = self._clock()
        for (peer, state), ok, force, residual in zip(
            members, step.ok.tolist(), step.force_n, step.residual.tolist(), strict=True
        ):
            session = peer.session
            if not ok or session is None:
                self._reject(peer, "law_error")
                continue
            peer.setpoints += 1
            self._send(Setpoint(state.time_s, force, SetpointKind.FORCE), peer)
            if peer.first_setpoint_s is None:
                peer.first_setpoint_s = state.time_s
            if math.isfinite(residual) and now - peer.last_diag_s >= 1.0:
                peer.last_diag_s = now
                rejected = sum(peer.rejections.values())
                self._send(GuidanceDiagnostics(state.time_s, residual, rejected), peer)

    def _reject(self, peer: Peer, reason: str) -> None:
        peer.rejections[reason] += 1
        now = self._clock()
        if now - peer.last_status_s >= STATUS_INTERVAL_S:
            peer.last_status_s = now
            self._send(StatusText(MAV_SEVERITY_WARNING, f"guidance rejected state: {reason}"), peer)

    def stats(self) -> ServiceStats:
        peers = self.peers.values()
        return ServiceStats(
            vehicles=len(self.peers),
            setpoints=sum(p.setpoints for p in peers),
            rejections={p.name: dict(p.rejections) for p in peers},
            superseded=sum(p.superseded for p in peers),
            first_state_s={p.name: p.first_state_s for p in peers},
            first_setpoint_s={p.name: p.first_setpoint_s for p in peers},
            decode_rejections=dict(self.link.rejections),
            errors=dict(self.errors),
        )
