"""zenoh transport: one payload of whole MAVLink frames per sample, on
``pdg/<vehicle>/mavlink/{out,in}`` (docs/sitl.md, Wire contract).

:class:`ZenohVehicleTransport` puts on ``pdg/<name>/mavlink/out`` and hears
``pdg/<name>/mavlink/in``. :class:`ZenohServiceTransport` hears every vehicle
(``pdg/*/mavlink/out`` by default, or a narrower key expression to split vehicles between
service processes); each :class:`Datagram`'s ``peer`` is the vehicle name from the key, and
``send(frame, peer)`` puts on ``pdg/<peer>/mavlink/in``. :class:`ZenohFleetInbox` is the one
subscriber of a process that flies many vehicles.

Sending. Every endpoint sends with ``session.put`` on the key (congestion control ``BLOCK``:
a put waits rather than drops when zenoh's queue is full; no ``express``), and declares no
publisher: in zenoh-python a declared publisher per vehicle costs a service about ten times
what ``session.put`` costs at a thousand vehicles (``experiments/zenoh-fanout``), and even for
one key a put costs no more than a publisher's (``experiments/zenoh-receive``, ``put_cost.py``).

Receiving, without polling and without sleeping:

* what hears many vehicles (the service, a fleet's inbox) reads a zenoh ring channel itself
  (:class:`_ChannelReader`): it takes everything queued with ``try_recv`` on its own thread,
  and only when it finds the channel empty does a helper thread, blocked in the channel's
  ``recv``, wake it for the next sample. Under load no thread hands anything over and zenoh's
  threads never take the GIL; a Python callback per sample, even one that only appends to a
  deque, makes zenoh's receive thread take the GIL from the loop once per sample, and answers
  then came back tens to hundreds of milliseconds late at a thousand vehicles
  (``experiments/zenoh-receive``, README);
* a vehicle's own endpoint, which hears one vehicle's few frames a second, takes them with a
  direct callback (``indirect=False``) into a :class:`BoundedInbox` (a bounded deque and a
  condition): one thread switch per frame, the shortest wake-up.

Each endpoint opens its own session from a :class:`ZenohConfig` (or a ``zenoh.Config``), or
shares one passed as ``session=``; it closes only what it opened (an own session, its
subscriber and helper thread). ``wait_matched`` tells when the other side subscribes, with a
publisher declared only for the wait.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import os
import tempfile
import threading
import time
import weakref
from collections import Counter, deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import zenoh

from pdg_errors import ConfigError
from protocol import keys
from protocol.closing import Closing
from protocol.errors import TransportClosed, TransportError, TransportTimeout
from protocol.transport import BoundedInbox, Datagram, MemoryBus

Mode = Literal["peer", "client", "router"]
_MODES = ("peer", "client", "router")
DEFAULT_EMBEDDED_PORT = 7448
"""The embedded default's loopback port (zenohd's own default is 7447)."""
SERVICE_PEER = MemoryBus.SERVICE
"""``Datagram.peer`` of frames a vehicle endpoint receives: they come from the service."""
CONGESTION_CONTROL = zenoh.CongestionControl.BLOCK
"""Every put's: wait for room in zenoh's queue rather than drop (docs/lab/runtime.md)."""
CONNECT_RETRY = {"period_init_ms": 50, "period_max_ms": 100, "period_increase_factor": 2.0}
"""``connect/retry`` of a config built from fields: a lost endpoint is tried again within
0.1 s. With zenoh's default (1 s, doubling to 4 s) a vehicle waits out what is left of that
period, up to 4 s, before a restarted service hears it: 1.9 s after a 1 s outage
(``experiments/zenoh-reconnect``), four times the 0.5 s hold (docs/sitl.md, Fault sweep)."""
_KEY_CACHE_MAX = 1 << 16
PER_SOURCE = 8
"""Samples taken from one vehicle in one pass of the service endpoint, at most: a vehicle has
one state in flight (lockstep) or sends one per control sample, beside a heartbeat and its
announcement, so only a flood ever meets it."""


class _VehicleNames:
    """The vehicle each sample key names, remembered for keys heard before (at most
    ``_KEY_CACHE_MAX``, then forgotten all at once)."""

    def __init__(self) -> None:
        self._names: dict[str, str] = {}

    def of(self, key: str) -> str | None:
        """The vehicle ``key`` names, or None for a key that names none."""
        name = self._names.get(key)
        if name is None:
            try:
                name = keys.vehicle_of(key)
            except ValueError:
                return None
            if len(self._names) >= _KEY_CACHE_MAX:
                self._names.clear()
            self._names[key] = name
        return name


@dataclass(frozen=True)
class ZenohConfig:
    """How to open a zenoh session.

    ``mode``: ``"peer"``, ``"client"`` or ``"router"``. ``listen``/``connect``: endpoint lists
    such as ``"tcp/127.0.0.1:7448"``. ``multicast_scouting``: off by default, so only the
    explicit endpoints are used; gossip is off too, so a peer connects only where it is told and
    never to a locator another peer spreads. ``config_file``: a zenoh JSON5 configuration file;
    when set it is used as is and ``mode`` to ``multicast_scouting`` are ignored.

    Identity, added to either: ``user``/``password``, what this session presents when it
    connects (zenoh's user/password authentication); ``dictionary``, the ``user:password``
    lines of whoever may connect to it (zenoh reads them from a file once, when the session
    opens: :func:`open_session` writes a private one for that moment); ``access_control``,
    zenoh's access-control table (JSON), enforced by this session on what each authenticated
    user puts and subscribes to.
    """

    mode: Mode = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    config_file: str | None = None
    user: str | None = None
    password: str | None = field(default=None, repr=False)
    dictionary: tuple[str, ...] = field(default=(), repr=False)
    access_control: str | None = None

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
        """Use a zenoh JSON5 configuration file; one that cannot be opened or that zenoh does
        not take is a :class:`ConfigError` ``zenoh_config`` naming it."""
        source = str(path)
        try:
            with open(path, "rb"):
                pass
        except OSError as err:
            raise ConfigError("zenoh_config", f"cannot read: {err.strerror}", source) from None
        try:
            zenoh.Config.from_file(source)
        except zenoh.ZError as err:
            raise ConfigError("zenoh_config", f"not a zenoh configuration: {err}", source) from None
        return cls(config_file=source)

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

    def to_zenoh(self, dictionary_file: str | None = None) -> zenoh.Config:
        """The native config; ``dictionary_file`` holds :attr:`dictionary` (required when it is
        not empty). Built from fields, it tries lost endpoints again as :data:`CONNECT_RETRY`
        says; a config file keeps its own retry."""
        if self.dictionary and dictionary_file is None:
            raise ValueError("a zenoh config with a user dictionary needs its file")
        if self.config_file is not None:
            config = zenoh.Config.from_file(self.config_file)
        else:
            config = zenoh.Config()
            config.insert_json5("mode", json.dumps(self.mode))
            config.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
            config.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
            config.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
            config.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
            config.insert_json5("scouting/gossip/enabled", "false")
        if self.user is not None:
            config.insert_json5("transport/auth/usrpwd/user", json.dumps(self.user))
            config.insert_json5("transport/auth/usrpwd/password", json.dumps(self.password))
        if dictionary_file is not None:
            path = json.dumps(dictionary_file)
            config.insert_json5("transport/auth/usrpwd/dictionary_file", path)
        if self.access_control is not None:
            config.insert_json5("access_control", self.access_control)
        return config


def direct_callback(function: Callable[[Any], None]) -> zenoh.handlers.Callback:
    """Run ``function`` on zenoh's own receive thread rather than a relay Python thread.

    Our callbacks only copy the payload into a bounded inbox or set an event (they never block
    and never call zenoh), which is what a direct callback requires. The default relay thread
    costs a GIL hand-off per sample and, measured here, caps a service at about 500 states per
    second.
    """
    return zenoh.handlers.Callback(function, indirect=False)


def open_session(config: ZenohConfig | zenoh.Config) -> zenoh.Session:
    """Open a zenoh session; failures become :class:`TransportError`. The caller closes it.

    A :class:`ZenohConfig` with a user dictionary has it written to a file only this user can
    read, in a fresh private folder, for the open alone."""
    try:
        if not isinstance(config, ZenohConfig):
            return zenoh.open(config)
        if not config.dictionary:
            return zenoh.open(config.to_zenoh())
        with tempfile.TemporaryDirectory(prefix="pdg-zenoh-") as folder:
            path = os.path.join(folder, "users.txt")
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "w") as f:
                f.write("".join(line + "\n" for line in config.dictionary))
            return zenoh.open(config.to_zenoh(path))
    except zenoh.ZError as exc:
        raise TransportError(f"cannot open zenoh session: {exc}") from None


def _undeclare(entity: Any) -> None:
    with contextlib.suppress(zenoh.ZError):  # already gone with its session
        entity.undeclare()


def _put(session: zenoh.Session, key: str, payload: bytes, closed: bool) -> None:
    try:
        session.put(key, payload, congestion_control=CONGESTION_CONTROL)
    except zenoh.ZError as exc:
        if closed or session.is_closed():
            raise TransportClosed("zenoh endpoint closed") from None
        raise TransportError(f"zenoh put on {key} failed: {exc}") from None


def wait_for_subscriber(session: zenoh.Session, key: str, timeout_s: float) -> bool:
    """Whether a subscriber (here or remote) matches ``key`` within ``timeout_s``.

    A put on ``key`` reaches whoever matches it once this is True. Sends declare no publisher,
    so one is declared for the wait alone (with its matching listener) and undeclared after.
    """
    matched = threading.Event()

    def on_status(status: Any) -> None:  # a zenoh thread: set an event and return
        if status.matching:
            matched.set()

    try:
        publisher = session.declare_publisher(key)
    except zenoh.ZError as exc:
        raise TransportError(f"cannot declare a publisher on {key}: {exc}") from None
    try:
        listener = publisher.declare_matching_listener(direct_callback(on_status))
        try:
            status: Any = publisher.matching_status  # a MatchingStatus (the stub says bool)
            return bool(status.matching) or matched.wait(max(timeout_s, 0.0))
        finally:
            _undeclare(listener)
    finally:
        _undeclare(publisher)


# --- reading a ring channel without polling ---------------------------------------------------

_live_readers: weakref.WeakSet[_ChannelReader] = weakref.WeakSet()


@atexit.register
def _close_live_readers() -> None:
    """A helper thread still blocked in zenoh at interpreter exit aborts the process: close the
    readers that their owners left open."""
    for reader in list(_live_readers):
        reader.close()


class _ChannelReader:
    """A subscriber on ``key_expr`` read without polling and without a Python callback per
    sample.

    Samples wait in a zenoh ring channel of ``capacity`` (bounded: when it is full zenoh drops
    the oldest, uncounted). :meth:`take` drains it with ``try_recv`` on the caller's thread.
    Only when it finds it empty does it *arm* a helper thread blocked in the channel's ``recv``
    (the GIL released), which takes the first sample that comes, hands it over, wakes the
    caller and calls ``on_ready``. While armed only that thread reads the channel, so the
    samples keep their order. Under load the caller always finds samples queued and nothing is
    handed over; from idle, the first sample wakes the helper and the helper wakes the caller
    (measured round trip: as a callback's, half of 0.5 ms polling's; ``experiments/
    zenoh-receive``).
    """

    def __init__(self, session: zenoh.Session, key_expr: str, capacity: int) -> None:
        self.key_expr = key_expr
        try:
            self._subscriber = session.declare_subscriber(
                key_expr, zenoh.handlers.RingChannel(capacity)
            )
        except zenoh.ZError as exc:
            raise TransportError(f"cannot subscribe {key_expr}: {exc}") from None
        # Blocking in the handler, not in ``Subscriber.recv``: a thread blocked in the latter
        # keeps the subscriber borrowed, and undeclaring it then fails ("Already borrowed").
        self._channel: Any = self._subscriber.handler
        self._lock = threading.Lock()
        self._armed_changed = threading.Condition(self._lock)
        self._armed = False
        self._held: deque[zenoh.Sample] = deque()  # taken from the channel, not yet handed on
        self._stopped = False  # closed, or the channel went away with the session
        self.on_ready: Callable[[], None] | None = None
        self._thread = threading.Thread(
            target=self._wake_on_arrival, name=f"zenoh reader {key_expr}", daemon=True
        )
        self._thread.start()
        _live_readers.add(self)

    def take(self, timeout_s: float, max_n: int) -> list[zenoh.Sample]:
        """Up to ``max_n`` samples in arrival order, waiting up to ``timeout_s`` for the first;
        ``[]`` when none came in time."""
        out: list[zenoh.Sample] = []
        with self._lock:
            if not self._armed:
                self._drain(out, max_n)
                if out:
                    return out
                self._arm()
            if timeout_s > 0.0:
                deadline = time.monotonic() + timeout_s
                while self._armed and not self._stopped:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0.0:
                        break
                    self._armed_changed.wait(remaining)
            if self._armed:
                if self._stopped:
                    raise TransportClosed(f"zenoh subscriber {self.key_expr} closed")
                return out
            self._drain(out, max_n)  # the handed-over sample first, then what came after it
            if not out:  # the channel drained by someone else meanwhile
                self._arm()
            return out

    def take_all(self) -> list[zenoh.Sample]:
        """Everything queued, without waiting (the reader is armed afterwards)."""
        out: list[zenoh.Sample] = []
        with self._lock:
            if not self._armed:
                self._drain(out, 1 << 62)
                self._arm()
        return out

    def wait(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` until a sample is queued, without taking it."""
        with self._lock:
            if self._held:
                return True
            if not self._armed:
                self._drain(self._held, 1)  # a look: the sample waits in ``_held``
                if self._held:
                    return True
                self._arm()
            deadline = time.monotonic() + max(timeout_s, 0.0)
            while self._armed and not self._stopped:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    return False
                self._armed_changed.wait(remaining)
            return not self._armed

    def _drain(self, out: list[zenoh.Sample] | deque[zenoh.Sample], max_n: int) -> None:
        """With the lock held and the helper disarmed: the held sample, then the channel's."""
        held = self._held
        while held and len(out) < max_n:
            out.append(held.popleft())
        try_recv = self._channel.try_recv
        try:
            while len(out) < max_n:
                sample = try_recv()
                if sample is None:
                    return
                out.append(sample)
        except zenoh.ZError:  # the subscriber is gone (closed, or its session was)
            self._stopped = True
            if not out:
                raise TransportClosed(f"zenoh subscriber {self.key_expr} closed") from None

    def _arm(self) -> None:
        if self._stopped:
            raise TransportClosed(f"zenoh subscriber {self.key_expr} closed")
        self._armed = True
        self._armed_changed.notify_all()

    def _wake_on_arrival(self) -> None:
        """The helper thread: once armed, block in ``recv`` and hand the sample over."""
        recv = self._channel.recv
        while True:
            with self._lock:
                while not self._armed and not self._stopped:
                    self._armed_changed.wait()
                if self._stopped:
                    return
            try:
                sample = recv()
            except zenoh.ZError:  # undeclared, or the session closed
                with self._lock:
                    self._stopped = True
                    self._armed_changed.notify_all()
                return
            with self._lock:
                self._held.append(sample)
                self._armed = False
                self._armed_changed.notify_all()
            on_ready = self.on_ready
            if on_ready is not None:
                with contextlib.suppress(Exception):  # the owner's; never end this thread
                    on_ready()

    def close(self) -> None:
        """Undeclare the subscriber (which wakes the helper out of ``recv``) and join it."""
        _live_readers.discard(self)
        with self._lock:
            self._stopped = True
            self._armed_changed.notify_all()
        _undeclare(self._subscriber)
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)


# --- the endpoints ----------------------------------------------------------------------------


class _ZenohEndpoint(Closing):
    def __init__(
        self, session_config: ZenohConfig | zenoh.Config | None, session: zenoh.Session | None
    ) -> None:
        if session is not None and session_config is None:
            self._session, self._owns_session = session, False
        elif session is None and session_config is not None:
            self._session, self._owns_session = open_session(session_config), True
        else:
            raise ValueError("give exactly one of session_config and session")
        self._lock = threading.Lock()
        self._closed = False
        self._entities: list[Any] = []  # what close() undeclares or closes, last first

    @property
    def session(self) -> zenoh.Session:
        return self._session

    def connection_problem(self) -> str | None:
        """Why nothing can come through, when this end's session is connected to no peer and
        no router; None when it is connected to some."""
        info = self._session.info
        if any(True for _ in info.peers_zid()) or any(True for _ in info.routers_zid()):
            return None
        return (
            "its zenoh session is connected to nothing: no service listens where it connects, "
            "or the service refused its zenoh login (credentials or key that differ from the "
            "service's)"
        )

    def _check_open(self) -> None:
        if self._closed:
            raise TransportClosed("zenoh endpoint closed")

    def close(self) -> None:
        """Undeclare what this endpoint declared; close the session if this endpoint opened it."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            entities, self._entities = self._entities, []
        for entity in reversed(entities):
            if isinstance(entity, _ChannelReader):
                entity.close()
            else:
                _undeclare(entity)
        if self._owns_session:
            self._session.close()


class ZenohVehicleTransport(_ZenohEndpoint):
    """A vehicle's endpoint: puts on ``pdg/<name>/mavlink/out``, hears ``.../in``.

    Give ``session_config`` to open a session, or ``session=`` to share one (then it stays
    open after :meth:`close`). Received datagrams have ``peer == "service"``. With
    ``subscribe=False`` it hears only what :meth:`deliver` hands it (a
    :class:`ZenohFleetInbox`'s frames).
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
        self._out_key = keys.vehicle_out(vehicle_name)
        self._inbox = BoundedInbox(inbox_capacity)
        self.callback_errors = 0
        super().__init__(session_config, session)
        if subscribe:
            try:
                self._entities.append(
                    self._session.declare_subscriber(
                        keys.vehicle_in(vehicle_name), direct_callback(self._enqueue)
                    )
                )
            except zenoh.ZError as exc:
                self.close()
                key = keys.vehicle_in(vehicle_name)
                raise TransportError(f"cannot subscribe {key}: {exc}") from None
            except BaseException:
                self.close()
                raise

    @property
    def dropped(self) -> int:
        """Frames dropped because the inbox was full."""
        return self._inbox.dropped

    def _enqueue(self, sample: zenoh.Sample) -> None:
        """Runs on a zenoh thread: copy and enqueue, nothing else."""
        try:
            if sample.kind == zenoh.SampleKind.PUT:
                self._inbox.put(Datagram(SERVICE_PEER, sample.payload.to_bytes()))
        except Exception:  # never let anything escape into zenoh's thread
            self.callback_errors += 1

    def deliver(self, payload: bytes) -> None:
        """Queue a frame heard for this vehicle by someone else's subscriber
        (:class:`ZenohFleetInbox`), as this endpoint's own subscriber would."""
        self._inbox.put(Datagram(SERVICE_PEER, payload))

    def send(self, payload: bytes, peer: str | None = None) -> None:
        """Put one frame on ``pdg/<name>/mavlink/out`` (``peer`` is ignored)."""
        self._check_open()
        _put(self._session, self._out_key, payload, self._closed)

    def recv(self, timeout_s: float) -> Datagram:
        """Next frame; raises :class:`TransportTimeout` when none arrives in time."""
        self._check_open()
        return self._inbox.get(timeout_s)

    def recv_many(self, timeout_s: float, max_n: int) -> list[Datagram]:
        """Wait up to ``timeout_s`` for the first frame, then take what else is queued."""
        self._check_open()
        return self._inbox.get_many(timeout_s, max_n)

    def set_notify(self, callback: Callable[[], None] | None) -> None:
        """Call ``callback`` (on zenoh's thread, or the deliverer's) whenever a frame is queued
        here."""
        self._inbox.notify = callback

    def wait_matched(self, timeout_s: float, peer: str | None = None) -> None:
        """Wait until a subscriber (the service) hears this vehicle; else TransportTimeout."""
        self._check_open()
        if not wait_for_subscriber(self._session, self._out_key, timeout_s):
            raise TransportTimeout(f"no subscriber on {self._out_key}")


class ZenohFleetInbox(Closing):
    """One subscriber on ``pdg/*/mavlink/in`` for every vehicle of a process, read as the
    service reads its own (:class:`_ChannelReader`: no Python callback per sample, so zenoh's
    threads never wait for the GIL that the fleet's thread holds), and handed to each
    vehicle's endpoint (made with ``subscribe=False``) by :meth:`pump`. Frames for vehicles not
    registered here (another process's) are counted in ``foreign`` and dropped.

    Nothing polls: :meth:`set_notify` registers a callback run when a sample comes in after
    :meth:`pump` (or :meth:`drain`) found nothing more, and :meth:`wait` blocks until then."""

    def __init__(self, session: zenoh.Session, capacity: int = 65536) -> None:
        self._vehicles: dict[str, ZenohVehicleTransport] = {}
        self._names = _VehicleNames()
        self.foreign = 0
        self._reader = _ChannelReader(session, keys.ALL_VEHICLES_IN, capacity)

    def register(self, transport: ZenohVehicleTransport) -> None:
        self._vehicles[transport.vehicle_name] = transport

    def set_notify(self, callback: Callable[[], None] | None) -> None:
        """Call ``callback`` (on a helper thread: it must only enqueue or set and return) when
        a sample arrives after :meth:`pump`, :meth:`drain` or :meth:`discard` took the last."""
        self._reader.on_ready = callback

    def wait(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` until something is queued; whether it is."""
        return self._reader.wait(timeout_s)

    def drain(self) -> Iterator[tuple[str, bytes]]:
        """Every payload queued so far, without waiting: (vehicle name, payload)."""
        name_of = self._names.of
        for sample in self._reader.take_all():
            if sample.kind != zenoh.SampleKind.PUT:
                continue
            name = name_of(str(sample.key_expr))
            if name is None:
                self.foreign += 1
                continue
            yield name, sample.payload.to_bytes()

    def discard(self) -> int:
        """Take what is queued without reading it; returns how many samples."""
        return len(self._reader.take_all())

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
        self._reader.close()


class ZenohServiceTransport(_ZenohEndpoint):
    """The service's endpoint: hears ``key_expr`` (all vehicles by default), sends by name.

    Give ``session_config`` to open a session, or ``session=`` to share one. Received samples
    wait in a zenoh ring channel of ``inbox_capacity`` (when full the oldest is dropped,
    uncounted: ``dropped`` stays 0) that :meth:`recv` and :meth:`recv_many` drain on the
    caller's thread, woken by a helper thread when it was empty (:class:`_ChannelReader`).
    Sends are ``session.put`` on ``pdg/<peer>/mavlink/in``. Its peers are vehicle names
    (``names_peers``), taken from the key each sample was put on.
    """

    names_peers = True

    def __init__(
        self,
        session_config: ZenohConfig | zenoh.Config | None,
        key_expr: str = keys.ALL_VEHICLES_OUT,
        *,
        session: zenoh.Session | None = None,
        inbox_capacity: int = 65536,
    ) -> None:
        super().__init__(session_config, session)
        self.key_expr = key_expr
        self.foreign_keys = 0
        self.dropped = 0
        self.drops: Counter[str] = Counter()
        """Samples dropped before decoding, by reason: ``source_limit`` (:data:`PER_SOURCE`)."""
        self._peers = _VehicleNames()
        self._in_keys: dict[str, str] = {}  # vehicle name -> its input key
        try:
            self._reader = _ChannelReader(self._session, key_expr, inbox_capacity)
            self._entities.append(self._reader)
        except BaseException:
            self.close()
            raise

    def recv(self, timeout_s: float) -> Datagram:
        """Next frame; raises :class:`TransportTimeout` when none arrives in time."""
        deadline = time.monotonic() + timeout_s
        while True:
            self._check_open()
            batch = self._datagrams(self._reader.take(deadline - time.monotonic(), 1))
            if batch:
                return batch[0]
            if time.monotonic() >= deadline:
                raise TransportTimeout(f"no frame within {timeout_s} s")

    def recv_many(self, timeout_s: float, max_n: int) -> list[Datagram]:
        """Wait up to ``timeout_s`` for the first frame, then take what else is queued
        (``max_n`` samples at most); ``[]`` when nothing came in time."""
        self._check_open()
        return self._datagrams(self._reader.take(timeout_s, max_n))

    def _datagrams(self, samples: list[zenoh.Sample]) -> list[Datagram]:
        """The payloads of ``samples``, at most the newest :data:`PER_SOURCE` of each vehicle:
        one that puts faster than that (a flood on its own key, which only its login may put
        on) loses its excess here, before decoding, and the others' samples go on."""
        out: list[Datagram] = []
        peer_of, put = self._peers.of, zenoh.SampleKind.PUT
        counts: dict[str, int] = {}
        crowded = False
        for sample in samples:
            if sample.kind != put:
                continue
            peer = peer_of(str(sample.key_expr))
            if peer is None:
                self.foreign_keys += 1
                continue
            count = counts[peer] = counts.get(peer, 0) + 1
            crowded = crowded or count > PER_SOURCE
            out.append(Datagram(peer, sample.payload.to_bytes()))
        return self._newest_per_source(out, counts) if crowded else out

    def _newest_per_source(self, heard: list[Datagram], counts: dict[str, int]) -> list[Datagram]:
        """``heard`` less the oldest of each vehicle's datagrams beyond :data:`PER_SOURCE`."""
        excess = {peer: n - PER_SOURCE for peer, n in counts.items() if n > PER_SOURCE}
        out = []
        for datagram in heard:
            if excess.get(datagram.peer, 0) > 0:
                excess[datagram.peer] -= 1
                self.drops["source_limit"] += 1
                continue
            out.append(datagram)
        return out

    def set_notify(self, callback: Callable[[], None] | None) -> None:
        raise NotImplementedError("the service endpoint is read by its loop, it does not notify")

    def _in_key(self, peer: str) -> str:
        key = self._in_keys.get(peer)
        if key is None:
            key = keys.vehicle_in(peer)  # checks the name
            if len(self._in_keys) >= _KEY_CACHE_MAX:
                self._in_keys.clear()
            self._in_keys[peer] = key
        return key

    def send(self, payload: bytes, peer: str | None = None) -> None:
        """Put one frame on ``pdg/<peer>/mavlink/in``."""
        if peer is None:
            raise ValueError("the service endpoint must name the vehicle it sends to")
        self._check_open()
        _put(self._session, self._in_key(peer), payload, self._closed)

    def wait_matched(self, timeout_s: float, peer: str | None = None) -> None:
        """Wait until vehicle ``peer`` subscribes to its input; else TransportTimeout."""
        if peer is None:
            raise ValueError("name the vehicle to wait for")
        self._check_open()
        if not wait_for_subscriber(self._session, self._in_key(peer), timeout_s):
            raise TransportTimeout(f"vehicle {peer!r} is not subscribed")
