"""The layering, as import-linter contracts in pyproject.toml: imports only point down, the
pure cores do no I/O, and the lab reaches zenoh only through the protocol's transports."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pdg", "lab", "sim_vehicle", "service", "protocol", "pdg_errors")
LINT_IMPORTS = str(Path(sys.executable).with_name("lint-imports"))


def lint_imports(tree: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [LINT_IMPORTS, "--no-cache"],
        cwd=tree,
        capture_output=True,
        text=True,
        timeout=110,
        env={**os.environ, "PYTHONPATH": str(tree)},
    )


@pytest.fixture
def tree_copy(tmp_path: Path) -> Path:
    """The packages and pyproject.toml, copied, so that a test may break them."""
    for name in PACKAGES:
        shutil.copytree(ROOT / name, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path)
    return tmp_path


@pytest.mark.timeout(120)
def test_the_contracts_hold() -> None:
    done = lint_imports(ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "4 kept, 0 broken" in done.stdout


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("module", "line", "expected"),
    [
        ("protocol/codec.py", "import service.server", "protocol is not allowed to import service"),
        ("service/session.py", "import sim_vehicle.lander", "service is not allowed to import"),
        ("pdg_errors/__init__.py", "import protocol.codec", "pdg_errors is not allowed to import"),
        (
            "sim_vehicle/dynamics.py",
            "import time",
            "sim_vehicle.dynamics is not allowed to import time",
        ),
        ("service/guidance/zemzev.py", "import logging", "is not allowed to import logging"),
        ("sim_vehicle/scenario.py", "import protocol.link", "is not allowed to import protocol"),
        ("lab/compare.py", "import zenoh", "lab.compare -> zenoh"),
        ("lab/raw_baselines.py", "import protocol.codec", "lab.raw_baselines -> protocol"),
    ],
    ids=[
        "upward",
        "service-to-vehicle",
        "errors-upward",
        "clock",
        "logging",
        "core-to-edge",
        "zenoh",
        "baseline-on-our-code",
    ],
)
def test_a_forbidden_import_breaks_a_contract(
    tree_copy: Path, module: str, line: str, expected: str
) -> None:
    path = tree_copy / module
    path.write_text(path.read_text() + f"\n{line}  # noqa\n")
    done = lint_imports(tree_copy)
    assert done.returncode != 0
    assert expected in done.stdout, done.stdout
