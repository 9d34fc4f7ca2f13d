"""The image installs every package the project ships (docker/Dockerfile cannot run here)."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def shipped_packages() -> set[str]:
    """Top-level packages that pyproject.toml's setuptools ``include`` patterns select."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    patterns = config["tool"]["setuptools"]["packages"]["find"]["include"]
    names = {p.parent.name for p in ROOT.glob("*/__init__.py")}
    return {n for n in names if any(re.fullmatch(p.replace("*", ".*"), n) for p in patterns)}


@pytest.mark.timeout(10)
def test_the_image_copies_every_shipped_package() -> None:
    copied = set(re.findall(r"^COPY (\w+) \./\1$", (ROOT / "docker/Dockerfile").read_text(), re.M))
    shipped = shipped_packages()
    assert {"pdg", "lab", "service", "sim_vehicle", "protocol", "pdg_errors"} <= shipped
    assert copied == shipped


@pytest.mark.timeout(10)
def test_credentials_stay_out_of_the_build_context() -> None:
    """docker/credentials (``pdg credentials`` output, mounted by compose) never reaches a
    build: BuildKit leaves out what docker/Dockerfile.dockerignore names."""
    ignored = (ROOT / "docker/Dockerfile.dockerignore").read_text().splitlines()
    assert "docker/credentials" in ignored
