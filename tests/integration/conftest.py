"""Fixtures that start the real guidance service as a subprocess and always stop it.

The service reads the test's signing key from a file (``--key-file``), the in-process
vehicles from $PDG_MAVLINK_KEY (tests/conftest.py): both ways of configuring it are flown.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from protocol.signing import DEFAULT_KEY_ENV


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class RunningService:
    process: subprocess.Popen[str]
    port: int
    log_path: Path

    def stop(self) -> float:
        """SIGTERM, then the seconds it took to exit."""
        start = time.monotonic()
        self.process.send_signal(signal.SIGTERM)
        self.process.wait(timeout=10)
        return time.monotonic() - start


def start_service(
    tmp_path: Path, *extra: str, transport: str = "zenoh", signed: bool = True
) -> RunningService:
    """``pdg service`` with the test's key in a file; ``signed=False``: --insecure-no-signing."""
    if transport == "udp":
        port = free_port(socket.SOCK_DGRAM)
        link = ["--transport", "udp", "--udp-service", f"127.0.0.1:{port}"]
    else:
        port = free_port()
        link = ["--port", str(port)]
    if signed:
        key_file = tmp_path / "service.key"
        key_file.write_text(os.environ[DEFAULT_KEY_ENV])
        link += ["--key-file", str(key_file)]
    else:
        link.append("--insecure-no-signing")
    env = {k: v for k, v in os.environ.items() if k != DEFAULT_KEY_ENV}
    log_path = tmp_path / "service.log"
    log = log_path.open("w")
    process = subprocess.Popen(
        [sys.executable, "-m", "pdg.cli", "service", *link, *extra],
        stdout=log,
        stderr=subprocess.STDOUT,
        text=True,
        env={**env, "PYTHONUNBUFFERED": "1"},
    )
    deadline = time.monotonic() + 30
    while "guidance service up" not in log_path.read_text():  # its own readiness line
        if process.poll() is not None or time.monotonic() > deadline:
            process.kill()
            raise RuntimeError("service did not start:\n" + log_path.read_text())
        time.sleep(0.05)
    return RunningService(process, port, log_path)


@pytest.fixture
def service_factory(tmp_path: Path) -> Iterator[object]:
    started: list[RunningService] = []

    def factory(*extra: str, transport: str = "zenoh") -> RunningService:
        svc = start_service(tmp_path, *extra, transport=transport)
        started.append(svc)
        return svc

    yield factory
    for svc in started:
        if svc.process.poll() is None:
            svc.process.kill()
            svc.process.wait(timeout=10)
