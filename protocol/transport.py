"""One small transport interface, used as a context manager, and the in-memory transport.

A transport moves opaque frames (bytes) between named peers. A vehicle-side endpoint has one
peer (its guidance); a service-side endpoint hears many vehicles, and each received
:class:`Datagram` names the vehicle it came from so replies can be addressed to it.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Protocol, Self

from protocol.closing import Closing
from protocol.errors import TransportClosed, TransportTimeout


@dataclass(frozen=True)
class Datagram:
    peer: str
    payload: bytes


class Transport(Protocol):
    def send(self, payload: bytes, peer: str | None = None) -> None:
        """Send one frame; ``peer`` selects the vehicle on service-side endpoints."""
        ...

    def recv(self, timeout_s: float) -> Datagram:
        """Next frame; raises :class:`TransportTimeout` when none arrives in time."""
        ...

    def close(self) -> None: ...

    def __enter__(self) -> Self: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...


class BoundedInbox:
    """A bounded queue that drops the oldest frame when full and counts the drops.

    Transport callbacks hand frames here and return at once: they never block. ``notify``,
    when set, is called after each frame is queued (it too must only enqueue and return).
    """

    def __init__(self, capacity: int = 4096) -> None:
        self._queue: queue.Queue[Datagram] = queue.Queue(maxsize=capacity)
        self._lock = threading.Lock()
        self.dropped = 0
        self.notify: Callable[[], None] | None = None

    def put(self, datagram: Datagram) -> None:
        with self._lock:
            while True:
                try:
                    self._queue.put_nowait(datagram)
                    break
                except queue.Full:
                    try:
                        self._queue.get_nowait()
                        self.dropped += 1
                    except queue.Empty:
                        pass
        notify = self.notify
        if notify is not None:
            notify()

    def get(self, timeout_s: float) -> Datagram:
        try:
            return self._queue.get(timeout=max(timeout_s, 0.0))
        except queue.Empty:
            raise TransportTimeout(f"no frame within {timeout_s} s") from None


class MemoryBus:
    """In-process switchboard for tests: named vehicle endpoints and one service endpoint."""

    SERVICE = "service"

    def __init__(self) -> None:
        self._inboxes: dict[str, BoundedInbox] = {}
        self._lock = threading.Lock()

    def endpoint(self, name: str) -> MemoryTransport:
        """``MemoryBus.SERVICE`` for the service side, any other name for a vehicle."""
        with self._lock:
            inbox = self._inboxes.setdefault(name, BoundedInbox())
        return MemoryTransport(self, name, inbox)

    def deliver(self, sender: str, payload: bytes, peer: str | None) -> None:
        target = self.SERVICE if sender != self.SERVICE else peer
        if target is None:
            raise ValueError("the service endpoint must name the vehicle it sends to")
        with self._lock:
            inbox = self._inboxes.get(target)
            if inbox is None:
                inbox = self._inboxes[target] = BoundedInbox()
        inbox.put(Datagram(sender if sender != self.SERVICE else self.SERVICE, payload))


class MemoryTransport(Closing):
    def __init__(self, bus: MemoryBus, name: str, inbox: BoundedInbox) -> None:
        self._bus, self.name, self._inbox = bus, name, inbox
        self._closed = False

    def send(self, payload: bytes, peer: str | None = None) -> None:
        if self._closed:
            raise TransportClosed(self.name)
        self._bus.deliver(self.name, payload, peer)

    def recv(self, timeout_s: float) -> Datagram:
        if self._closed:
            raise TransportClosed(self.name)
        return self._inbox.get(timeout_s)

    def set_notify(self, callback: Callable[[], None] | None) -> None:
        """Call ``callback`` whenever a frame is queued here (see :mod:`sim_vehicle.fleet`)."""
        self._inbox.notify = callback

    def close(self) -> None:
        self._closed = True
