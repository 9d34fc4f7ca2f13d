"""System ids are unique across processes: allocated by ``pdg credentials``, and, with one shared
key, checked by the service, which refuses a second live vehicle that claims an id another
holds.

Running processes: ``pdg service`` with the test's shared key, and two ``pdg vehicle`` processes
that number their vehicles alike (the same IC, so the same system id 1, under two names).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import pytest

from protocol.credentials import load_guidance_credentials
from service.launcher import UP_LINE, free_port, wait_for_line
from tests.pdg_command import pdg, start_logged


def _vehicle(name: str, port: int, out: Path, *extra: str) -> list[str]:
    return [
        sys.executable, "-m", "pdg.cli", "vehicle", "--case", "2", "--ics", "0", "--name", name,
        "--port", str(port), "--out", str(out), "--mode", "realtime", "--speed", "10", *extra,
    ]  # fmt: skip


@pytest.mark.timeout(90)
def test_a_second_vehicle_with_a_taken_system_id_is_refused_and_told_why(
    tmp_path: Path,
) -> None:
    port = free_port()
    with ExitStack() as stack:

        def start(argv: list[str], name: str) -> subprocess.Popen[bytes]:
            return start_logged(argv, tmp_path / f"{name}.log", stack)

        service = start(
            [sys.executable, "-m", "pdg.cli", "service", "--port", str(port)], "service"
        )
        wait_for_line(service, tmp_path / "service.log", UP_LINE, 30.0, "service")
        first = start(_vehicle("first", port, tmp_path / "first"), "first")
        deadline = time.monotonic() + 30
        while "session opened" not in (tmp_path / "service.log").read_text():
            assert time.monotonic() < deadline, (tmp_path / "service.log").read_text()
            time.sleep(0.05)
        second = start(
            _vehicle("second", port, tmp_path / "second", "--start-timeout", "3"), "second"
        )
        assert second.wait(timeout=40) == 1
        assert first.wait(timeout=40) == 0, (tmp_path / "first.log").read_text()[-2000:]
    landed = json.loads((tmp_path / "first" / "first-c2-00.json").read_text())
    refused = json.loads((tmp_path / "second" / "second-c2-00.json").read_text())
    assert landed["landed"] is True
    assert not landed["decode_rejections"], landed["decode_rejections"]  # no false replays
    assert refused["error"]["reason"] == "refused", refused["error"]
    assert "system_id_in_use" in refused["error"]["message"]
    assert "system_id_in_use" in (tmp_path / "service.log").read_text()


@pytest.mark.timeout(60)
def test_credentials_allocate_every_vehicle_its_own_system_id(tmp_path: Path) -> None:
    made = pdg("credentials", "--out", str(tmp_path / "c"), "--case", "all", timeout=60)
    assert made.returncode == 0, made.stderr
    keystore = load_guidance_credentials(tmp_path / "c" / "guidance").keystore
    ids = [entry.system_id for entry in keystore.values()]
    assert len(ids) == len(set(ids)) == len(keystore) > 20  # every case's ICs, none shared
    too_many = pdg(
        "credentials", "--out", str(tmp_path / "d"), "--case", "1",
        *[a for k in range(250) for a in ("--vehicle", f"extra-{k}")], timeout=60,
    )  # fmt: skip
    assert too_many.returncode == 2
    assert "vehicles" in too_many.stderr
    assert not (tmp_path / "d").exists()
