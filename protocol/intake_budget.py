"""How much of what a service endpoint receives may go on to the decoder: the limits, and the
budget of sources not yet known. Pure: the caller gives the time.

A source is *known* once a frame from it has decoded and passed the signature checks; the
service takes known sources' datagrams first, at most ``known_per_pass`` from each in one pass.
What comes to the shared socket (strangers', and known sources' without a socket of their own)
is read at most ``shared_per_window`` datagrams per ``window_s`` (:class:`WindowQuota`): the
kernel drops the rest when that socket's buffer is full, at no cost to the service. Of what is
read, a stranger's datagrams reach the decoder at most ``stranger_per_window`` per stranger and
``strangers_per_window`` for all of them together in each window (:class:`StrangerBudget`);
the rest are dropped before decoding. So neither the rate nor the number of sources of a flood
can make the service's work grow, and a stranger's budget is spent only once the total allows
it, so the state kept per window is bounded by that total too.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

NOT_MAVLINK2 = "not_mavlink2"
"""A stranger's datagram that does not start with the MAVLink 2 magic (0xFD)."""
STRANGER_LIMIT = "stranger_limit"
"""A stranger's datagram over its own budget for the window."""
STRANGERS_LIMIT = "strangers_limit"
"""A stranger's datagram over the budget of all strangers for the window."""
KNOWN_LIMIT = "known_limit"
"""A known source's datagram over ``known_per_pass`` (when it reaches the shared queue)."""


@dataclass(frozen=True)
class IntakeLimits:
    """The bounds of a guarded intake (:mod:`protocol.udp_intake`); every one >= 1."""

    reads_per_pass: int = 256
    """Datagrams read from the shared socket in one pass, at most."""
    shared_per_window: int = 2000
    """Datagrams read from the shared socket per window, at most."""
    known_per_pass: int = 8
    """Datagrams taken from one known source in one pass, at most (a vehicle sends one state
    per control sample)."""
    stranger_per_window: int = 4
    """Datagrams of one stranger let through to the decoder per window."""
    strangers_per_window: int = 1000
    """Datagrams of all strangers together let through to the decoder per window."""
    window_s: float = 0.1
    own_sockets: int = 1024
    """Known sources with a socket of their own, at most; one known beyond them is still taken
    first, from the shared socket."""
    known_idle_s: float = 30.0
    """A known source silent this long is a stranger again (and its own socket is closed)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not value > 0 or (f.type == "int" and value < 1):
                raise ValueError(f"intake limit {f.name} must be > 0 (>= 1 if a count): {value}")


class WindowQuota:
    """At most ``limit`` of something per window of ``window_s``."""

    def __init__(self, limit: int, window_s: float) -> None:
        self._limit, self._window_s = limit, window_s
        self._window_start_s = -float("inf")
        self._used = 0

    def left(self, now_s: float) -> int:
        """What may still be taken in the window ``now_s`` falls in."""
        if now_s - self._window_start_s >= self._window_s:
            self._window_start_s, self._used = now_s, 0
        return self._limit - self._used

    def take(self, n: int) -> None:
        self._used += n

    def window_end_s(self) -> float:
        """When the current window ends (and the quota is whole again)."""
        return self._window_start_s + self._window_s


class StrangerBudget:
    """What strangers may still send to the decoder in the current window."""

    def __init__(self, limits: IntakeLimits) -> None:
        self._limits = limits
        self._window_start_s = -float("inf")
        self._total = 0
        self._by_source: dict[str, int] = {}

    def admit(self, source: str, now_s: float) -> str | None:
        """None when a datagram from ``source`` may be decoded, else why it is dropped
        (:data:`STRANGERS_LIMIT`, :data:`STRANGER_LIMIT`)."""
        limits = self._limits
        if now_s - self._window_start_s >= limits.window_s:
            self._window_start_s, self._total = now_s, 0
            self._by_source.clear()
        if self._total >= limits.strangers_per_window:
            return STRANGERS_LIMIT
        taken = self._by_source.get(source, 0)
        if taken >= limits.stranger_per_window:
            return STRANGER_LIMIT
        self._by_source[source] = taken + 1
        self._total += 1
        return None
