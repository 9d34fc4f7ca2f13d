"""``pdg tlog``: a telemetry log read back with the project's dialect, as text, CSV and plots.

A ``.tlog`` (:mod:`sim_vehicle.tlog`) is a run of records, each a big-endian uint64 of
microseconds since the Unix epoch followed by one MAVLink frame. Every frame is decoded with
the pdg dialect (``protocol/dialect/pdg.xml``: common.xml plus PDG_MASS, PDG_VEHICLE,
PDG_MISSION, PDG_GUIDANCE_DIAG, PROTOCOL_VERSION), so the project's own messages read by name.
A log cut off mid-record (a killed run) reads up to its last whole record; a frame that fails
its checksum, or whose id the dialect lacks, is counted and skipped.

- text: one line per message, ``<UTC time> <NAME> {field : value, ...}``, like mavlogdump.py;
- ``--csv DIR``: one ``<NAME>.csv`` per message type: ``timestamp`` then the message's fields
  (array fields as space-separated values);
- ``--plots DIR``: the vehicle's trajectory in the descent plane (LOCAL_POSITION_NED: x north,
  height -z), and the thrust it was sent over time (SET_POSITION_TARGET_LOCAL_NED force
  setpoints: afx, -afz).
"""

from __future__ import annotations

import csv
import struct
import sys
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TextIO

from pdg_errors import ConfigError
from protocol.dialect.generated import pdg as mav

_STAMP = struct.Struct(">Q")
_V2_HEADER, _V1_HEADER, _CRC, _SIGNATURE = 10, 6, 2, 13


@dataclass
class TlogRead:
    """What reading a log met besides its messages."""

    skipped: Counter[str] = field(default_factory=Counter)


def _frame_length(data: bytes, at: int) -> int | None:
    """The length of the frame starting at ``at``, or None when it is not a MAVLink frame."""
    if at + 3 > len(data):
        return None
    magic, length = data[at], data[at + 1]
    if magic == 0xFD:
        signed = data[at + 2] & 0x01
        return _V2_HEADER + length + _CRC + (_SIGNATURE if signed else 0)
    if magic == 0xFE:
        return _V1_HEADER + length + _CRC
    return None


def read_tlog(path: Path, read: TlogRead | None = None) -> Iterator[tuple[float, Any]]:
    """(wall time [s since the epoch], pymavlink message) for each whole record of ``path``."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ConfigError("file", f"cannot read tlog: {err.strerror}", str(path)) from err
    read = read if read is not None else TlogRead()
    parser = mav.MAVLink(None)
    at = 0
    while at + _STAMP.size <= len(data):
        (stamp_us,) = _STAMP.unpack_from(data, at)
        length = _frame_length(data, at + _STAMP.size)
        if length is None:
            read.skipped["not_a_frame"] += 1
            return
        start, end = at + _STAMP.size, at + _STAMP.size + length
        if end > len(data):
            read.skipped["truncated"] += 1
            return
        at = end
        try:
            message = parser.decode(bytearray(data[start:end]))
        except Exception as err:  # pymavlink raises MAVError, KeyError, struct.error, ...
            read.skipped[type(err).__name__] += 1
            continue
        yield stamp_us * 1e-6, message


def _utc(stamp_s: float) -> str:
    return datetime.fromtimestamp(stamp_s, UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]


def _cell(value: Any) -> Any:
    if isinstance(value, list | tuple):
        return " ".join(str(v) for v in value)
    if isinstance(value, bytes):
        return value.decode("ascii", "replace")
    return value


def write_text(records: Sequence[tuple[float, Any]], out: TextIO) -> None:
    for stamp, message in records:
        out.write(f"{_utc(stamp)} {message}\n")


def write_csv(records: Sequence[tuple[float, Any]], out_dir: Path) -> list[Path]:
    """One CSV per message type; returns the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    by_type: dict[str, list[tuple[float, Any]]] = {}
    for stamp, message in records:
        by_type.setdefault(message.get_type(), []).append((stamp, message))
    paths = []
    for name, rows in sorted(by_type.items()):
        path = out_dir / f"{name}.csv"
        fieldnames = list(rows[0][1].get_fieldnames())
        with path.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["timestamp", *fieldnames])
            for stamp, message in rows:
                writer.writerow([f"{stamp:.6f}", *(_cell(getattr(message, n)) for n in fieldnames)])
        paths.append(path)
    return paths


def write_plots(records: Sequence[tuple[float, Any]], out_dir: Path) -> list[Path]:
    """The trajectory and the thrust setpoints; returns the paths written."""
    from sim_vehicle.plots import pyplot

    plt = pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    positions = [m for _, m in records if m.get_type() == "LOCAL_POSITION_NED"]
    setpoints = [m for _, m in records if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    paths = []
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot([m.x for m in positions], [-m.z for m in positions])
    ax.set_xlabel("x north (downrange) [m]")
    ax.set_ylabel("height -z [m]")
    ax.set_title("trajectory (LOCAL_POSITION_NED)")
    ax.grid(True)
    paths.append(out_dir / "trajectory.png")
    fig.savefig(paths[-1], dpi=100, bbox_inches="tight")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    t = [m.time_boot_ms / 1000.0 for m in setpoints]
    ax.plot(t, [m.afx for m in setpoints], label="Fx (afx)")
    ax.plot(t, [-m.afz for m in setpoints], label="Fz (-afz)")
    ax.set_xlabel("sim time of the state answered [s]")
    ax.set_ylabel("thrust setpoint [N]")
    ax.set_title("thrust (SET_POSITION_TARGET_LOCAL_NED)")
    ax.legend()
    ax.grid(True)
    paths.append(out_dir / "thrust.png")
    fig.savefig(paths[-1], dpi=100, bbox_inches="tight")
    plt.close(fig)
    return paths


@dataclass(frozen=True)
class TlogConfig:
    path: Path
    types: frozenset[str] | None = None
    """Only these message names (None: all)."""
    text: bool = True
    csv_dir: Path | None = None
    plots_dir: Path | None = None


def run(config: TlogConfig, out: TextIO = sys.stdout) -> int:
    """``pdg tlog``: decode, then write what was asked; a count of skipped frames goes to
    stderr. Exit code 0."""
    read = TlogRead()
    records = [
        (stamp, message)
        for stamp, message in read_tlog(config.path, read)
        if config.types is None or message.get_type() in config.types
    ]
    if config.text:
        write_text(records, out)
    if config.csv_dir is not None:
        write_csv(records, config.csv_dir)
    if config.plots_dir is not None:
        write_plots(records, config.plots_dir)
    if read.skipped:
        print(f"skipped: {dict(read.skipped)}", file=sys.stderr)
    return 0
