"""One small transport interface, used as a context manager, and the in-memory transport.

A transport moves opaque frames (bytes) between named peers. A vehicle-side endpoint has one
peer (its guidance); a service-side endpoint hears many vehicles, and each received
:class:`Datagram` names the vehicle it came from so replies can be addressed to it.

Every transport of this package also offers ``recv_many(timeout_s, max_n)``
(:class:`BatchTransport`): one wait for the first frame, then whatever else is queued, without
waiting again. :func:`recv_many` gives the same for a transport that has only ``recv`` (a
wrapper such as :class:`~protocol.faults.FaultyTransport`).
"""

from __future__ import annotations

import threading
import time
from collections import deque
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


class BatchTransport(Transport, Protocol):
    def recv_many(self, timeout_s: float, max_n: int) -> list[Datagram]:
        """Wait up to ``timeout_s`` for the first frame, then take whatever else is queued
        without waiting again, ``max_n`` at most; ``[]`` when nothing came in time."""
        ...


def recv_many(transport: Transport, timeout_s: float, max_n: int) -> list[Datagram]:
    """``transport.recv_many`` where it has one; else one ``recv(timeout_s)`` and then
    ``recv(0.0)`` until it times out or ``max_n`` frames are taken."""
    batch = getattr(transport, "recv_many", None)
    if batch is not None:
        return list(batch(timeout_s, max_n))
    out: list[Datagram] = []
    wait = timeout_s
    while len(out) < max_n:
        try:
            out.append(transport.recv(wait))
        except TransportTimeout:
            break
        wait = 0.0
    return out


class BoundedInbox:
    """A bounded FIFO of frames that drops the oldest when full and counts the drops.

    ``put`` never blocks and never waits for a reader: transport callbacks hand frames here
    and return at once. Readers wait on a condition that ``put`` signals (no polling).
    ``notify``, when set, is called after each frame is queued (it too must only enqueue and
    return).
    """

    def __init__(self, capacity: int = 4096) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self._items: deque[Datagram] = deque()
        self._capacity = capacity
        self._ready = threading.Condition(threading.Lock())
        self._waiting = 0
        self.dropped = 0
        self.notify: Callable[[], None] | None = None

    def __len__(self) -> int:
        return len(self._items)

    def put(self, datagram: Datagram) -> None:
        with self._ready:
            if len(self._items) >= self._capacity:
                self._items.popleft()
                self.dropped += 1
            self._items.append(datagram)
            if self._waiting:
                self._ready.notify()
        notify = self.notify
        if notify is not None:
            notify()

    def get(self, timeout_s: float) -> Datagram:
        """The oldest frame, waiting up to ``timeout_s``; else :class:`TransportTimeout`."""
        with self._ready:
            if not self._items and not self._wait(timeout_s):
                raise TransportTimeout(f"no frame within {timeout_s} s")
            return self._items.popleft()

    def get_many(self, timeout_s: float, max_n: int) -> list[Datagram]:
        """Up to ``max_n`` frames, oldest first, waiting up to ``timeout_s`` for the first."""
        with self._ready:
            if not self._items and not self._wait(timeout_s):
                return []
            items = self._items
            if len(items) <= max_n:
                out = list(items)
                items.clear()
                return out
            return [items.popleft() for _ in range(max_n)]

    def _wait(self, timeout_s: float) -> bool:
        """With the lock held: wait until a frame is queued or ``timeout_s`` has passed."""
        if timeout_s <= 0.0:
            return False
        deadline = time.monotonic() + timeout_s
        self._waiting += 1
        try:
            while not self._items:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    return False
                self._ready.wait(remaining)
            return True
        finally:
            self._waiting -= 1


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
    names_peers = True
    """Peers are endpoint names, as zenoh's vehicle names are."""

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

    def recv_many(self, timeout_s: float, max_n: int) -> list[Datagram]:
        """Wait up to ``timeout_s`` for the first frame, then take what else is queued."""
        if self._closed:
            raise TransportClosed(self.name)
        return self._inbox.get_many(timeout_s, max_n)

    def set_notify(self, callback: Callable[[], None] | None) -> None:
        """Call ``callback`` whenever a frame is queued here (see :mod:`sim_vehicle.fleet`)."""
        self._inbox.notify = callback

    def close(self) -> None:
        self._closed = True
