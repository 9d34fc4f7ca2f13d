"""Telemetry log in the standard ``.tlog`` layout: each frame prefixed by a big-endian uint64
of microseconds since the Unix epoch, as MAVProxy and pymavlink's mavlogdump.py read it.

Records are buffered and flushed once per control sample (``flush``), so a killed run still
leaves a readable log that ends at most one sample early.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

from protocol.closing import Closing


class TlogWriter(Closing):
    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file = path.open("wb")

    def write(self, frame: bytes, wall_time_s: float | None = None) -> None:
        stamp = time.time() if wall_time_s is None else wall_time_s
        self._file.write(struct.pack(">Q", round(stamp * 1e6)) + frame)

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()
