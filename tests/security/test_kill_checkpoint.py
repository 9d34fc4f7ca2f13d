"""Nothing lost on a kill: a SIGKILLed ``pdg vehicle`` leaves its summary and trajectory
readable up to its last checkpoint, marked incomplete; a kill in the middle of a write never
leaves a torn file, and a link planted where the writer puts its temporary is not written
through. A flight that ends writes them complete, with the summary's fields as before."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim_vehicle import checkpoint
from sim_vehicle.checkpoint import CHECKPOINT_INTERVAL_S
from sim_vehicle.tlog_report import read_tlog
from tests.integration.conftest import start_service
from tests.pdg_command import stop_group

NAME = "lander-c1-00"
SPEED = 2.0  # a 50 s descent lasts 25 s of wall time: long enough to be killed mid-flight

SUMMARY_FIELDS = (
    "vehicle", "case", "ic", "seed", "mode", "error", "events", "failsafe_samples", "counters",
    "onboard_guard_interventions", "decode_rejections", "landed", "precise", "crashed",
    "below_floor", "miss_m", "touchdown_speed_m_s", "vx_f_m_s", "vz_f_m_s", "fuel_kg",
    "min_glide_slope_margin_m", "cone_violated", "max_abs_fx_n", "max_abs_fz_n", "box_violated",
    "fx_saturated_s", "fz_saturated_s", "t_end_s", "law", "rx0_m", "rz0_m", "vx0_m_s",
    "vz0_m_s", "wall_s",
)  # fmt: skip
"""What ``<name>.json`` held before checkpoints (a lander that flew its descent)."""
TRAJECTORY_ARRAYS = ["t_s", "r_m", "v_m_s", "mass_kg", "force_n"]


def start_vehicle(out: Path, port: int, *args: str) -> subprocess.Popen[str]:
    """``pdg vehicle`` for case 1, IC 0, in its own process group, its output in
    ``out``/vehicle.log."""
    out.mkdir()
    with (out / "vehicle.log").open("wb") as log:
        return subprocess.Popen(
            [sys.executable, "-m", "pdg.cli", "vehicle", "--ics", "0", "--port", str(port),
             "--out", str(out), *args],
            stdout=log, stderr=subprocess.STDOUT, text=True, start_new_session=True,
        )  # fmt: skip


def read_summary(out: Path) -> dict[str, Any] | None:
    """The vehicle's ``<name>.json``, or None while it has none."""
    with contextlib.suppress(FileNotFoundError):
        record: dict[str, Any] = json.loads((out / f"{NAME}.json").read_text())
        return record
    return None


def last_state_time_s(tlog: Path) -> float:
    """The sim time of the last state the vehicle logged."""
    times = [m.time_boot_ms for _, m in read_tlog(tlog) if m.get_type() == "LOCAL_POSITION_NED"]
    return times[-1] / 1000.0


@pytest.mark.timeout(90)
def test_a_sigkilled_vehicle_leaves_its_files_up_to_its_last_checkpoint(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with contextlib.ExitStack() as stack:
        service = stack.enter_context(start_service(tmp_path))
        vehicle = start_vehicle(
            out, service.port, "--mode", "realtime", "--speed", str(SPEED), "--start-timeout", "60"
        )
        stack.callback(stop_group, vehicle)
        deadline = time.monotonic() + 60.0
        while (first := read_summary(out)) is None or first["sim_t_s"] < 2.0:
            assert vehicle.poll() is None, (out / "vehicle.log").read_text()
            assert time.monotonic() < deadline, "no checkpoint 1 s into the flight"
            time.sleep(0.05)
        seen = set()
        watch_until = time.monotonic() + 3 * CHECKPOINT_INTERVAL_S
        while time.monotonic() < watch_until:  # every read, mid-rewrite or not, parses
            record = read_summary(out)
            assert record is not None
            assert record["complete"] is False
            seen.add(record["sim_t_s"])
            time.sleep(0.05)
        os.killpg(vehicle.pid, signal.SIGKILL)
        vehicle.wait(timeout=10)

    summary = read_summary(out)
    assert summary is not None
    assert summary["complete"] is False  # still flying when it was last written
    assert summary["vehicle"] == NAME
    assert summary["error"] is None
    assert summary["events"][0]["event"] == "descent started"
    assert len(seen) >= 2, f"the summary was not rewritten while it flew: {seen}"
    with np.load(out / f"{NAME}.npz") as z:
        assert z.files == TRAJECTORY_ARRAYS
        t_s, force_n = z["t_s"], z["force_n"]
    assert np.allclose(np.diff(t_s), 0.1)
    assert force_n.shape == (len(t_s) - 1, 2)
    assert t_s[-1] >= summary["sim_t_s"] >= max(seen)  # the trajectory is written first
    killed_at_s = last_state_time_s(out / f"{NAME}.tlog")
    assert t_s[-1] >= killed_at_s - 3 * CHECKPOINT_INTERVAL_S * SPEED, (t_s[-1], killed_at_s)


@pytest.mark.timeout(90)
def test_a_finished_flight_writes_complete_files_with_the_summary_of_before(
    tmp_path: Path,
) -> None:
    out = tmp_path / "out"
    with start_service(tmp_path) as service:
        vehicle = start_vehicle(out, service.port, "--mode", "lockstep")
        try:
            assert vehicle.wait(timeout=60) == 0, (out / "vehicle.log").read_text()
        finally:
            stop_group(vehicle)
    summary = read_summary(out)
    assert summary is not None
    assert summary["complete"] is True
    assert summary["landed"] is True
    assert list(summary)[-2:] == ["complete", "sim_t_s"]
    assert [k for k in summary if k in SUMMARY_FIELDS] == list(SUMMARY_FIELDS)
    assert summary["events"][-1]["event"].startswith("landed: ")
    with np.load(out / f"{NAME}.npz") as z:
        assert z.files == TRAJECTORY_ARRAYS
        assert len(z["t_s"]) == 501  # the whole descent, 50 s at 10 Hz
        assert summary["sim_t_s"] == summary["t_end_s"] == z["t_s"][-1] == 50.0
    assert not list(out.glob(".*.tmp"))


PIECE, PIECES = b"x" * 1024, 64
KILLED_WRITER = """
import os, signal, sys
from pathlib import Path
from sim_vehicle.checkpoint import replace_atomically

path, (piece_bytes, pieces, kill_after) = Path(sys.argv[1]), map(int, sys.argv[2:])
piece = b"x" * piece_bytes

def write(version, kill_after=None):
    def write_pieces(file):
        file.write(b'{"version": %d, "pad": "' % version)
        for k in range(pieces):
            if k == kill_after:
                file.flush()  # what was written so far reaches the file, then the kill
                os.kill(os.getpid(), signal.SIGKILL)
            file.write(piece)
        file.write(b'"}')
    replace_atomically(path, write_pieces)

write(1)
write(2, kill_after)
"""


@pytest.mark.timeout(60)
@pytest.mark.parametrize("kill_after", [0, PIECES // 2, PIECES - 1])
def test_a_kill_in_the_middle_of_a_write_leaves_the_previous_file_whole(
    tmp_path: Path, kill_after: int
) -> None:
    """A writer SIGKILLed while it writes version 2 (after ``kill_after`` of its 64 pieces):
    the file is still version 1, whole; the torn version 2 is only in a temporary beside it."""
    path = tmp_path / "summary.json"
    sizes = [str(len(PIECE)), str(PIECES), str(kill_after)]
    writer = subprocess.run(
        [sys.executable, "-c", KILLED_WRITER, str(path), *sizes],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert writer.returncode == -signal.SIGKILL, writer.stderr
    assert json.loads(path.read_text()) == {"version": 1, "pad": (PIECE * PIECES).decode()}
    (temporary,) = tmp_path.glob(".summary.json.*.tmp")
    assert temporary.read_bytes() == b'{"version": 2, "pad": "' + PIECE * kill_after


@pytest.mark.timeout(10)
def test_a_link_planted_at_the_temporary_name_is_not_written_through(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Someone who guessed the temporary's name and put a symbolic link there: the write is
    refused, and neither the link's target nor the file is touched."""
    victim, path = tmp_path / "victim", tmp_path / "lander.json"
    victim.write_text("precious")
    path.write_text("checkpoint 1")
    monkeypatch.setattr(checkpoint.secrets, "token_hex", lambda n: "guessed")
    (tmp_path / ".lander.json.guessed.tmp").symlink_to(victim)
    with pytest.raises(FileExistsError):
        checkpoint.replace_atomically(path, lambda f: f.write(b"checkpoint 2"))
    assert victim.read_text() == "precious"
    assert path.read_text() == "checkpoint 1"
