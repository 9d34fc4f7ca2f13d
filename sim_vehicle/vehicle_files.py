"""Where a vehicle's files go: ``OUT/<name>.tlog``, ``.json`` and ``.npz``, never outside OUT."""

from __future__ import annotations

from pathlib import Path

from pdg_errors import ConfigError
from protocol.keys import check_vehicle_name

VEHICLE_FILE_SUFFIXES = ("tlog", "json", "npz")


def check_name_prefix(prefix: str) -> None:
    """A :class:`ConfigError` ``--name`` unless ``prefix`` is one zenoh key chunk (letters,
    digits, '-' and '_'), so that every vehicle name made from it is one too."""
    try:
        check_vehicle_name(prefix)
    except ValueError:
        raise ConfigError(
            "--name", f"{prefix!r} may hold only letters, digits, '-' and '_'"
        ) from None


def check_vehicle_files(out_dir: Path, name: str) -> None:
    """A :class:`ConfigError` ``--out`` when a file vehicle ``name`` writes would resolve
    (through a '..' or a symbolic link) outside ``out_dir``, resolved."""
    root = out_dir.resolve()
    for suffix in VEHICLE_FILE_SUFFIXES:
        path = out_dir / f"{name}.{suffix}"
        resolved = path.resolve()
        if not resolved.is_relative_to(root):
            raise ConfigError("--out", f"{path} resolves to {resolved}, outside {root}")
