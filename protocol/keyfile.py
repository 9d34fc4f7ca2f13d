"""``pdg keygen``: a fresh MAVLink 2 signing key in a file only its owner can read."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from pdg_errors import ConfigError
from protocol.signing import configured_key, generate_key


def write_key(path: Path) -> None:
    """Create ``path`` (mode 0600) holding a fresh key; an existing file is a ConfigError."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise ConfigError("file", "exists; refusing to overwrite a key", str(path)) from None
    except OSError as err:
        raise ConfigError("file", f"cannot create: {err.strerror}", str(path)) from None
    with os.fdopen(fd, "w") as f:
        f.write(generate_key() + "\n")


def run_key_file(out: Path) -> Path | None:
    """No $PDG_MAVLINK_KEY: a fresh signing key for this run, written to ``out/mavlink.key``
    (mode 0600); with it set, ``None`` (every process reads the environment)."""
    if configured_key() is not None:
        return None
    key_file = out / "mavlink.key"
    key_file.unlink(missing_ok=True)
    write_key(key_file)
    return key_file


def run(path: Path) -> int:
    write_key(path)
    print(
        f"wrote a signing key to {path}; use --key-file {path} or PDG_MAVLINK_KEY", file=sys.stderr
    )
    return 0
