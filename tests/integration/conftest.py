"""Fixtures that start the real guidance service as a subprocess and always stop it."""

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


def start_service(tmp_path: Path, *extra: str, transport: str = "zenoh") -> RunningService:
    if transport == "udp":
        port = free_port(socket.SOCK_DGRAM)
        link = ["--transport", "udp", "--udp-service", f"127.0.0.1:{port}"]
    else:
        port = free_port()
        link = ["--port", str(port)]
    log_path = tmp_path / "service.log"
    log = log_path.open("w")
    process = subprocess.Popen(
        [sys.executable, "-m", "pdg.cli", "service", *link, *extra],
        stdout=log,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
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
