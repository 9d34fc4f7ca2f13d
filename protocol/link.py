"""A MAVLink link: a transport plus a codec, speaking domain messages.

Frames that fail to decode are counted by reason and dropped; ``recv`` only ever returns a
whole, decoded domain message, or raises :class:`TransportTimeout`. Every frame sent or
received whole can be mirrored into a tlog.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from protocol.codec import Assembler, Codec, Incoming
from protocol.errors import DecodeError
from protocol.messages import Message
from protocol.transport import Transport


@dataclass(frozen=True)
class Received:
    peer: str
    system_id: int
    component_id: int
    message: Incoming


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
        self.rejections: Counter[str] = Counter()

    def send(self, message: Message, peer: str | None = None, target_system: int = 0) -> None:
        for frame in self.codec.encode(message, target_system=target_system):
            self.transport.send(frame, peer)
            if self._on_frame is not None:
                self._on_frame(frame)

    def recv(self, timeout_s: float) -> Received:
        """The next whole domain message; undecodable frames are counted and skipped."""
        deadline = self._clock() + timeout_s
        while True:
            datagram = self.transport.recv(max(deadline - self._clock(), 0.0))
            try:
                decoded = self.codec.decode(datagram.payload)
            except DecodeError as err:
                self.rejections[err.reason] += 1
                continue
            if self._on_frame is not None:
                self._on_frame(datagram.payload)
            message = self._assembler.feed(decoded)
            if message is not None:
                return Received(datagram.peer, decoded.system_id, decoded.component_id, message)
            # a half of a two-frame message: its other half is usually already queued
