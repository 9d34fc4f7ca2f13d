"""A ``pdg service`` subprocess, as ``pdg demo``, ``pdg faults``, ``pdg lab capacity`` and
``pdg lab bench`` run it: its own TOML, log and ``--stats`` JSON, stopped with SIGTERM; and the
helper processes (echoes) the benchmarks run beside it."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

from protocol.closing import Closing
from service.guidance import DEFAULT_LAW

UP_LINE = "guidance service up"
"""What the service logs once its loop runs (``service.server``)."""


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A loopback port nobody uses now: TCP (a service's embedded zenoh listener) or, with
    ``socket.SOCK_DGRAM``, UDP."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServiceProcess(Closing):
    """``pdg service`` serving ``law`` over zenoh (the embedded loopback listener on ``port``)
    or UDP (127.0.0.1:``port``), started on construction.

    Signed with one key per vehicle from ``keystore`` (``pdg credentials``' ``guidance/``),
    else with ``key_file``, or with the environment's key when that is ``None``; unsigned
    (``--insecure-no-signing``) when ``signed`` is False. ``<name>.toml``, ``<name>.log`` and
    ``<name>.json`` (stats) are written in ``workdir``; ``config_path`` replaces the TOML (and
    ``law``). ``env`` is the process's environment (default: this one's). As a context manager
    it is stopped on leaving (``close``); :meth:`stop` sends SIGTERM and kills it if it
    outlives the timeout, :meth:`kill` ends it at once (a crash).
    """

    def __init__(
        self,
        workdir: Path,
        port: int,
        *,
        law: str = DEFAULT_LAW,
        key_file: Path | None = None,
        keystore: Path | None = None,
        signed: bool = True,
        transport: Literal["zenoh", "udp"] = "zenoh",
        name: str = "service",
        config_path: Path | None = None,
        env: dict[str, str] | None = None,
    ) -> None:
        self.port = port
        self.log_path = workdir / f"{name}.log"
        self.stats_path = workdir / f"{name}.json"
        toml = config_path or workdir / f"{name}.toml"
        if config_path is None:
            toml.write_text(f'[service]\ndefault_law = "{law}"\n')
        cmd = [sys.executable, "-m", "pdg.cli", "service", "--config", str(toml)]
        if transport == "udp":
            cmd += ["--transport", "udp", "--udp-service", f"127.0.0.1:{port}"]
        else:
            cmd += ["--port", str(port)]
        if not signed:
            cmd += ["--insecure-no-signing"]
        elif keystore is not None:
            cmd += ["--keystore", str(keystore)]
        elif key_file is not None:
            cmd += ["--key-file", str(key_file)]
        cmd += ["--stats", str(self.stats_path)]
        with self.log_path.open("w") as log:
            self.process = subprocess.Popen(
                cmd,
                stdout=log,
                stderr=subprocess.STDOUT,
                env={**(os.environ if env is None else env), "PYTHONUNBUFFERED": "1"},
            )

    def close(self) -> None:
        self.stop()

    def wait_up(self, timeout_s: float = 30.0, poll_s: float = 0.05) -> None:
        """Return once the service's loop runs (its log read every ``poll_s``); raise with
        its log if it died or never did."""
        wait_for_line(self.process, self.log_path, UP_LINE, timeout_s, "service", poll_s)

    def kill(self) -> None:
        """SIGKILL now, as a crash: the stats file keeps what it held up to a second before."""
        self.process.kill()
        self.process.wait()

    def stop(self, timeout_s: float = 10.0) -> tuple[int, float]:
        """SIGTERM; (exit status, seconds to exit). Killed if it outlives ``timeout_s``."""
        if self.process.poll() is not None:
            return self.process.returncode, 0.0
        start = time.monotonic()
        self.process.send_signal(signal.SIGTERM)
        try:
            rc = self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            rc = self.process.wait()
        return rc, time.monotonic() - start

    def stats(self) -> dict[str, Any]:
        """The ``--stats`` JSON as it last wrote it: every second while it runs, and on exit
        (empty if it wrote none)."""
        return json.loads(self.stats_path.read_text()) if self.stats_path.exists() else {}


def wait_for_line(
    process: subprocess.Popen[bytes],
    log_path: Path,
    line: str,
    timeout_s: float,
    what: str,
    poll_s: float = 0.05,
) -> None:
    """Return once ``line`` is in ``process``'s log (read every ``poll_s``); raise with the
    log if it died first or never wrote it (``what``: the process's name in the message)."""
    deadline = time.monotonic() + timeout_s
    while line not in log_path.read_text():
        if process.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"{what} did not start:\n" + log_path.read_text())
        time.sleep(poll_s)


@contextlib.contextmanager
def helper_process(command: list[str], log_path: Path) -> Iterator[subprocess.Popen[bytes]]:
    """Run ``command`` (output to ``log_path``) for the block; SIGTERM, then kill, after it."""
    with log_path.open("wb") as log:
        process = subprocess.Popen(
            command,
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        try:
            yield process
        finally:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
