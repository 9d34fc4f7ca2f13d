"""Regenerate the Python module for the pdg MAVLink dialect with pymavlink's ``mavgen``.

``pdg.xml`` includes ``common.xml``. mavgen resolves includes next to the including file, so
:func:`regenerate` stages ``pdg.xml`` in a scratch folder together with the include tree taken
from the installed pymavlink (``common.xml`` -> ``standard.xml`` -> ``minimal.xml``), and runs
mavgen there (MAVLink 2.0 wire protocol, Python). mavgen runs as a subprocess so that its
prints and ``exit()`` calls stay out of the caller's process.

The checked-in ``generated/pdg.py`` is the output for the pinned pymavlink; a test regenerates
it and compares bytes. After upgrading pymavlink, run ``python -m protocol.dialect.regenerate``.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import pymavlink

DIALECT_DIR = Path(__file__).resolve().parent
DIALECT_XML = DIALECT_DIR / "pdg.xml"
GENERATED_DIR = DIALECT_DIR / "generated"
MODULE_NAME = "pdg.py"
PYMAVLINK_XML_DIR = Path(pymavlink.__file__).resolve().parent / "dialects" / "v20"


def _includes(xml_file: Path) -> list[str]:
    root = ET.parse(xml_file).getroot()
    return [(node.text or "").strip() for node in root.findall("include")]


def _stage(dialect_xml: Path, staging: Path) -> Path:
    """Copy ``dialect_xml`` and, recursively, the pymavlink copies of what it includes."""
    staged = staging / dialect_xml.name
    shutil.copyfile(dialect_xml, staged)
    pending = [staged]
    while pending:
        for name in _includes(pending.pop()):
            target = staging / name
            if target.exists():
                continue
            source = PYMAVLINK_XML_DIR / name
            if not source.is_file():
                raise FileNotFoundError(f"include {name!r} not found in {PYMAVLINK_XML_DIR}")
            shutil.copyfile(source, target)
            pending.append(target)
    return staged


def regenerate(output_dir: str | Path, dialect_xml: str | Path = DIALECT_XML) -> Path:
    """Run mavgen for ``dialect_xml`` into ``output_dir``; returns the generated module's path.

    Raises :class:`subprocess.CalledProcessError` (with mavgen's output) when mavgen fails.
    """
    out = Path(output_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    target = out / MODULE_NAME
    with tempfile.TemporaryDirectory(prefix="pdg-mavgen-") as scratch:
        staged = _stage(Path(dialect_xml).resolve(), Path(scratch))
        subprocess.run(
            [
                sys.executable,
                "-m",
                "pymavlink.tools.mavgen",
                "--lang=Python",
                "--wire-protocol=2.0",
                f"--output={target}",
                str(staged),
            ],
            cwd=scratch,
            check=True,
            capture_output=True,
            text=True,
            timeout=120,
        )
    return target


def main() -> None:
    print(regenerate(GENERATED_DIR))


if __name__ == "__main__":
    main()
