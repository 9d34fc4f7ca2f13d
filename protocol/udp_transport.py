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
"""

from __future__ import annotations

import select
import socket
import time

from protocol.closing import Closing
from protocol.errors import TransportClosed, TransportError, TransportTimeout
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


class _UdpEndpoint(Closing):
    def __init__(self, bind: Address) -> None:
        family, sockaddr = _resolve(bind)
        self._family = family
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.setblocking(False)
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
    """The service's UDP endpoint: binds ``bind``, hears every vehicle, answers by peer."""

    def __init__(self, bind: Address) -> None:
        super().__init__(bind)

    def send(self, payload: bytes, peer: str | None = None) -> None:
        """To ``peer``, the ``"host:port"`` a :class:`Datagram` came from."""
        if peer is None:
            raise ValueError("the service endpoint must name the vehicle it sends to")
        self._send_to(payload, parse_peer(peer))
