"""The guidance service: one process, one link, any number of vehicles.

Vehicles are discovered from their traffic. Each gets a :class:`~service.session.Session` when
its announcement arrives; the service then starts its mission with COMMAND_LONG
(MISSION_START) and answers every accepted state with a setpoint that echoes its stamp (and,
at 1 Hz, the law's diagnostics as PDG_GUIDANCE_DIAG).
The loop is a batched tick: it waits for traffic, takes everything queued, admits each state
through its vehicle's gate, steps each law once over all the vehicles that fly it
(:class:`~service.law_group.LawGroup`), and sends every answer of the tick together.
Nothing that arrives can raise out of the loop: bad frames and bad states are counted by
reason (and peer), logged as rate-limited warnings, and reported with STATUSTEXT to the
vehicles the service has sessions with (never to a source it has not authenticated). Each
vehicle's HEARTBEAT keeps its own phase in the period, spread over it, so the service never
stops to greet a whole fleet at once.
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

from protocol.link import MAX_PEERS_COUNTED, OTHER_PEERS, MavlinkLink, Received, Rejection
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
from protocol.rate_limit import RateLimitedCounts
from service.config import ServiceConfig
from service.guidance import make_law
from service.guidance.batch import ObservationBatch
from service.law_group import LawGroup
from service.session import Session

log = logging.getLogger(__name__)

MAV_SEVERITY_WARNING = 4
STATUS_INTERVAL_S = 1.0
"""At most one STATUSTEXT per vehicle, and one warning per (peer, reason), in this time [s]."""
STATS_INTERVAL_S = 1.0
"""How often :meth:`GuidanceServer.serve` hands its counters to ``report`` [s]."""
KEY_MISMATCH_FRAMES = 3
"""A peer never heard correctly whose frames failed the signature check this often is said
to hold another key."""
SYSTEM_ID_LEASE_S = 3.0
"""How long a vehicle keeps its system id against another that claims it, after it was last
heard [s]; a vehicle silent for longer (its process gone, or restarted on a new UDP port) gives
it up to the claimant."""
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
    refused_state: VehicleState | None = None
    """The latest state refused for want of a session: answered as soon as the announcement
    opens one (after a service restart, in the sample the vehicle re-announces, not the next)."""
    last_heard_s: float = -1e9  # service clock when it last spoke as its system id
    component_id: int = 1  # of the first frame heard: with the system id, its MAVLink source
    degraded_reported: bool = False  # the law's degraded mode has been reported for its session


@dataclass(frozen=True)
class ServiceStats:
    """What a service run did: vehicles heard, setpoints sent, and every rejection by reason
    (per vehicle for state checks; for undecodable frames per link and per peer); wall times
    are monotonic seconds of the service process."""

    vehicles: int
    setpoints: int
    rejections: dict[str, dict[str, int]]
    superseded: int
    first_state_s: dict[str, float | None]
    first_setpoint_s: dict[str, float | None]
    decode_rejections: dict[str, int]
    decode_rejections_by_peer: dict[str, dict[str, int]]
    intake_drops: dict[str, int]
    """Datagrams the transport dropped before decoding, by reason (UDP's guarded intake)."""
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
        self._system_holders: dict[tuple[int, int], Peer] = {}
        """The vehicle that speaks as each (system, component) (:meth:`_holds_system_id`)."""
        self._warnings: RateLimitedCounts[tuple[str, str, str]] = RateLimitedCounts(
            STATUS_INTERVAL_S, clock
        )
        """Rejections held for the next warning, by ("frame" or "message", peer, reason)."""
        self._claimed_system: dict[str, int | None] = {}
        """The system id the last refused frame of each peer claimed (for the warning)."""
        self._peers_are_vehicles = bool(getattr(link.transport, "names_peers", False))
        """Whether a peer is a vehicle's own key (zenoh) rather than a source address (UDP).
        Only then does a vehicle whose key differs get a HEARTBEAT with each warning about it,
        signed with the key this service holds, so that it can say why it is not started; a
        source address that has not authenticated itself is never answered."""
        link.on_reject = self._on_frame_rejected

    # -- the loop --------------------------------------------------------------------------
    def serve(
        self,
        stop: threading.Event,
        poll_s: float = 0.05,
        report: Callable[[ServiceStats], None] | None = None,
    ) -> None:
        """Run until ``stop`` is set. Returns within about ``poll_s`` of it. ``report``, if
        given, is handed the counters every :data:`STATS_INTERVAL_S` while it runs."""
        log.info("guidance service up (default law %s)", self.config.default_law)
        next_report_s = self._clock()
        while not stop.is_set():
            self._heartbeat()
            now = self._clock()
            if report is not None and now >= next_report_s:
                next_report_s = now + STATS_INTERVAL_S
                try:
                    report(self.stats())
                except Exception:
                    self.errors["report"] += 1
                    log.exception("stats report failed")
            try:
                batch = self.link.recv_many(poll_s, MAX_BATCH)
            except Exception:
                self.errors["transport"] += 1
                log.exception("transport error")
                continue
            self.tick(batch)
            for key, count in self._warnings.due():
                self._warn(*key, count)
        log.info("guidance service stopping: %s", self.stats())

    def tick(self, batch: list[Received]) -> None:
        """Handle one batch of received messages: every state admitted is stepped with the
        others of its law group in one ``step_many``, and all the answers go out together."""
        states: dict[LawGroup, list[tuple[Peer, VehicleState]]] = {}
        now = self._clock()
        for rx in self._superseding(batch):
            try:
                peer = self._peer(rx)
                if not self._holds_system_id(peer, now):
                    self._reject(peer, "system_id_in_use")
                    continue
                if isinstance(rx.message, VehicleState) and rx.system_id == peer.system_id:
                    state: VehicleState | None = rx.message
                else:
                    self._handle(peer, rx)
                    state = self._answerable_refused_state(peer)
                if state is not None:
                    admitted = self._admit_state(peer, state)
                    if admitted is not None:
                        states.setdefault(admitted.group, []).append((peer, state))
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
            peer = self.peers[name]
            try:  # addressed to its system: with one key per vehicle, that picks the key
                self.link.send(
                    Heartbeat(is_guidance=True, active=peer.started), name, peer.system_id
                )
            except Exception:  # one vehicle's heartbeat never stops the others, or the loop
                self.errors["heartbeat"] += 1
                log.exception("heartbeat to %s failed", name)
            due += period * (math.floor((now - due) / period) + 1)  # next in phase after now
            heapq.heapreplace(self._heartbeats, (max(due, now + 1e-9), index, name))

    # -- dispatch --------------------------------------------------------------------------
    def _peer(self, rx: Received) -> Peer:
        peer = self.peers.get(rx.peer)
        if peer is None:
            peer = self.peers[rx.peer] = Peer(rx.peer, rx.system_id, component_id=rx.component_id)
            index = len(self.peers) - 1
            phase = (index * GOLDEN_FRACTION) % 1.0 * self.config.heartbeat_s
            heapq.heappush(self._heartbeats, (self._clock() + phase, index, rx.peer))
            log.info("discovered vehicle %s (system %d)", rx.peer, rx.system_id)
        return peer

    def _holds_system_id(self, peer: Peer, now: float) -> bool:
        """Whether ``peer`` may speak as its MAVLink source (system and component id, as it
        first spoke): no other vehicle heard within :data:`SYSTEM_ID_LEASE_S` holds it. A second
        vehicle with the same ids (another process numbering its vehicles alike) is refused
        until the first has been silent that long."""
        source = (peer.system_id, peer.component_id)
        holder = self._system_holders.get(source)
        if (
            holder is not None
            and holder is not peer
            and now - holder.last_heard_s < SYSTEM_ID_LEASE_S
        ):
            return False
        if holder is not peer:
            self._system_holders[source] = peer
            if holder is not None:
                log.info("system %d: %s takes over from %s", peer.system_id, peer.name, holder.name)
        peer.last_heard_s = now
        return True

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
            peer.degraded_reported = False
            log.info("vehicle %s: session opened with law %s", peer.name, law_name)
        if not peer.started:
            self._send(CommandRequest(Command.MISSION_START, peer.system_id), peer)

    def _admit_state(self, peer: Peer, msg: VehicleState) -> Session | None:
        """The session that is to answer ``msg``, or None (rejected, or no session yet)."""
        if peer.first_state_s is None:
            peer.first_state_s = msg.time_s
        session = peer.session
        if session is None:
            peer.refused_state = msg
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

    def _answerable_refused_state(self, peer: Peer) -> VehicleState | None:
        """``peer``'s refused state once it has a session, taken so that it is admitted once."""
        state = peer.refused_state
        if state is None or peer.session is None:
            return None
        peer.refused_state = None
        return state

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
        for (peer, state), ok, force, residual, degraded in zip(
            members,
            step.ok.tolist(),
            step.force_n,
            step.residual.tolist(),
            step.degraded.tolist(),
            strict=True,
        ):
            session = peer.session
            if not ok or session is None:
                self._reject(peer, "law_error")
                continue
            if degraded and not peer.degraded_reported:
                peer.degraded_reported = True
                text = "guidance degraded: no braking gate at any thrust, aiming at the target"
                log.warning("vehicle %s: %s", peer.name, text)
                self._send(StatusText(MAV_SEVERITY_WARNING, text), peer)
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
        count = self._warnings.add(("message", peer.name, reason))
        if count:
            self._warn("message", peer.name, reason, count)
        self._status(peer, f"guidance rejected state: {reason}")

    def _on_frame_rejected(self, rejection: Rejection) -> None:
        """A frame the link refused: a rate-limited warning, and a STATUSTEXT when it came on
        the link of a vehicle with a session (a source never heard correctly is told nothing).
        Sources are warned about one by one up to :data:`MAX_PEERS_COUNTED` of them, the rest
        together, so that a flood from ever new source addresses keeps nothing per source."""
        label = rejection.peer
        crowded = len(self._claimed_system) >= MAX_PEERS_COUNTED
        if crowded and label not in self._claimed_system and label not in self.peers:
            label = OTHER_PEERS
        self._claimed_system[label] = rejection.system_id
        count = self._warnings.add(("frame", label, rejection.reason))
        if count:
            self._warn("frame", label, rejection.reason, count)
        peer = self.peers.get(rejection.peer)
        if peer is not None and peer.session is not None:
            self._status(peer, f"guidance rejected frame: {rejection.reason}")

    def _status(self, peer: Peer, text: str) -> None:
        """A warning STATUSTEXT to ``peer``, at most one per :data:`STATUS_INTERVAL_S`."""
        now = self._clock()
        if now - peer.last_status_s >= STATUS_INTERVAL_S:
            peer.last_status_s = now
            self._send(StatusText(MAV_SEVERITY_WARNING, text), peer)

    def _warn(self, kind: str, peer: str, reason: str, count: int) -> None:
        """The warning for ``count`` rejections of ``reason`` from ``peer`` since the last one;
        for a peer never heard correctly whose frames keep failing the signature check, it
        says that the key differs."""
        if kind == "message":
            log.warning("rejected %d message(s) from vehicle %s: %s", count, peer, reason)
            return
        system = self._claimed_system.get(peer)
        source = peer if system is None else f"{peer} (system {system})"
        counts = self.link.peer_rejections.get(peer)
        failed = 0 if counts is None else counts["bad_signature"]
        if reason == "bad_signature" and peer not in self.peers and failed >= KEY_MISMATCH_FRAMES:
            log.warning(
                "rejected %d frame(s) from vehicle %s: bad_signature: its frames keep failing "
                "the signature check: its key differs from the one this service holds",
                count,
                source,
            )
            if self._peers_are_vehicles:  # so that the vehicle can tell too (see __init__)
                self._outgoing.append((Heartbeat(is_guidance=True, active=False), peer, 0))
            return
        log.warning("rejected %d frame(s) from %s: %s", count, source, reason)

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
            decode_rejections_by_peer={p: dict(c) for p, c in self.link.peer_rejections.items()},
            intake_drops=self.link.intake_drops,
            errors=dict(self.errors),
        )
