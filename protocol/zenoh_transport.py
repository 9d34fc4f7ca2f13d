"""zenoh transport: one payload of whole MAVLink frames per sample, on
``pdg/<vehicle>/mavlink/{out,in}`` (docs/sitl.md, Wire contract).

:class:`ZenohVehicleTransport` publishes on ``pdg/<name>/mavlink/out`` and hears
``pdg/<name>/mavlink/in``. :class:`ZenohServiceTransport` hears every vehicle
(``pdg/*/mavlink/out`` by default, or a narrower key expression to split vehicles between
service processes); each :class:`Datagram`'s ``peer`` is the vehicle name from the key, and
``send(frame, peer)`` publishes to ``pdg/<peer>/mavlink/in``.

Each endpoint opens its own session from a :class:`ZenohConfig` (or a ``zenoh.Config``), or
shares one passed as ``session=``; it closes only what it opened (an own session, its
subscriber, publishers and matching listeners). A vehicle's zenoh callbacks only copy the
payload into a :class:`BoundedInbox` and return: they never block and never call zenoh. The
service, which hears every vehicle, takes its samples from a zenoh ring channel on its own
thread instead, so zenoh's threads never wait for the GIL (see :class:`ZenohServiceTransport`).
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import zenoh

from protocol import keys
from protocol.closing import Closing
from protocol.errors import TransportClosed, TransportError, TransportTimeout
from protocol.transport import BoundedInbox, Datagram, MemoryBus

Mode = Literal["peer", "client", "router"]
SERVICE_POLL_S = 0.0005
"""How long the service's ``recv`` sleeps between looks at an empty ring channel [s]..."""
SERVICE_IDLE_POLL_S = 0.002
"""...and once nothing has come for ``SERVICE_IDLE_AFTER_S`` (an idle service then costs
about 2 % of a core rather than 5 %)."""
SERVICE_IDLE_AFTER_S = 0.05
_MODES = ("peer", "client", "router")
DEFAULT_EMBEDDED_PORT = 7448
"""The embedded default's loopback port (zenohd's own default is 7447)."""
SERVICE_PEER = MemoryBus.SERVICE
"""``Datagram.peer`` of frames a vehicle endpoint receives: they come from the service."""


@dataclass(frozen=True)
class ZenohConfig:
    """How to open a zenoh session.

    ``mode``: ``"peer"``, ``"client"`` or ``"router"``. ``listen``/``connect``: endpoint lists
    such as ``"tcp/127.0.0.1:7448"``. ``multicast_scouting``: off by default, so only the
    explicit endpoints are used. ``config_file``: a zenoh JSON5 configuration file; when set it
    is used as is and the other fields are ignored.
    """

    mode: Mode = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    config_file: str | None = None

    def __post_init__(self) -> None:
        if self.mode not in _MODES:
            raise ValueError(f"zenoh mode {self.mode!r} must be one of {_MODES}")
        for name in ("listen", "connect"):
            value = getattr(self, name)
            if isinstance(value, str) or not all(isinstance(e, str) for e in value):
                raise ValueError(f"{name} must be a sequence of endpoint strings")
            object.__setattr__(self, name, tuple(value))

    @classmethod
    def from_file(cls, path: str | Path) -> ZenohConfig:
        """Use a zenoh JSON5 configuration file."""
        return cls(config_file=str(path))

    @classmethod
    def embedded_service(cls, port: int = DEFAULT_EMBEDDED_PORT) -> ZenohConfig:
        """Embedded default, service side: a peer listening on ``tcp/127.0.0.1:port``."""
        return cls(mode="peer", listen=(f"tcp/127.0.0.1:{port}",))

    @classmethod
    def embedded_vehicle(cls, port: int = DEFAULT_EMBEDDED_PORT) -> ZenohConfig:
        """Embedded default, vehicle side: a peer connecting to ``tcp/127.0.0.1:port``."""
        return cls(mode="peer", connect=(f"tcp/127.0.0.1:{port}",))

    @classmethod
    def client(cls, *routers: str) -> ZenohConfig:
        """Deployed: a client of the given routers (e.g. ``"tcp/10.0.0.1:7447"``)."""
        return cls(mode="client", connect=routers)

    def to_zenoh(self) -> zenoh.Config:
        if self.config_file is not None:
            return zenoh.Config.from_file(self.config_file)
        config = zenoh.Config()
        config.insert_json5("mode", json.dumps(self.mode))
        config.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        config.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        config.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        return config


def direct_callback(function: Callable[[zenoh.Sample], None]) -> zenoh.handlers.Callback:
    """Run ``function`` on zenoh's own receive thread rather than a relay Python thread.

    Our callbacks only copy the payload into a bounded inbox (they never block and never call
    zenoh), which is what a direct callback requires. The default relay thread costs a GIL
    hand-off per sample and, measured here, caps a service at about 500 states per second.
    """
    return zenoh.handlers.Callback(function, indirect=False)


def open_session(config: ZenohConfig | zenoh.Config) -> zenoh.Session:
    """Open a zenoh session; failures become :class:`TransportError`. The caller closes it."""
    try:
        native = config.to_zenoh() if isinstance(config, ZenohConfig) else config
        return zenoh.open(native)
    except zenoh.ZError as exc:
        raise TransportError(f"cannot open zenoh session: {exc}") from None


def _undeclare(entity: Any) -> None:
    with contextlib.suppress(zenoh.ZError):  # already gone with its session
        entity.undeclare()


class _MatchWatch:
    """Tracks whether a publisher has matching subscribers; set from a zenoh callback."""

    def __init__(self, publisher: Any) -> None:
        self.event = threading.Event()
        self.listener = publisher.declare_matching_listener(direct_callback(self._on_status))
        status: Any = publisher.matching_status  # a MatchingStatus object (the stub says bool)
        if status.matching:
            self.event.set()

    def _on_status(self, status: Any) -> None:
        if status.matching:
            self.event.set()
        else:
            self.event.clear()


class _ZenohEndpoint(Closing):
    def __init__(
        self,
        session_config: ZenohConfig | zenoh.Config | None,
        session: zenoh.Session | None,
        inbox_capacity: int,
    ) -> None:
        if session is not None and session_config is None:
            self._session, self._owns_session = session, False
        elif session is None and session_config is not None:
            self._session, self._owns_session = open_session(session_config), True
        else:
            raise ValueError("give exactly one of session_config and session")
        self._inbox = BoundedInbox(inbox_capacity)
        self._lock = threading.Lock()
        self._closed = False
        self._entities: list[Any] = []
        self.callback_errors = 0

    @property
    def session(self) -> zenoh.Session:
        return self._session

    @property
    def dropped(self) -> int:
        """Frames dropped because the inbox was full."""
        return self._inbox.dropped

    def recv(self, timeout_s: float) -> Datagram:
        """Next frame; raises :class:`TransportTimeout` when none arrives in time."""
        if self._closed:
            raise TransportClosed("zenoh endpoint closed")
        return self._inbox.get(timeout_s)

    def set_notify(self, callback: Callable[[], None] | None) -> None:
        """Call ``callback`` (on zenoh's thread) whenever a frame is queued here."""
        self._inbox.notify = callback

    def _enqueue(self, peer: str, sample: zenoh.Sample) -> None:
        """Runs on a zenoh thread: copy and enqueue, nothing else."""
        try:
            if sample.kind == zenoh.SampleKind.PUT:
                self._inbox.put(Datagram(peer, sample.payload.to_bytes()))
        except Exception:  # never let anything escape into zenoh's thread
            self.callback_errors += 1

    def _declare_publisher(self, key: str) -> Any:
        try:
            publisher = self._session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK
            )
        except zenoh.ZError as exc:
            raise TransportError(f"cannot declare publisher {key}: {exc}") from None
        self._entities.append(publisher)
        return publisher

    def _put(self, publisher: Any, payload: bytes) -> None:
        try:
            publisher.put(payload)
        except zenoh.ZError as exc:
            if self._closed:
                raise TransportClosed("zenoh endpoint closed") from None
            raise TransportError(f"zenoh put failed: {exc}") from None

    def close(self) -> None:
        """Undeclare what this endpoint declared; close the session if this endpoint opened it."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            entities, self._entities = self._entities, []
        for entity in reversed(entities):
            _undeclare(entity)
        if self._owns_session:
            self._session.close()


class ZenohVehicleTransport(_ZenohEndpoint):
    """A vehicle's endpoint: publishes on ``pdg/<name>/mavlink/out``, hears ``.../in``.

    Give ``session_config`` to open a session, or ``session=`` to share one (then it stays
    open after :meth:`close`). Received datagrams have ``peer == "service"``.
    """

    def __init__(
        self,
        session_config: ZenohConfig | zenoh.Config | None,
        vehicle_name: str,
        *,
        session: zenoh.Session | None = None,
        inbox_capacity: int = 4096,
        subscribe: bool = True,
    ) -> None:
        self.vehicle_name = keys.check_vehicle_name(vehicle_name)
        super().__init__(session_config, session, inbox_capacity)
        try:
            self._publisher = self._declare_publisher(keys.vehicle_out(vehicle_name))
            self._watch = _MatchWatch(self._publisher)
            self._entities.append(self._watch.listener)
            if subscribe:
                self._entities.append(
                    self._session.declare_subscriber(
                        keys.vehicle_in(vehicle_name),
                        direct_callback(lambda s: self._enqueue(SERVICE_PEER, s)),
                    )
                )
        except BaseException:
            self.close()
            raise

    def deliver(self, payload: bytes) -> None:
        """Queue a frame heard for this vehicle by someone else's subscriber
        (:class:`ZenohFleetInbox`), as this endpoint's own subscriber would."""
        self._inbox.put(Datagram(SERVICE_PEER, payload))

    def send(self, payload: bytes, peer: str | None = None) -> None:
        """Publish one frame on ``pdg/<name>/mavlink/out`` (``peer`` is ignored)."""
        if self._closed:
            raise TransportClosed("zenoh endpoint closed")
        self._put(self._publisher, payload)

    def wait_matched(self, timeout_s: float, peer: str | None = None) -> None:
        """Wait until a subscriber (the service) hears this vehicle; else TransportTimeout."""
        if not self._watch.event.wait(max(timeout_s, 0.0)):
            raise TransportTimeout(f"no subscriber on {keys.vehicle_out(self.vehicle_name)}")


class ZenohFleetInbox(Closing):
    """One subscriber on ``pdg/*/mavlink/in`` for every vehicle of a process, feeding a zenoh
    ring channel that the fleet's own thread drains (:meth:`pump`) into each vehicle's
    endpoint (made with ``subscribe=False``). Like the service's, it needs no Python callback:
    zenoh's threads never wait for the GIL the fleet holds. Frames for vehicles not registered
    here (another process's) are counted in ``foreign`` and dropped."""

    def __init__(self, session: zenoh.Session, capacity: int = 65536) -> None:
        self._vehicles: dict[str, ZenohVehicleTransport] = {}
        self.foreign = 0
        try:
            self._subscriber = session.declare_subscriber(
                keys.ALL_VEHICLES_IN, zenoh.handlers.RingChannel(capacity)
            )
        except zenoh.ZError as exc:
            raise TransportError(f"cannot subscribe {keys.ALL_VEHICLES_IN}: {exc}") from None

    def register(self, transport: ZenohVehicleTransport) -> None:
        self._vehicles[transport.vehicle_name] = transport

    def drain(self) -> Iterator[tuple[str, bytes]]:
        """Every payload queued so far, without waiting: (vehicle name, payload)."""
        while (sample := self._subscriber.try_recv()) is not None:
            if sample.kind != zenoh.SampleKind.PUT:
                continue
            try:
                name = keys.vehicle_of(str(sample.key_expr))
            except ValueError:
                self.foreign += 1
                continue
            yield name, sample.payload.to_bytes()

    def discard(self) -> int:
        """Take what is queued without reading it; returns how many samples."""
        count = 0
        while self._subscriber.try_recv() is not None:
            count += 1
        return count

    def pump(self) -> int:
        """Hand every frame queued so far to its vehicle; returns how many were handed on."""
        handed = 0
        for name, payload in self.drain():
            vehicle = self._vehicles.get(name)
            if vehicle is None:
                self.foreign += 1
                continue
            vehicle.deliver(payload)
            handed += 1
        return handed

    def close(self) -> None:
        _undeclare(self._subscriber)


class ZenohServiceTransport(_ZenohEndpoint):
    """The service's endpoint: hears ``key_expr`` (all vehicles by default), sends by name.

    Publishers to ``pdg/<peer>/mavlink/in`` are declared on first use and cached. Give
    ``session_config`` to open a session, or ``session=`` to share one.

    Received samples wait in a zenoh ring channel of ``inbox_capacity`` (when full the oldest
    is dropped, uncounted: ``dropped`` stays 0) that :meth:`recv` drains on the caller's
    thread, sleeping ``SERVICE_POLL_S`` (idle: ``SERVICE_IDLE_POLL_S``) between looks while it
    is empty. A Python callback per sample would make zenoh's receive threads take the GIL from
    the service loop for every frame, and each ``put`` of the loop then waits on them: measured
    with ``pdg lab capacity`` at 150 vehicles, that left 2 to 10 times as many states answered late.
    """

    def __init__(
        self,
        session_config: ZenohConfig | zenoh.Config | None,
        key_expr: str = keys.ALL_VEHICLES_OUT,
        *,
        session: zenoh.Session | None = None,
        inbox_capacity: int = 65536,
    ) -> None:
        super().__init__(session_config, session, inbox_capacity)
        self.key_expr = key_expr
        self._publishers: dict[str, tuple[Any, _MatchWatch]] = {}
        self._last_frame_s = 0.0  # monotonic time the last sample was taken
        self.foreign_keys = 0
        try:
            self._subscriber = self._session.declare_subscriber(
                key_expr, zenoh.handlers.RingChannel(inbox_capacity)
            )
            self._entities.append(self._subscriber)
        except zenoh.ZError as exc:
            self.close()
            raise TransportError(f"cannot subscribe {key_expr}: {exc}") from None
        except BaseException:
            self.close()
            raise

    def recv(self, timeout_s: float) -> Datagram:
        """Next frame; raises :class:`TransportTimeout` when none arrives in time."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self._closed:
                raise TransportClosed("zenoh endpoint closed")
            sample = self._subscriber.try_recv()
            if sample is None:
                now = time.monotonic()
                if now >= deadline:
                    raise TransportTimeout(f"no frame within {timeout_s} s")
                idle = now - self._last_frame_s > SERVICE_IDLE_AFTER_S
                time.sleep(min(SERVICE_IDLE_POLL_S if idle else SERVICE_POLL_S, deadline - now))
                continue
            self._last_frame_s = time.monotonic()
            if sample.kind == zenoh.SampleKind.PUT:
                try:
                    peer = keys.vehicle_of(str(sample.key_expr))
                except ValueError:
                    self.foreign_keys += 1
                    continue
                return Datagram(peer, sample.payload.to_bytes())

    def set_notify(self, callback: Callable[[], None] | None) -> None:
        raise NotImplementedError("the service endpoint is polled, it does not notify")

    def _publisher_for(self, peer: str) -> tuple[Any, _MatchWatch]:
        with self._lock:
            if self._closed:
                raise TransportClosed("zenoh endpoint closed")
            entry = self._publishers.get(peer)
            if entry is None:
                publisher = self._declare_publisher(keys.vehicle_in(peer))
                watch = _MatchWatch(publisher)
                self._entities.append(watch.listener)
                entry = self._publishers[peer] = (publisher, watch)
            return entry

    def send(self, payload: bytes, peer: str | None = None) -> None:
        """Publish one frame on ``pdg/<peer>/mavlink/in``."""
        if peer is None:
            raise ValueError("the service endpoint must name the vehicle it sends to")
        self._put(self._publisher_for(peer)[0], payload)

    def wait_matched(self, timeout_s: float, peer: str | None = None) -> None:
        """Wait until vehicle ``peer`` subscribes to its input; else TransportTimeout."""
        if peer is None:
            raise ValueError("name the vehicle to wait for")
        if not self._publisher_for(peer)[1].event.wait(max(timeout_s, 0.0)):
            raise TransportTimeout(f"vehicle {peer!r} is not subscribed")
