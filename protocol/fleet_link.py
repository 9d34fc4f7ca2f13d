"""The links of a fleet of N vehicles in one process, as the benchmarks' load generators hold
them: over zenoh, one session putting on each vehicle's key (``session.put``, no publisher per
vehicle: in zenoh-python that costs about ten times as much at a thousand vehicles) and one
subscriber for all; over UDP, a socket per vehicle. Vehicles are addressed by index. A
generator sends a turn's payloads in one :meth:`FleetLink.send_many` and sleeps in
:meth:`FleetLink.wait` until something arrives or its next send is due."""

from __future__ import annotations

import contextlib
import resource
import select
import socket
import time
from collections.abc import Iterator, Sequence
from dataclasses import replace
from typing import Any, Literal, Protocol

import zenoh

from protocol import keys
from protocol.credentials import ZenohLogin
from protocol.errors import TransportTimeout
from protocol.zenoh_transport import ZenohConfig, ZenohFleetInbox, open_session

Transport = Literal["zenoh", "udp"]
INBOX_CAPACITY = 1 << 16
FALLBACK_POLL_S = 0.0005
"""How long :meth:`ZenohFleet.wait` sleeps at most when the inbox cannot wake it [s]."""


def vehicle_names(n: int, prefix: str = "cap") -> list[str]:
    return [f"{prefix}-{i:05d}" for i in range(n)]


class FleetLink(Protocol):
    """How the generator's N vehicles reach the service: by vehicle index."""

    def send(self, index: int, payload: bytes) -> None: ...

    def send_many(self, items: Sequence[tuple[int, bytes]]) -> None:
        """Send each (vehicle index, payload), in order."""
        ...

    def wait(self, timeout_s: float) -> None:
        """Return when something may have arrived, or after ``timeout_s``."""
        ...

    def drain(self) -> Iterator[tuple[int, bytes]]:
        """What has arrived, without waiting: (vehicle index, payload)."""
        ...

    def discard(self) -> int:
        """Take what has arrived, without waiting or reading it: how many payloads."""
        ...

    def heard(self) -> bool:
        """Whether the service can hear vehicle 0 yet."""
        ...

    def close(self) -> None: ...


class ZenohFleet:
    """``session.put`` on each vehicle's ``pdg/<name>/mavlink/out`` key (congestion control
    ``BLOCK``, as the vehicles' own publishers), and the process's one
    :class:`ZenohFleetInbox` on every vehicle's ``in`` key. One publisher, vehicle 0's, is
    declared only to tell when the service hears the fleet (:meth:`heard`); nothing is sent
    through it."""

    def __init__(self, session: zenoh.Session, names: list[str]) -> None:
        self._session = session
        self._index = {name: i for i, name in enumerate(names)}
        self._keys = [keys.vehicle_out(name) for name in names]
        self._block = zenoh.CongestionControl.BLOCK
        self._probe: Any = None
        self._inbox: ZenohFleetInbox | None = None
        try:
            self._probe = session.declare_publisher(self._keys[0])
            self._inbox = ZenohFleetInbox(session, INBOX_CAPACITY)
        except BaseException:
            self.close()
            raise
        self._inbox_wait = getattr(self._inbox, "wait", None)

    def send(self, index: int, payload: bytes) -> None:
        self._session.put(self._keys[index], payload, congestion_control=self._block)

    def send_many(self, items: Sequence[tuple[int, bytes]]) -> None:
        put, keys_, block = self._session.put, self._keys, self._block
        for index, payload in items:
            put(keys_[index], payload, congestion_control=block)

    def wait(self, timeout_s: float) -> None:
        if timeout_s <= 0.0:
            return
        if self._inbox_wait is not None:
            self._inbox_wait(timeout_s)
        else:
            time.sleep(min(timeout_s, FALLBACK_POLL_S))

    def drain(self) -> Iterator[tuple[int, bytes]]:
        assert self._inbox is not None, "drained after close"
        for name, payload in self._inbox.drain():
            index = self._index.get(name)
            if index is not None:
                yield index, payload

    def discard(self) -> int:
        assert self._inbox is not None, "drained after close"
        return self._inbox.discard()

    def heard(self) -> bool:
        return self._probe is not None and bool(self._probe.matching_status.matching)

    def close(self) -> None:
        if self._inbox is not None:
            self._inbox.close()
            self._inbox = None
        if self._probe is not None:
            with contextlib.suppress(zenoh.ZError):  # already gone with its session
                self._probe.undeclare()
            self._probe = None


class UdpFleet:
    """A non-blocking UDP socket per vehicle on loopback, connected to the service's address
    (so each vehicle is its own ``host:port`` peer, as for ``pdg vehicle --transport udp``);
    arrivals found with one epoll over all of them."""

    def __init__(self, n: int, service: tuple[str, int]) -> None:
        _allow_open_files(n + 256)
        self._sockets: list[socket.socket] = []
        self._poll = select.epoll()
        self._by_fd: dict[int, int] = {}
        try:
            for i in range(n):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._sockets.append(sock)
                sock.setblocking(False)
                sock.bind(("127.0.0.1", 0))
                sock.connect(service)
                self._poll.register(sock.fileno(), select.EPOLLIN)
                self._by_fd[sock.fileno()] = i
        except BaseException:
            self.close()
            raise

    def send(self, index: int, payload: bytes) -> None:
        with contextlib.suppress(BlockingIOError, ConnectionRefusedError):  # lost, as UDP is
            self._sockets[index].send(payload)

    def send_many(self, items: Sequence[tuple[int, bytes]]) -> None:
        sockets = self._sockets
        for index, payload in items:
            try:
                sockets[index].send(payload)
            except (BlockingIOError, ConnectionRefusedError):
                continue  # lost, as UDP is

    def wait(self, timeout_s: float) -> None:
        if timeout_s > 0.0:
            self._poll.poll(timeout_s, 1)

    def drain(self) -> Iterator[tuple[int, bytes]]:
        for fd, _ in self._poll.poll(0):
            index = self._by_fd[fd]
            sock = self._sockets[index]
            while True:
                try:
                    payload = sock.recv(65_535)
                except (BlockingIOError, ConnectionRefusedError):
                    break
                yield index, payload

    def discard(self) -> int:
        return sum(1 for _ in self.drain())

    def heard(self) -> bool:
        return True  # nothing to match: the service's socket is bound before it logs it is up

    def close(self) -> None:
        self._poll.close()
        for sock in self._sockets:
            sock.close()
        self._sockets = []


@contextlib.contextmanager
def fleet_link(
    transport: Transport, port: int, n: int, login: ZenohLogin | None = None
) -> Iterator[FleetLink]:
    """N vehicles' link to a service on loopback ``port`` (its embedded zenoh listener, with
    ``login`` when it asks for one, or its UDP socket), closed on leaving, with the zenoh
    session it opened."""
    with contextlib.ExitStack() as stack:
        fleet: FleetLink
        if transport == "udp":
            fleet = UdpFleet(n, ("127.0.0.1", port))
        else:
            config = ZenohConfig.embedded_vehicle(port)
            if login is not None:
                config = replace(config, user=login.user, password=login.password)
            session = open_session(config)
            stack.callback(session.close)
            fleet = ZenohFleet(session, vehicle_names(n))
        stack.callback(fleet.close)
        yield fleet


def wait_heard(fleet: FleetLink, timeout_s: float) -> None:
    """Wait until the service hears the first vehicle; else TransportTimeout."""
    deadline = time.monotonic() + timeout_s
    while not fleet.heard():
        if time.monotonic() > deadline:
            raise TransportTimeout("the service does not hear the generator")
        time.sleep(0.02)


def _allow_open_files(count: int) -> None:
    """Raise the soft limit on open files to ``count`` (up to the hard limit) if it is lower."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != resource.RLIM_INFINITY and soft < count:
        wanted = count if hard == resource.RLIM_INFINITY else min(count, hard)
        resource.setrlimit(resource.RLIMIT_NOFILE, (wanted, hard))
