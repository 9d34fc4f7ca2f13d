"""A MAVLink link: a transport plus a codec, speaking domain messages.

Frames that fail to decode are counted by reason, and by peer and reason, and dropped (an
``on_reject`` callback hears of each); ``recv`` only ever returns a whole, decoded domain
message, or raises :class:`TransportTimeout`. The batch calls serve a loop that handles many
vehicles per tick: ``recv_many`` waits once and decodes everything queued, ``send_many``
encodes and sends a tick's answers in one call. Every frame sent or received whole can be
mirrored into a tlog. A transport with a ``trust(peer)`` hook hears of each peer a frame has
decoded from (so a guarded UDP intake takes that source first from then on).
"""

from __future__ import annotations

import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

from protocol.codec import MAGIC_V2, Assembler, Codec, Incoming, split_frames
from protocol.errors import DecodeError, EncodeError
from protocol.messages import Message
from protocol.transport import Transport, recv_many

DEFAULT_BATCH = 1024
"""``recv_many``'s default ``max_n``: transport payloads taken per call at most."""
MAX_PEERS_COUNTED = 1024
"""Peers whose rejections are counted one by one; the rest are counted under
:data:`OTHER_PEERS` (peer names come from unauthenticated traffic, so their number is bounded)."""
OTHER_PEERS = "(other peers)"
SYSTEM_ID_OFFSET = 5
"""Where a MAVLink 2 header holds the sender's system id (magic, len, incompat, compat, seq)."""


@dataclass(frozen=True)
class Received:
    peer: str
    system_id: int
    component_id: int
    message: Incoming


class Rejection(NamedTuple):
    """A frame the codec refused: the transport peer it came from, the reason, and the system
    id its header claims (unauthenticated; None when the frame is too short to say). A tuple:
    one is made per hostile frame, three times faster than a frozen dataclass."""

    peer: str
    reason: str
    system_id: int | None


class MavlinkLink:
    def __init__(
        self,
        transport: Transport,
        codec: Codec,
        on_frame: Callable[[bytes], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.transport, self.codec = transport, codec
        self._assembler = Assembler()
        self._on_frame = on_frame
        self._clock = clock
        self._names_peers = bool(getattr(transport, "names_peers", False))
        """Whether a peer is a vehicle's name (zenoh, in memory) rather than an address (UDP):
        what picks a vehicle's key in a codec with a keystore."""
        self._trust: Callable[[str], None] | None = getattr(transport, "trust", None)
        """The transport's hook that learns each peer a frame has decoded from (signature
        checks passed), for a transport that takes known sources first (UDP's service end)."""
        self.on_reject: Callable[[Rejection], None] | None = None
        """Told of each frame the codec refuses (the service and the vehicle set it, to report
        them)."""
        self.rejections: Counter[str] = Counter()
        self.peer_rejections: dict[str, Counter[str]] = {}
        """The codec's rejections by peer, then reason (``unpaired_half`` only in the total)."""
        self._pending: deque[tuple[str, bytes]] = deque()  # frames of a payload not yet read

    @property
    def intake_drops(self) -> dict[str, int]:
        """What the transport dropped before decoding, by reason (a guarded UDP intake's,
        :mod:`protocol.udp_transport`); empty for a transport that drops nothing so."""
        drops = getattr(self.transport, "drops", None)
        return {} if drops is None else dict(drops)

    def send(self, message: Message, peer: str | None = None, target_system: int = 0) -> None:
        """Send ``message``: all its frames in one transport payload."""
        frames = self.codec.encode(
            message, target_system=target_system, peer=peer if self._names_peers else None
        )
        self.transport.send(frames[0] if len(frames) == 1 else b"".join(frames), peer)
        if self._on_frame is not None:
            for frame in frames:
                self._on_frame(frame)

    def send_many(self, items: Sequence[tuple[Message, str | None, int]]) -> None:
        """Send each ``(message, peer, target_system)``, in order, as :meth:`send` does.

        A message that cannot be encoded does not hold back the others: every other one is
        sent, then the first :class:`EncodeError` is raised. A transport error stops the batch
        at once (the rest would fail alike)."""
        encode, send, on_frame = self.codec.encode, self.transport.send, self._on_frame
        named = self._names_peers
        failed: EncodeError | None = None
        for message, peer, target_system in items:
            try:
                frames = encode(message, target_system=target_system, peer=peer if named else None)
            except EncodeError as err:
                failed = failed or err
                continue
            send(frames[0] if len(frames) == 1 else b"".join(frames), peer)
            if on_frame is not None:
                for frame in frames:
                    on_frame(frame)
        if failed is not None:
            raise failed

    def recv_many(self, timeout_s: float, max_n: int = DEFAULT_BATCH) -> list[Received]:
        """Every whole message of what the transport has queued: one wait of up to
        ``timeout_s`` for the first payload, then the others already queued (``max_n``
        payloads at most), decoded and paired as :meth:`recv` does, rejections counted by
        reason. ``[]`` when nothing came in time; it can also be ``[]`` sooner, when all that
        came was rejected or half of a pair whose other half is still to come."""
        out: list[Received] = []
        take = self._take
        while self._pending:  # what an earlier ``recv`` left of a payload
            peer, frame = self._pending.popleft()
            received = take(peer, frame)
            if received is not None:
                out.append(received)
        wait = 0.0 if out else timeout_s
        for datagram in recv_many(self.transport, wait, max_n):
            frames = split_frames(datagram.payload)
            for frame in frames:
                received = take(datagram.peer, frame)
                if received is not None:
                    out.append(received)
        return out

    def recv(self, timeout_s: float) -> Received:
        """The next whole domain message; undecodable frames are counted and skipped."""
        deadline = self._clock() + timeout_s
        while True:
            while self._pending:
                peer, frame = self._pending.popleft()
                received = self._take(peer, frame)
                if received is not None:
                    return received
            datagram = self.transport.recv(max(deadline - self._clock(), 0.0))
            frames = split_frames(datagram.payload)
            if len(frames) == 1:  # the usual case: no queue
                received = self._take(datagram.peer, frames[0])
                if received is not None:
                    return received
            else:
                self._pending.extend((datagram.peer, f) for f in frames)

    def _take(self, peer: str, frame: bytes) -> Received | None:
        """Decode one frame; a whole message, or None (rejected, or half of a pair)."""
        try:
            decoded = self.codec.decode(frame, peer if self._names_peers else None)
        except DecodeError as err:
            self._rejected(peer, err.reason, frame)
            return None
        if self._trust is not None:
            self._trust(peer)
        if self._on_frame is not None:
            self._on_frame(frame)
        evicted = self._assembler.evicted
        message = self._assembler.feed(decoded)
        if self._assembler.evicted != evicted:  # a half whose partner never came
            self.rejections["unpaired_half"] += self._assembler.evicted - evicted
        if message is None:
            return None
        return Received(peer, decoded.system_id, decoded.component_id, message)

    def _rejected(self, peer: str, reason: str, frame: bytes) -> None:
        self.rejections[reason] += 1
        counts = self.peer_rejections.get(peer)
        if counts is None:
            if len(self.peer_rejections) >= MAX_PEERS_COUNTED:
                peer = OTHER_PEERS
            counts = self.peer_rejections.setdefault(peer, Counter())
        counts[reason] += 1
        if self.on_reject is not None:
            v2 = len(frame) > SYSTEM_ID_OFFSET and frame[0] == MAGIC_V2
            self.on_reject(Rejection(peer, reason, frame[SYSTEM_ID_OFFSET] if v2 else None))
