"""Counts released at most once per interval per key: what keeps a flood of rejections down to
one log line (or STATUSTEXT) per second, each with the count since the one before."""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

K = TypeVar("K", bound=Hashable)


class RateLimitedCounts(Generic[K]):
    """Occurrences per key. The first one of a key is released at once; those that follow
    within ``interval_s`` are held and released together, with their count, by the first
    :meth:`add` or :meth:`due` after the interval. ``clock`` gives seconds (monotonic)."""

    def __init__(self, interval_s: float, clock: Callable[[], float]) -> None:
        self.interval_s, self._clock = interval_s, clock
        self._released_s: dict[K, float] = {}
        self._held: dict[K, int] = {}
        self._next_due_s = math.inf

    def add(self, key: K, n: int = 1) -> int:
        """Count ``n`` more of ``key``; the count to report now (with those held), or 0."""
        now = self._clock()
        count = self._held.pop(key, 0) + n
        released = self._released_s.get(key, -math.inf)
        if now - released >= self.interval_s:
            self._released_s[key] = now
            return count
        self._held[key] = count
        self._next_due_s = min(self._next_due_s, released + self.interval_s)
        return 0

    def due(self) -> list[tuple[K, int]]:
        """The held counts whose interval has passed, released now (cheap when none is)."""
        now = self._clock()
        if now < self._next_due_s:
            return []
        out, next_due = [], math.inf
        for key, count in list(self._held.items()):
            due_s = self._released_s[key] + self.interval_s
            if due_s <= now:
                del self._held[key]
                self._released_s[key] = now
                out.append((key, count))
            else:
                next_due = min(next_due, due_s)
        self._next_due_s = next_due
        return out
