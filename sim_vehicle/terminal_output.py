"""What every command shows and writes: records as JSON to a file, or to stdout for ``-``;
progress as a tqdm bar on stderr.

When the JSON takes stdout, the human-readable tables go to stderr, so that
``pdg simulate --json - | jq`` sees JSON alone.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, TextIO

from tqdm import tqdm

STDOUT = "-"


def table_stream(json_target: str | None) -> TextIO:
    """Where tables are printed: stderr when the JSON takes stdout, else stdout."""
    return sys.stderr if json_target == STDOUT else sys.stdout


def write_json(data: Any, target: str | None) -> None:
    """Write ``data`` as indented JSON to ``target`` (a path, ``-`` for stdout, or None for
    nowhere), creating the file's folder."""
    if target is None:
        return
    text = json.dumps(data, indent=1) + "\n"
    if target == STDOUT:
        sys.stdout.write(text)
        return
    path = Path(target)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def progress_bar(out: TextIO | None, total: int, label: str, unit: str) -> tqdm[Any]:
    """A progress bar of ``total`` ``unit``s on ``out``; drawn nowhere when ``out`` is None."""
    return tqdm(total=total, desc=label, unit=f" {unit}", file=out, disable=out is None)
