"""Telemetry log in the standard ``.tlog`` layout: each frame prefixed by a big-endian uint64
of microseconds since the Unix epoch, as MAVProxy and pymavlink's mavlogdump.py read it.

Records are buffered; the runtime calls ``flush`` after every control sample, which writes
them out when ``flush_interval_s`` of wall time has passed since the last write (a realtime
fleet at speed 10 would otherwise make thousands of writes a second). A killed run therefore
still leaves a readable log that ends at most that interval early.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

from protocol.closing import Closing


class TlogWriter(Closing):
    def __init__(self, path: Path, flush_interval_s: float = 0.1) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file = path.open("wb")
        self._interval_s = flush_interval_s
        self._flushed_s = -float("inf")

    def write(self, frame: bytes, wall_time_s: float | None = None) -> None:
        stamp = time.time() if wall_time_s is None else wall_time_s
        self._file.write(struct.pack(">Q", round(stamp * 1e6)) + frame)

    def flush(self) -> None:
        """Write the buffered records if ``flush_interval_s`` has passed since the last write."""
        now = time.monotonic()
        if now - self._flushed_s >= self._interval_s:
            self._file.flush()
            self._flushed_s = now

    def close(self) -> None:
        self._file.close()
