"""Plain UDP MAVLink, one payload of whole frames per datagram (docs/sitl.md, Wire contract):
the endpoint ground tools (MAVProxy, MAVSDK) use.

:class:`UdpVehicleTransport` binds ``local`` and sends to ``remote`` (like a SITL autopilot's
``udpout``; a ground tool listening there answers to the source address).
:class:`UdpServiceTransport` binds one address and hears any number of vehicles; each
:class:`Datagram`'s ``peer`` is the source as ``"host:port"`` (``"[host]:port"`` for IPv6),
which :meth:`UdpServiceTransport.send` takes back as the destination.

The socket is non-blocking; ``recv`` waits with ``poll`` up to its timeout and raises
:class:`TransportTimeout`; ``recv_many`` waits the same way for the first datagram, then reads
on until the socket would block (``max_n`` at most); ``send`` never blocks (a full send buffer
is a :class:`TransportError`). No background thread. Port 0 binds a free port:
:attr:`local_address` tells which.

The guidance service's endpoint is guarded (``intake``, :mod:`protocol.intake_budget`): a
source becomes known when the link says so (:meth:`UdpServiceTransport.trust`: a frame from it
decoded and passed the signature checks), and each known source gets a socket of its own,
bound to the service's address with ``SO_REUSEPORT`` and connected to the source, so the kernel
queues its datagrams apart from the rest (Linux delivers a datagram to the socket connected to
its source before an unconnected one): a flood that overfills the shared socket's buffer costs
the known vehicles nothing there. One pass reads the ready known sockets first, then up to
``reads_per_pass`` datagrams from the shared socket, each sorted as it comes: a known source's
(at most ``known_per_pass`` per source and pass, its own socket's included) ahead of the rest;
a stranger's that is no MAVLink 2 frame dropped without decoding; the others only as the
strangers' budget allows. Every drop is counted by reason (:attr:`UdpServiceTransport.drops`).
The shared socket is read at most ``shared_per_window`` datagrams per window; once that is
spent, only the known sources' sockets are waited on until the next window, and the kernel
drops what overfills the shared buffer. So a flood costs the service a bounded share of a core
whatever its rate, and ``recv_many`` returns within about its timeout.
"""

from __future__ import annotations

import select
import socket
import time
from collections import Counter, OrderedDict, deque
from collections.abc import Callable

from protocol.closing import Closing
from protocol.codec import MAGIC_V2
from protocol.errors import TransportClosed, TransportError, TransportTimeout
from protocol.intake_budget import (
    KNOWN_LIMIT,
    NOT_MAVLINK2,
    IntakeLimits,
    StrangerBudget,
    WindowQuota,
)
from protocol.transport import Datagram

Address = tuple[str, int]
MAX_DATAGRAM = 65_535


def format_peer(address: tuple[str, int] | tuple[str, int, int, int]) -> str:
    """``"host:port"``, or ``"[host]:port"`` for an IPv6 host."""
    host, port = address[0], address[1]
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def parse_peer(peer: str) -> Address:
    """The inverse of :func:`format_peer`."""
    host, sep, port = peer.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"peer {peer!r} is not 'host:port'")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    return host, int(port)


def _resolve(address: Address) -> tuple[socket.AddressFamily, tuple[str, int]]:
    try:
        infos = socket.getaddrinfo(address[0], address[1], type=socket.SOCK_DGRAM)
    except OSError as exc:
        raise TransportError(f"cannot resolve {address}: {exc}") from None
    family, _, _, _, sockaddr = infos[0]
    return family, (str(sockaddr[0]), int(sockaddr[1]))


def _refuse_if_taken(family: socket.AddressFamily, sockaddr: tuple[str, int]) -> None:
    """Bind and release ``sockaddr`` without ``SO_REUSEPORT``: an endpoint that binds with it
    must still fail, as any other would, where the address is taken (another service of the
    same user would otherwise share its port)."""
    if sockaddr[1] == 0:
        return
    with socket.socket(family, socket.SOCK_DGRAM) as probe:
        probe.bind(sockaddr)


class _UdpEndpoint(Closing):
    def __init__(self, bind: Address, reuse_port: bool = False) -> None:
        family, sockaddr = _resolve(bind)
        self._family = family
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.setblocking(False)
            if reuse_port:
                _refuse_if_taken(family, sockaddr)
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            self._sock.bind(sockaddr)
        except OSError as exc:
            self._sock.close()
            raise TransportError(f"cannot bind UDP {bind}: {exc}") from None
        self._poll = select.poll()
        self._poll.register(self._sock, select.POLLIN)
        self._closed = False

    @property
    def local_address(self) -> Address:
        """The bound (host, port), with the real port when bound to port 0."""
        name = self._sock.getsockname()
        return str(name[0]), int(name[1])

    def recv(self, timeout_s: float) -> Datagram:
        """Next datagram; raises :class:`TransportTimeout` when none arrives in time."""
        deadline = time.monotonic() + max(timeout_s, 0.0)
        while True:
            datagram = self._read()
            if datagram is not None:
                return datagram
            if not self._wait(deadline):
                raise TransportTimeout(f"no datagram within {timeout_s} s")

    def recv_many(self, timeout_s: float, max_n: int) -> list[Datagram]:
        """Wait up to ``timeout_s`` for the first datagram, then read on without waiting until
        the socket has nothing more or ``max_n`` are taken; ``[]`` when none came in time."""
        deadline = time.monotonic() + max(timeout_s, 0.0)
        while True:
            first = self._read()
            if first is not None:
                break
            if not self._wait(deadline):
                return []
        out = [first]
        while len(out) < max_n and (datagram := self._read()) is not None:
            out.append(datagram)
        return out

    def _read(self) -> Datagram | None:
        """One datagram if one is queued, else None; never blocks."""
        while True:
            if self._closed:
                raise TransportClosed("UDP endpoint closed")
            try:
                data, source = self._sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return None
            except ConnectionRefusedError:  # ICMP from an earlier send; not ours to report
                continue
            except OSError as exc:
                if self._closed:
                    raise TransportClosed("UDP endpoint closed") from None
                raise TransportError(f"UDP receive failed: {exc}") from None
            return Datagram(format_peer(source), data)

    def _wait(self, deadline: float) -> bool:
        """Wait until the socket is readable or ``deadline`` (monotonic) has passed; False
        once it has passed."""
        remaining = deadline - time.monotonic()
        if remaining <= 0.0:
            return False
        try:
            self._poll.poll(remaining * 1000.0)
        except (OSError, ValueError):  # closed under us
            if self._closed:
                raise TransportClosed("UDP endpoint closed") from None
            raise
        return True

    def _send_to(self, payload: bytes, address: Address) -> None:
        if self._closed:
            raise TransportClosed("UDP endpoint closed")
        try:
            self._sock.sendto(payload, address)
        except OSError as exc:
            raise TransportError(f"UDP send to {address} failed: {exc}") from None

    def close(self) -> None:
        self._closed = True
        self._sock.close()


class UdpVehicleTransport(_UdpEndpoint):
    """The vehicle's UDP endpoint: binds ``local``, sends to ``remote`` unless told a peer."""

    def __init__(self, local: Address, remote: Address) -> None:
        super().__init__(local)
        self.remote = _resolve(remote)[1]

    def send(self, payload: bytes, peer: str | None = None) -> None:
        """To ``remote``, or to ``peer`` (``"host:port"``) to answer a particular ground tool."""
        self._send_to(payload, self.remote if peer is None else parse_peer(peer))


class UdpServiceTransport(_UdpEndpoint):
    """The service's UDP endpoint: binds ``bind``, hears every vehicle, answers by peer;
    guarded with ``intake`` (module docstring), else every datagram is taken as it comes."""

    def __init__(self, bind: Address, intake: IntakeLimits | None = None) -> None:
        super().__init__(bind, reuse_port=intake is not None)
        self._intake = None if intake is None else _GuardedIntake(self._sock, intake)

    @property
    def drops(self) -> Counter[str]:
        """Datagrams the guard dropped before decoding, by reason (empty when unguarded)."""
        return Counter() if self._intake is None else self._intake.drops

    def trust(self, peer: str) -> None:
        """``peer`` (a :class:`Datagram`'s) is a known source from now on (guarded only)."""
        if self._intake is not None:
            self._intake.trust(peer)

    def recv(self, timeout_s: float) -> Datagram:
        if self._intake is None:
            return super().recv(timeout_s)
        batch = self._intake.recv_many(timeout_s, 1)
        if not batch:
            raise TransportTimeout(f"no datagram within {timeout_s} s")
        return batch[0]

    def recv_many(self, timeout_s: float, max_n: int) -> list[Datagram]:
        if self._intake is None:
            return super().recv_many(timeout_s, max_n)
        return self._intake.recv_many(timeout_s, max_n)

    def send(self, payload: bytes, peer: str | None = None) -> None:
        """To ``peer``, the ``"host:port"`` a :class:`Datagram` came from."""
        if peer is None:
            raise ValueError("the service endpoint must name the vehicle it sends to")
        self._send_to(payload, parse_peer(peer))

    def close(self) -> None:
        if self._intake is not None:
            self._intake.close()
        super().close()


class _Readable:
    """Which of a set of sockets have datagrams waiting: epoll where there is one (its cost does
    not grow with the number of sockets watched), else poll."""

    def __init__(self) -> None:
        self._epoll = select.epoll() if hasattr(select, "epoll") else None
        self._poll = select.poll() if self._epoll is None else None

    def add(self, sock: socket.socket) -> None:
        if self._epoll is not None:
            self._epoll.register(sock, select.EPOLLIN)
        elif self._poll is not None:
            self._poll.register(sock, select.POLLIN)

    def remove(self, sock: socket.socket) -> None:
        if self._epoll is not None:
            self._epoll.unregister(sock)
        elif self._poll is not None:
            self._poll.unregister(sock)

    def wait(self, timeout_s: float) -> list[int]:
        """The descriptors readable within ``timeout_s`` (``[]`` if none)."""
        if self._epoll is not None:
            return [fd for fd, _ in self._epoll.poll(max(timeout_s, 0.0))]
        assert self._poll is not None
        return [fd for fd, _ in self._poll.poll(max(timeout_s, 0.0) * 1000.0)]

    def close(self) -> None:
        if self._epoll is not None:
            self._epoll.close()


class _GuardedIntake:
    """The guarded receive side of a service endpoint whose socket is ``shared`` (non-blocking,
    bound with ``SO_REUSEPORT``); ``clock``: monotonic seconds for the strangers' windows."""

    def __init__(
        self,
        shared: socket.socket,
        limits: IntakeLimits,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._shared, self._limits, self._clock = shared, limits, clock
        self._local = shared.getsockname()
        self._budget = StrangerBudget(limits)
        self._shared_quota = WindowQuota(limits.shared_per_window, limits.window_s)
        self._known: OrderedDict[str, float] = OrderedDict()
        """Known sources and when each was last trusted, least recently first."""
        self._own: dict[int, tuple[str, socket.socket]] = {}
        """The known sources' own sockets by descriptor (not every known source has one)."""
        self._own_by_peer: dict[str, socket.socket] = {}
        self._readable_own = _Readable()
        """The known sources' own sockets: what is waited on once the shared quota is spent."""
        self._readable_all = _Readable()
        self._readable_all.add(shared)
        self._from_known: deque[Datagram] = deque()
        self._from_strangers: deque[Datagram] = deque()
        self.drops: Counter[str] = Counter()
        self._closed = False

    def trust(self, peer: str) -> None:
        """``peer`` is known from now on, until silent for ``known_idle_s``; a new one gets a
        socket of its own while fewer than ``own_sockets`` are open (cheap when known)."""
        known, new = self._known, peer not in self._known
        known[peer] = self._clock()
        if not new:
            known.move_to_end(peer)
        elif len(self._own) < self._limits.own_sockets:
            self._open_own(peer)

    def recv_many(self, timeout_s: float, max_n: int) -> list[Datagram]:
        """Wait up to ``timeout_s`` for a datagram that passes, then take what passes of what
        is queued (known sources' first), ``max_n`` at most; ``[]`` when none did in time."""
        deadline = self._clock() + max(timeout_s, 0.0)
        while not self._from_known and not self._from_strangers:
            now = self._clock()
            remaining = deadline - now
            shared_left = self._shared_quota.left(now)
            if shared_left > 0:
                events = self._wait(self._readable_all, remaining)
            else:  # the shared socket waits for the next window; its buffer fills meanwhile
                events = self._wait(
                    self._readable_own, min(remaining, self._shared_quota.window_end_s() - now)
                )
            if events:
                self._pass(events, min(shared_left, self._limits.reads_per_pass))
            if remaining <= 0.0 and not (self._from_known or self._from_strangers):
                return []
        out: list[Datagram] = []
        for queue in (self._from_known, self._from_strangers):
            while queue and len(out) < max_n:
                out.append(queue.popleft())
        return out

    def close(self) -> None:
        self._closed = True
        for _, sock in list(self._own.values()):
            sock.close()
        self._own.clear()
        self._own_by_peer.clear()
        self._readable_own.close()
        self._readable_all.close()

    # -- one pass ------------------------------------------------------------------------------
    def _pass(self, events: list[int], shared_most: int) -> None:
        """Read the ready sockets once: known sources' own first, then up to ``shared_most``
        datagrams of the shared one; then forget the known sources silent too long."""
        now, taken = self._clock(), Counter[str]()
        shared_ready = False
        for fd in events:
            own = self._own.get(fd)
            if own is None:
                shared_ready = True
            else:
                self._read(own[1], self._limits.known_per_pass, now, taken)
        if shared_ready and shared_most > 0:
            self._shared_quota.take(self._read(self._shared, shared_most, now, taken))
        self._expire(now - self._limits.known_idle_s)  # what was read of them is still taken

    def _read(self, sock: socket.socket, most: int, now: float, taken: Counter[str]) -> int:
        """Up to ``most`` datagrams from ``sock``, each sorted as it comes; how many were read."""
        limits, known, budget, drops = self._limits, self._known, self._budget, self.drops
        for read in range(most):
            try:
                data, source = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return read
            except ConnectionRefusedError:  # ICMP from an earlier send; not ours to report
                continue
            except OSError as exc:
                if self._closed:
                    raise TransportClosed("UDP endpoint closed") from None
                if sock is self._shared:
                    raise TransportError(f"UDP receive failed: {exc}") from None
                self._forget(sock)
                return read
            peer = format_peer(source)
            if peer in known:
                if taken[peer] >= limits.known_per_pass:
                    drops[KNOWN_LIMIT] += 1
                    continue
                taken[peer] += 1
                self._from_known.append(Datagram(peer, data))
            elif not data or data[0] != MAGIC_V2:
                drops[NOT_MAVLINK2] += 1
            elif (reason := budget.admit(peer, now)) is not None:
                drops[reason] += 1
            else:
                self._from_strangers.append(Datagram(peer, data))
        return most

    def _wait(self, readable: _Readable, timeout_s: float) -> list[int]:
        if self._closed:
            raise TransportClosed("UDP endpoint closed")
        try:
            return readable.wait(timeout_s)
        except (OSError, ValueError):  # closed under us
            if self._closed:
                raise TransportClosed("UDP endpoint closed") from None
            raise

    # -- known sources' sockets ----------------------------------------------------------------
    def _open_own(self, peer: str) -> None:
        """A socket on the service's address connected to ``peer``; none where it cannot be
        made (no descriptors left, an address that does not parse): the shared socket then
        serves ``peer``."""
        try:
            address = parse_peer(peer)
            sock = socket.socket(self._shared.family, socket.SOCK_DGRAM)
        except (ValueError, OSError):
            return
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            sock.setblocking(False)
            sock.bind(self._local)
            sock.connect(address)
        except OSError:
            sock.close()
            return
        self._own[sock.fileno()] = (peer, sock)
        self._own_by_peer[peer] = sock
        self._readable_own.add(sock)
        self._readable_all.add(sock)

    def _expire(self, horizon_s: float) -> None:
        """Forget the known sources last trusted before ``horizon_s``, and their sockets."""
        known = self._known
        while known:
            peer, last_s = next(iter(known.items()))
            if last_s >= horizon_s:
                return
            del known[peer]
            sock = self._own_by_peer.get(peer)
            if sock is not None:
                self._forget(sock)

    def _forget(self, sock: socket.socket) -> None:
        """Close a known source's own socket (its datagrams reach the shared socket again)."""
        entry = self._own.pop(sock.fileno(), None)
        if entry is not None:
            self._readable_own.remove(sock)
            self._readable_all.remove(sock)
            del self._own_by_peer[entry[0]]
        sock.close()
