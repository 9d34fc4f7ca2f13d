"""Run the ``pdg`` command as a user would: a subprocess, output captured."""

from __future__ import annotations

import subprocess
import sys


def pdg(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "pdg.cli", *args], capture_output=True, text=True, timeout=timeout
    )
