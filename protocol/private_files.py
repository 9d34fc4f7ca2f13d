"""Files that hold secrets (signing keys, keystores): only their owner may read or write them."""

from __future__ import annotations

import os
import stat

from pdg_errors import ConfigError

_GROUP_OR_OTHERS = stat.S_IRWXG | stat.S_IRWXO


def require_private_file(path: str | os.PathLike[str], field: str) -> None:
    """Refuse ``path`` with a :class:`ConfigError` ``field`` naming it when it cannot be read or
    its group or others have any access to it (the fix, ``chmod 600 FILE``, is in the message)."""
    source = os.fspath(path)
    try:
        mode = os.stat(path).st_mode
    except OSError as err:
        raise ConfigError(field, f"cannot read: {err.strerror}", source) from None
    if mode & _GROUP_OR_OTHERS:
        raise ConfigError(
            field,
            f"mode {stat.S_IMODE(mode):04o} lets group or others read or change it; "
            f"run chmod 600 {source}",
            source,
        )
