"""Run the ``pdg`` command as a user would: a subprocess, output captured."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any


def pdg(
    *args: str, timeout: float = 60, env: Mapping[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """``pdg ARGS``; ``env`` replaces the environment (default: inherited, with its key)."""
    return subprocess.run(
        [sys.executable, "-m", "pdg.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=None if env is None else dict(env),
    )


def pdg_in_group(*args: str, timeout: float) -> subprocess.CompletedProcess[str]:
    """``pdg ARGS`` in its own process group, so a timeout also ends the service and other
    processes it started."""
    process = subprocess.Popen(
        [sys.executable, "-m", "pdg.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        out, err = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.communicate()
        raise
    return subprocess.CompletedProcess(process.args, process.returncode, out, err)


def stop_group(process: subprocess.Popen[Any]) -> None:
    """End a process started with ``start_new_session=True``, and its group: SIGTERM, then
    SIGKILL after 10 s."""
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGTERM)
    try:
        process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=10)


def start_logged(
    argv: list[str], log: Path, stack: contextlib.ExitStack, env: Mapping[str, str] | None = None
) -> subprocess.Popen[bytes]:
    """``argv`` in its own process group, its output in ``log``; ``stack`` ends the group
    (:func:`stop_group`) and closes the log. ``env`` replaces the environment (default:
    inherited), unbuffered."""
    out = log.open("w")
    stack.callback(out.close)
    process = subprocess.Popen(
        argv,
        stdout=out,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        env={**(os.environ if env is None else env), "PYTHONUNBUFFERED": "1"},
    )
    stack.callback(stop_group, process)
    return process
