"""Checkpoints: a file replaced whole or not at all, and when a flight's next one is due.

A flight rewrites its files as it flies, so that a killed process leaves them readable up to
its last checkpoint. Each file is written to a temporary file beside it and renamed over it
(``os.replace``): a reader, or a kill at any instant, finds the previous version or the new
one, never part of one. Nothing is fsynced: once written, the bytes are the kernel's, which is
all a killed process needs (a power loss may still take the last checkpoints).
"""

from __future__ import annotations

import contextlib
import math
import os
import secrets
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO

CHECKPOINT_INTERVAL_S = 1.0
"""Wall time between two checkpoints of one flight [s]."""

_GOLDEN_FRACTION = (math.sqrt(5.0) - 1.0) / 2.0


def replace_atomically(path: Path, write: Callable[[IO[bytes]], object]) -> None:
    """Replace ``path`` with what ``write`` writes to the binary file it is given: a new
    temporary file in the same folder (a random name, created exclusively, so that nothing
    planted there, a symbolic link included, is written through; with the permissions a
    plain ``open`` gives), renamed over ``path`` once complete, and removed if ``write``
    fails."""
    temporary = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as file:
            write(file)
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise


@dataclass
class CheckpointSchedule:
    """Due every ``interval_s`` of wall time, on a grid whose first point is ``next_s``; a
    late check does not make checkpoints pile up, it moves on to the grid's next point."""

    next_s: float
    interval_s: float = CHECKPOINT_INTERVAL_S

    @classmethod
    def spread(
        cls, start_s: float, key: int, interval_s: float = CHECKPOINT_INTERVAL_S
    ) -> CheckpointSchedule:
        """The schedule of the vehicle with ``key`` (its system id) from ``start_s``: first
        due after a fraction of an interval that differs per key (golden-ratio steps, so that
        the checkpoints of any run of consecutive keys are spread over the interval, and a
        fleet never writes all its files at once)."""
        return cls(start_s + interval_s * (key * _GOLDEN_FRACTION % 1.0), interval_s)

    def due(self, now_s: float) -> bool:
        """Whether a checkpoint is due at ``now_s``; if so, the next falls on the next grid
        point after ``now_s``."""
        if now_s < self.next_s:
            return False
        self.next_s += self.interval_s * (1 + (now_s - self.next_s) // self.interval_s)
        return True
