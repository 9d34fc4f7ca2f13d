"""zenoh key expressions: each vehicle's two streams, one payload of whole MAVLink frames per
sample (docs/sitl.md, Wire contract)."""

from __future__ import annotations

import re

ROOT = "pdg"
_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")


def check_vehicle_name(name: str) -> str:
    """Vehicle names become one key chunk: letters, digits, '-' and '_' only."""
    if not _NAME.match(name):
        raise ValueError(f"vehicle name {name!r} must match {_NAME.pattern}")
    return name


def vehicle_out(name: str) -> str:
    """Frames from the vehicle: ``pdg/<vehicle>/mavlink/out``."""
    return f"{ROOT}/{check_vehicle_name(name)}/mavlink/out"


def vehicle_in(name: str) -> str:
    """Frames to the vehicle: ``pdg/<vehicle>/mavlink/in``."""
    return f"{ROOT}/{check_vehicle_name(name)}/mavlink/in"


ALL_VEHICLES_OUT = f"{ROOT}/*/mavlink/out"
ALL_VEHICLES_IN = f"{ROOT}/*/mavlink/in"


def vehicle_of(key: str) -> str:
    """The vehicle name in a ``pdg/<vehicle>/mavlink/...`` key."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != ROOT or parts[2] != "mavlink":
        raise ValueError(f"not a pdg mavlink key: {key!r}")
    return parts[1]
