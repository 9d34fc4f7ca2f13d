"""A tlog written by :class:`~sim_vehicle.tlog.TlogWriter` reads in pymavlink's mavlogdump.py,
the standard tool, with its default dialect or ours, and still reads after a run killed
mid-record."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from protocol.codec import Codec
from protocol.dialect.generated import pdg as mav
from protocol.messages import Heartbeat, Setpoint, VehicleState
from sim_vehicle.tlog import TlogWriter
from sim_vehicle.tlog_report import TlogRead, read_tlog
from tests.pdg_command import pdg

WALL0_S = 1_700_000_000.0
STEPS = 3

# mavlogdump with our dialect registered where ``--dialect pdg`` looks for it.
WITH_OUR_DIALECT = """
import runpy, sys
import pymavlink.dialects.v20 as v20
from protocol.dialect.generated import pdg
sys.modules["pymavlink.dialects.v20.pdg"] = v20.pdg = pdg
sys.argv = ["mavlogdump.py", "--dialect", "pdg", *sys.argv[1:]]
runpy.run_module("pymavlink.tools.mavlogdump", run_name="__main__")
"""


def write_log(path: Path) -> int:
    """HEARTBEAT, then per step the vehicle's state (LOCAL_POSITION_NED, PDG_MASS) and the
    guidance's answer (SET_POSITION_TARGET_LOCAL_NED), stamped 0.25 s apart (exact in us).
    Returns the length of the last record."""
    vehicle, guidance = Codec(3, 1), Codec(250, 191)
    frame = b""
    with TlogWriter(path) as tlog:
        for frame in vehicle.encode(Heartbeat(is_guidance=False, active=True)):
            tlog.write(frame, WALL0_S)
        for k in range(STEPS):
            r_m, v_m_s = np.array([100.0 + k, 1500.0 - k]), np.array([-1.0, -50.0])
            state = VehicleState(0.1 * k, r_m, v_m_s, 1900.0 - k, 300.0 - k)
            for frame in vehicle.encode(state):
                tlog.write(frame, WALL0_S + 0.5 * k + 0.25)
            setpoint = Setpoint(0.1 * k, np.array([1000.0, 5000.0 + k]))
            for frame in guidance.encode(setpoint, target_system=3):
                tlog.write(frame, WALL0_S + 0.5 * k + 0.5)
    return 8 + len(frame)  # big-endian uint64 microseconds, then the frame


def mavlogdump(path: Path, *, our_dialect: bool = False) -> list[dict[str, Any]]:
    """mavlogdump's records, as (``meta``, ``data``) JSON objects."""
    if our_dialect:
        command = [sys.executable, "-c", WITH_OUR_DIALECT]
    else:
        command = [sys.executable, "-m", "pymavlink.tools.mavlogdump"]
    done = subprocess.run(
        [*command, "--format", "json", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert done.returncode == 0, done.stderr
    return [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]


@pytest.fixture
def log(tmp_path: Path) -> Path:
    path = tmp_path / "lander.tlog"
    write_log(path)
    return path


@pytest.mark.timeout(90)
def test_mavlogdump_lists_the_states(log: Path) -> None:
    records = mavlogdump(log)
    types = [r["meta"]["type"] for r in records]
    unknown_mass = f"UNKNOWN_{mav.MAVLINK_MSG_ID_PDG_MASS}"  # not in its default dialect ...
    step = ["LOCAL_POSITION_NED", unknown_mass, "SET_POSITION_TARGET_LOCAL_NED"]
    assert types == ["HEARTBEAT", *step * STEPS]  # ... yet everything after it still reads
    positions = [r for r in records if r["meta"]["type"] == "LOCAL_POSITION_NED"]
    for k, record in enumerate(positions):
        data = record["data"]
        assert data["time_boot_ms"] == 100 * k
        assert (data["x"], data["y"], data["z"]) == (100.0 + k, 0.0, -(1500.0 - k))  # NED
        assert (data["vx"], data["vy"], data["vz"]) == (-1.0, 0.0, 50.0)
        assert record["meta"]["timestamp"] == pytest.approx(WALL0_S + 0.5 * k + 0.25, abs=1e-6)
    setpoints = [r["data"] for r in records if r["meta"]["type"] == "SET_POSITION_TARGET_LOCAL_NED"]
    assert [(s["type_mask"], s["afx"], s["afz"]) for s in setpoints] == [
        (3647, 1000.0, -(5000.0 + k)) for k in range(STEPS)
    ]


@pytest.mark.timeout(90)
def test_mavlogdump_decodes_our_messages_with_our_dialect(log: Path) -> None:
    records = mavlogdump(log, our_dialect=True)
    masses = [r["data"] for r in records if r["meta"]["type"] == "PDG_MASS"]
    assert masses == [
        {"time_boot_ms": 100 * k, "mass_kg": 1900.0 - k, "propellant_kg": 300.0 - k}
        for k in range(STEPS)
    ]


@pytest.mark.timeout(90)
@pytest.mark.parametrize("cut", ["mid_frame", "mid_timestamp"])
def test_a_killed_run_reads_up_to_its_last_whole_record(tmp_path: Path, cut: str) -> None:
    log = tmp_path / "lander.tlog"
    last_record_len = write_log(log)
    whole = mavlogdump(log)
    data = log.read_bytes()
    keep = len(data) - last_record_len + (30 if cut == "mid_frame" else 3)
    cut_log = log.with_name("killed.tlog")
    cut_log.write_bytes(data[:keep])
    assert mavlogdump(cut_log) == whole[:-1]


@pytest.mark.timeout(10)
def test_flush_writes_at_most_once_per_interval(tmp_path: Path) -> None:
    path = tmp_path / "lander.tlog"
    with TlogWriter(path, flush_interval_s=3600.0) as tlog:
        tlog.write(b"a" * 10, WALL0_S)
        tlog.flush()  # the first flush writes
        assert path.stat().st_size == 18
        tlog.write(b"b" * 10, WALL0_S)
        tlog.flush()  # within the interval: still buffered
        assert path.stat().st_size == 18
    assert path.stat().st_size == 36  # closing writes the rest


@pytest.mark.timeout(90)
def test_pdg_tlog_decodes_with_our_dialect_to_text_csv_and_plots(log: Path, tmp_path: Path) -> None:
    done = pdg("tlog", str(log), "--types", "PDG_MASS,LOCAL_POSITION_NED",
               "--csv", str(tmp_path / "csv"), "--plots", str(tmp_path / "plots"))  # fmt: skip
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert len(lines) == 2 * STEPS
    assert "PDG_MASS {time_boot_ms : 0, mass_kg : 1900.0, propellant_kg : 300.0}" in lines[1]
    assert lines[0].startswith("2023-11-14 22:13:20.250 LOCAL_POSITION_NED")  # WALL0_S + 0.25
    with (tmp_path / "csv" / "PDG_MASS.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["time_boot_ms"], float(r["propellant_kg"])) for r in rows] == [
        (str(100 * k), 300.0 - k) for k in range(STEPS)
    ]
    assert float(rows[0]["timestamp"]) == pytest.approx(WALL0_S + 0.25, abs=1e-6)
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == [
        "thrust.png",
        "trajectory.png",
    ]


@pytest.mark.timeout(30)
def test_pdg_tlog_reads_a_killed_run_and_counts_what_it_skipped(tmp_path: Path) -> None:
    log = tmp_path / "lander.tlog"
    last = write_log(log)
    data = log.read_bytes()
    log.write_bytes(data[: len(data) - last + 30])  # cut inside the last frame
    read = TlogRead()
    records = list(read_tlog(log, read))
    assert len(records) == 1 + 3 * STEPS - 1
    assert read.skipped == {"truncated": 1}
    missing = pdg("tlog", str(tmp_path / "nope.tlog"))
    assert missing.returncode == 2
    assert "nope.tlog" in missing.stderr
