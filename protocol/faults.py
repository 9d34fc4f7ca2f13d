"""A seeded link fault model that wraps any :class:`~protocol.transport.Transport`.

:class:`FaultyTransport` applies one :class:`LinkFaults` to the frames it sends (before they
reach the inner transport) and another to the frames it receives (after the inner transport
hands them over). Each frame offered in a direction goes through, in this order:

1. **outage**: dropped if ``clock()`` lies in one of ``outages`` (``start_s <= t < end_s``);
2. **burst loss**: a two-state Gilbert-Elliott chain (starts good; the frame is lost with
   ``loss_in_good`` or ``loss_in_bad``, then the chain steps, on every frame offered);
3. **Bernoulli loss** with ``bernoulli_loss``;
4. **corruption**: 1..``corrupt_max_bit_flips`` distinct bits flipped;
5. **duplication**: a second copy follows the first;
6. **reordering**: the frame is held back and goes out right after the next frame of that
   direction (or after ``reorder_max_hold_s`` if no other frame comes);
7. **delay**: ``delay_s`` plus a uniform ``±jitter_s``, never negative. Frames with different
   delays may overtake each other, as on a real jittery link; that is counted as ``delayed``,
   not ``reordered``.

Delayed and held frames wait in a priority queue keyed by release time and are released by
:meth:`FaultyTransport.send` and :meth:`FaultyTransport.recv` calls; there is no background
thread. ``recv`` waits until the earliest release time or its timeout, and so also sends the
delayed outgoing frames that fall due while it waits: the owner must call ``recv`` regularly,
which every runtime of this project does (vehicles and the service wait in ``recv``).

Release times and outages are read on the injected ``clock`` (seconds; a sim clock, or
``time.monotonic``, or a fake one in tests); outages may have a clock of their own, such as
the vehicle's sim clock, so that a window can be placed at a moment of the descent. ``recv``'s
own timeout is always wall time (``time.monotonic``), so a clock that stands still can never
make it hang.

Determinism: the fault decisions draw a fixed number of uniforms per frame from a generator of
their own per direction (spawned from the ``rng`` passed in), and the bits to flip from another.
The same seed and the same sequence of calls therefore give the same faults; outside outages
the pattern of frame k does not even depend on the clock.
"""

from __future__ import annotations

import heapq
import itertools
import math
import threading
import time
import tomllib
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Generic, Self, TypeVar

import numpy as np

from pdg_errors import ConfigError
from protocol.closing import Closing
from protocol.errors import TransportClosed, TransportTimeout
from protocol.transport import Datagram, Transport

Clock = Callable[[], float]
OutageClock = Callable[[], float | None]

FAULT_KINDS = (
    "lost_outage",
    "lost_burst",
    "lost_bernoulli",
    "corrupted",
    "duplicated",
    "reordered",
    "delayed",
)
"""The labels :class:`FaultCounters` counts injected faults under."""

_DRAWS_PER_FRAME = 8  # GE loss, GE step, Bernoulli, corrupt, duplicate, reorder, 2 jitters


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _check_probability(name: str, value: object) -> None:
    if not _is_number(value) or not 0.0 <= float(value) <= 1.0:  # type: ignore[arg-type]
        raise ConfigError(name, f"must be a probability in [0, 1], got {value!r}")


def _check_duration(name: str, value: object) -> None:
    if not _is_number(value) or not math.isfinite(value) or float(value) < 0.0:  # type: ignore[arg-type]
        raise ConfigError(name, f"must be a finite number of seconds >= 0, got {value!r}")


@dataclass(frozen=True)
class GilbertElliott:
    """Two-state burst loss. Mean burst (bad-state run) length is ``1 / p_bad_to_good``
    frames; the long-run share of frames in the bad state is
    ``p_good_to_bad / (p_good_to_bad + p_bad_to_good)``."""

    p_good_to_bad: float
    p_bad_to_good: float
    loss_in_bad: float = 1.0
    loss_in_good: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            _check_probability(f.name, getattr(self, f.name))
        if self.p_bad_to_good == 0.0 and self.p_good_to_bad > 0.0:
            raise ConfigError("p_bad_to_good", "must be > 0, or the link never leaves a burst")

    @property
    def stationary_loss(self) -> float:
        """Long-run loss probability of the chain alone."""
        total = self.p_good_to_bad + self.p_bad_to_good
        bad = self.p_good_to_bad / total if total > 0.0 else 0.0
        return bad * self.loss_in_bad + (1.0 - bad) * self.loss_in_good


@dataclass(frozen=True)
class LinkFaults:
    """The faults of one link direction. All probabilities are per frame; the defaults inject
    nothing. ``outages`` are ``(start_s, end_s)`` windows on the transport's clock."""

    bernoulli_loss: float = 0.0
    gilbert_elliott: GilbertElliott | None = None
    delay_s: float = 0.0
    jitter_s: float = 0.0
    reorder_probability: float = 0.0
    reorder_max_hold_s: float = 0.1
    duplicate_probability: float = 0.0
    corrupt_probability: float = 0.0
    corrupt_max_bit_flips: int = 3
    outages: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        for name in (
            "bernoulli_loss",
            "reorder_probability",
            "duplicate_probability",
            "corrupt_probability",
        ):
            _check_probability(name, getattr(self, name))
        for name in ("delay_s", "jitter_s", "reorder_max_hold_s"):
            _check_duration(name, getattr(self, name))
        if self.gilbert_elliott is not None and not isinstance(
            self.gilbert_elliott, GilbertElliott
        ):
            raise ConfigError("gilbert_elliott", "must be a GilbertElliott")
        flips = self.corrupt_max_bit_flips
        if not isinstance(flips, int) or isinstance(flips, bool) or flips < 1:
            raise ConfigError("corrupt_max_bit_flips", f"must be an integer >= 1, got {flips!r}")
        windows: list[tuple[float, float]] = []
        for i, window in enumerate(self.outages):
            name = f"outages[{i}]"
            if not isinstance(window, tuple | list) or len(window) != 2:
                raise ConfigError(name, f"must be a (start_s, end_s) pair, got {window!r}")
            start, end = window
            if not all(_is_number(v) and math.isfinite(v) for v in (start, end)):
                raise ConfigError(name, f"start_s and end_s must be finite, got {window!r}")
            if not start < end:
                raise ConfigError(name, f"start_s must be before end_s, got {window!r}")
            windows.append((float(start), float(end)))
        object.__setattr__(self, "outages", tuple(windows))

    @property
    def is_active(self) -> bool:
        """Whether this injects anything at all."""
        ge = self.gilbert_elliott
        return bool(
            self.bernoulli_loss
            or (ge is not None and (ge.loss_in_good or (ge.p_good_to_bad and ge.loss_in_bad)))
            or self.delay_s
            or self.jitter_s
            or self.reorder_probability
            or self.duplicate_probability
            or self.corrupt_probability
            or self.outages
        )

    def in_outage(self, t_s: float) -> bool:
        return any(start <= t_s < end for start, end in self.outages)

    @classmethod
    def symmetric(cls, loss: float = 0.0, delay_s: float = 0.0, jitter_s: float = 0.0) -> Self:
        """Bernoulli loss plus delay and jitter: what the ``--loss``/``--latency-ms``/
        ``--jitter-ms`` flags set on both directions."""
        return cls(bernoulli_loss=loss, delay_s=delay_s, jitter_s=jitter_s)

    @classmethod
    def from_mapping(
        cls, table: Mapping[str, Any], path: str = "faults", source: str | None = None
    ) -> Self:
        """Build from one TOML table such as ``[faults.uplink]``. ``path`` (that table's dotted
        name) and ``source`` (the file) go into the :class:`ConfigError` of a bad entry.

        ``gilbert_elliott`` is a sub-table (``p_good_to_bad``, ``p_bad_to_good``,
        ``loss_in_bad``, ``loss_in_good``); ``outages`` is a list of ``[start_s, end_s]``.
        """
        if not isinstance(table, Mapping):
            raise ConfigError(path, "must be a table", source)
        known = {f.name for f in fields(cls)}
        for key in table:
            if key not in known:
                message = f"unknown key; expected one of {sorted(known)}"
                raise ConfigError(f"{path}.{key}", message, source)
        kwargs = dict(table)
        try:
            ge = kwargs.get("gilbert_elliott")
            if ge is not None:
                kwargs["gilbert_elliott"] = _gilbert_elliott(ge, f"{path}.gilbert_elliott")
            if "outages" in kwargs:
                kwargs["outages"] = _outages(kwargs["outages"])
            return cls(**kwargs)
        except ConfigError as err:
            if not err.field.startswith(f"{path}."):
                err = _reprefix(err, path)
            raise ConfigError(err.field, err.message, source) from None


def _reprefix(err: ConfigError, prefix: str) -> ConfigError:
    """The same error with ``prefix.`` in front of its field."""
    return ConfigError(f"{prefix}.{err.field}", err.message, err.source)


def _outages(value: object) -> tuple[object, ...]:
    if isinstance(value, str | bytes) or not isinstance(value, Iterable):
        raise ConfigError("outages", "must be a list of [start_s, end_s] pairs")
    return tuple(tuple(w) if isinstance(w, list | tuple) else w for w in value)


def _gilbert_elliott(table: object, path: str) -> GilbertElliott:
    if isinstance(table, GilbertElliott):
        return table
    if not isinstance(table, Mapping):
        raise ConfigError(path, "must be a table")
    known = {f.name for f in fields(GilbertElliott)}
    for key in table:
        if key not in known:
            raise ConfigError(f"{path}.{key}", f"unknown key; expected one of {sorted(known)}")
    for key in ("p_good_to_bad", "p_bad_to_good"):
        if key not in table:
            raise ConfigError(f"{path}.{key}", "is required")
    try:
        return GilbertElliott(**table)
    except ConfigError as err:
        raise _reprefix(err, path) from None


def link_faults_from_document(
    doc: Mapping[str, Any], source: str | None = None
) -> tuple[LinkFaults | None, LinkFaults | None]:
    """``(uplink, downlink)`` from a document's ``[faults.uplink]`` and ``[faults.downlink]``
    tables; a missing table is ``None``. Uplink is service to vehicle, downlink the reverse."""
    faults = doc.get("faults")
    if faults is None:
        return None, None
    if not isinstance(faults, Mapping):
        raise ConfigError("faults", "must be a table", source)
    for key in faults:
        if key not in ("uplink", "downlink"):
            raise ConfigError(f"faults.{key}", "unknown table; expected uplink or downlink", source)
    up, down = faults.get("uplink"), faults.get("downlink")
    return (
        None if up is None else LinkFaults.from_mapping(up, "faults.uplink", source),
        None if down is None else LinkFaults.from_mapping(down, "faults.downlink", source),
    )


def load_link_faults(path: str | Path) -> tuple[LinkFaults | None, LinkFaults | None]:
    """``(uplink, downlink)`` from a TOML file; see :func:`link_faults_from_document`."""
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except OSError as exc:
        raise ConfigError("faults", f"cannot read: {exc}", str(path)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("faults", f"not valid TOML: {exc}", str(path)) from None
    return link_faults_from_document(doc, str(path))


@dataclass
class FaultCounters:
    """What the fault model did, per direction. Each counter has ``frames`` (offered),
    ``delivered`` (copies handed on, duplicates included) and one entry per
    :data:`FAULT_KINDS` label: ``lost_*`` and ``corrupted``/``duplicated``/``reordered`` count
    frames; ``delayed`` counts copies given a positive delay."""

    send: Counter[str] = field(default_factory=Counter)
    recv: Counter[str] = field(default_factory=Counter)

    def as_dict(self) -> dict[str, dict[str, int]]:
        keys = ("frames", "delivered", *FAULT_KINDS)
        return {
            name: {k: int(c[k]) for k in keys}
            for name, c in (("send", self.send), ("recv", self.recv))
        }


P = TypeVar("P")


class _Direction(Generic[P]):
    """One direction's fault state: the chain, the release queue and the held-back frame.

    Not thread-safe by itself: :class:`FaultyTransport` holds its lock around every call.
    """

    def __init__(
        self, faults: LinkFaults | None, rng: np.random.Generator, bits_rng: np.random.Generator
    ) -> None:
        self.faults = faults
        self._rng, self._bits_rng = rng, bits_rng
        self.counts: Counter[str] = Counter()
        self._bad = False
        self._queue: list[tuple[float, int, bytes, P]] = []
        self._order = itertools.count()
        self._held: tuple[float, float, list[bytes], P] | None = None  # own release, deadline

    def offer(self, payload: bytes, peer: P, now: float, outage_now: float | None) -> None:
        """Apply the faults to one frame and queue what survives; ``outage_now`` is the
        outage clock's reading (``None``: no outage applies now)."""
        self.counts["frames"] += 1
        f = self.faults
        if f is None:
            self._push(now, payload, peer)
            return
        u = self._rng.random(_DRAWS_PER_FRAME)
        ge = f.gilbert_elliott
        lost_burst = False
        if ge is not None:
            lost_burst = u[0] < (ge.loss_in_bad if self._bad else ge.loss_in_good)
            self._bad = (
                bool(u[1] >= ge.p_bad_to_good) if self._bad else bool(u[1] < ge.p_good_to_bad)
            )
        if outage_now is not None and f.in_outage(outage_now):
            self.counts["lost_outage"] += 1
            return
        if lost_burst:
            self.counts["lost_burst"] += 1
            return
        if u[2] < f.bernoulli_loss:
            self.counts["lost_bernoulli"] += 1
            return
        if u[3] < f.corrupt_probability and payload:
            payload = self._corrupt(payload, f.corrupt_max_bit_flips)
            self.counts["corrupted"] += 1
        copies = [payload]
        if u[4] < f.duplicate_probability:
            copies.append(payload)
            self.counts["duplicated"] += 1
        delays = [self._delay(f, u[6]), self._delay(f, u[7])][: len(copies)]
        if self._held is None and u[5] < f.reorder_probability:
            self.counts["reordered"] += 1
            release = now + delays[0]
            if delays[0] > 0.0:
                self.counts["delayed"] += len(copies)
            self._held = (release, now + f.reorder_max_hold_s, copies, peer)
            return
        last = now
        for copy, delay in zip(copies, delays, strict=True):
            last = max(last, self._schedule(now, delay, copy, peer))
        if self._held is not None:  # the held frame goes right after this one
            own_release, _, held, held_peer = self._held
            self._held = None
            for copy in held:
                self._push(max(own_release, last), copy, held_peer)

    def _delay(self, f: LinkFaults, u: float) -> float:
        return max(f.delay_s + f.jitter_s * (2.0 * float(u) - 1.0), 0.0)

    def _schedule(self, now: float, delay: float, payload: bytes, peer: P) -> float:
        if delay > 0.0:
            self.counts["delayed"] += 1
        self._push(now + delay, payload, peer)
        return now + delay

    def _push(self, release: float, payload: bytes, peer: P) -> None:
        heapq.heappush(self._queue, (release, next(self._order), payload, peer))

    def _corrupt(self, payload: bytes, max_flips: int) -> bytes:
        n_bits = 8 * len(payload)
        k = int(self._bits_rng.integers(1, min(max_flips, n_bits) + 1))
        data = bytearray(payload)
        for bit in self._bits_rng.choice(n_bits, size=k, replace=False):
            data[int(bit) // 8] ^= 1 << (int(bit) % 8)
        return bytes(data)

    def _expire_held(self, now: float) -> None:
        """A held-back frame that waited ``reorder_max_hold_s`` for a successor goes anyway."""
        if self._held is not None and now >= self._held[1]:
            own_release, _, held, held_peer = self._held
            self._held = None
            for copy in held:
                self._push(max(own_release, now), copy, held_peer)

    def due(self, now: float) -> list[tuple[bytes, P]]:
        """Every frame whose release time has come, in release order."""
        self._expire_held(now)
        out: list[tuple[bytes, P]] = []
        while self._queue and self._queue[0][0] <= now:
            _, _, payload, peer = heapq.heappop(self._queue)
            out.append((payload, peer))
        self.counts["delivered"] += len(out)
        return out

    def pop_due(self, now: float) -> tuple[bytes, P] | None:
        """The first frame whose release time has come, if any."""
        self._expire_held(now)
        if self._queue and self._queue[0][0] <= now:
            _, _, payload, peer = heapq.heappop(self._queue)
            self.counts["delivered"] += 1
            return payload, peer
        return None

    def next_event(self) -> float | None:
        """The earliest time something here falls due."""
        times = [self._queue[0][0]] if self._queue else []
        if self._held is not None:
            times.append(self._held[1])
        return min(times) if times else None

    def clear(self) -> None:
        self._queue.clear()
        self._held = None


class FaultyTransport(Closing):
    """A :class:`~protocol.transport.Transport` that injects ``send_faults`` into what it sends
    and ``recv_faults`` into what it receives (``None``: that direction passes untouched).

    ``rng`` seeds both directions (four generators are spawned from it at construction);
    ``clock`` times delays, and outages too unless ``outage_clock`` is given (a clock that may
    read ``None``: no outage applies then, e.g. a descent's sim clock before the descent
    starts). Closing it closes ``inner`` and drops the frames still held. Thread-safe: a lock
    guards the fault state, never held while waiting on ``inner``.
    """

    def __init__(
        self,
        inner: Transport,
        send_faults: LinkFaults | None,
        recv_faults: LinkFaults | None,
        rng: np.random.Generator,
        clock: Clock = time.monotonic,
        outage_clock: OutageClock | None = None,
    ) -> None:
        self.inner = inner
        self._clock = clock
        self._outage_clock: OutageClock = outage_clock or clock
        send_rng, send_bits, recv_rng, recv_bits = rng.spawn(4)
        self._send: _Direction[str | None] = _Direction(send_faults, send_rng, send_bits)
        self._recv: _Direction[str] = _Direction(recv_faults, recv_rng, recv_bits)
        self.counters = FaultCounters(self._send.counts, self._recv.counts)
        self._lock = threading.Lock()
        self._closed = False

    def send(self, payload: bytes, peer: str | None = None) -> None:
        """Apply the send faults; whatever is due (this frame or earlier delayed ones) goes out
        now, the rest on a later ``send`` or ``recv``."""
        with self._lock:
            self._check_open()
            now = self._clock()
            self._send.offer(bytes(payload), peer, now, self._outage_clock())
            self._flush_sends(now)

    def recv(self, timeout_s: float) -> Datagram:
        """The next frame past the receive faults; raises :class:`TransportTimeout` when none is
        due within ``timeout_s`` (wall time). Sends delayed frames that fall due meanwhile.

        It reads the inner transport until that has nothing more, even past the timeout, so a
        ``recv(0)`` takes in everything already queued there (and returns the first that is due).
        """
        deadline = time.monotonic() + max(timeout_s, 0.0)
        drained = False  # the inner transport had nothing at the last look
        while True:
            with self._lock:
                self._check_open()
                now = self._clock()
                self._flush_sends(now)
                ready = self._recv.pop_due(now)
                if ready is not None:
                    return Datagram(ready[1], ready[0])
                remaining = deadline - time.monotonic()
                if drained and remaining <= 0.0:
                    raise TransportTimeout(f"no frame within {timeout_s} s")
                wait = remaining
                for event in (self._send.next_event(), self._recv.next_event()):
                    if event is not None:
                        wait = min(wait, event - now)
            try:
                datagram = self.inner.recv(max(wait, 0.0))
            except TransportTimeout:
                drained = True
                continue
            drained = False
            with self._lock:
                self._recv.offer(
                    datagram.payload, datagram.peer, self._clock(), self._outage_clock()
                )

    def set_outage_clock(self, clock: OutageClock) -> None:
        """Read outage windows on ``clock`` from now on."""
        with self._lock:
            self._outage_clock = clock

    def set_notify(self, callback: Callable[[], None] | None) -> None:
        """Call ``callback`` whenever the inner transport queues a frame (it must notify)."""
        self.inner.set_notify(callback)  # type: ignore[attr-defined]

    def connection_problem(self) -> str | None:
        """The inner transport's, when it can tell why nothing comes through (zenoh)."""
        check = getattr(self.inner, "connection_problem", None)
        return None if check is None else check()

    def seconds_to_next_event(self) -> float | None:
        """Seconds until a delayed frame (either way) falls due; ``None`` when none is held."""
        with self._lock:
            events = [
                e for e in (self._send.next_event(), self._recv.next_event()) if e is not None
            ]
            return None if not events else min(events) - self._clock()

    def _flush_sends(self, now: float) -> None:
        for payload, peer in self._send.due(now):
            self.inner.send(payload, peer)

    def _check_open(self) -> None:
        if self._closed:
            raise TransportClosed("faulty transport closed")

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._send.clear()
            self._recv.clear()
        self.inner.close()
