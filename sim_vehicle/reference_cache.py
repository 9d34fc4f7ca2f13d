"""A content-addressed on-disk cache of campaign references, one small JSON file per entry.

An entry is what a campaign record keeps of a draw's fuel-optimal reference (status, fuel,
node count, and the wall seconds its solve took), under the SHA-256 of everything the solve
depends on: the vehicle, the mission and the initial state (their exact float values), the
node counts and refinement tolerance, the linearisation count, the source of the solver module
(:mod:`service.guidance.fuel_optimal`) and of the campaign's refinement rule, and the versions
of cvxpy and Clarabel. Any change to one of these is a different key, so a stale entry is
never read; a record built from an entry is identical to one built from a fresh solve.

Entries are written atomically (a temporary file renamed into place), so concurrent campaigns
sharing a folder at worst solve the same draw twice. A file that does not parse is treated as
missing and rewritten. Delete the folder to clear the cache.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata
import json
import math
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from service.guidance import fuel_optimal
from sim_vehicle.scenario import InitialState, Mission, Vehicle

FORMAT = 1
"""Bumped when an entry's layout or meaning changes."""


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/pdg/references``, or ``~/.cache/pdg/references``."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "pdg" / "references"


@dataclass(frozen=True)
class CachedReference:
    """What a campaign record keeps of one reference solve."""

    status: str
    fuel_kg: float
    """NaN when unsolved."""
    nodes: int
    wall_s: float
    """Wall seconds the solve took when it was made (perhaps in an earlier run)."""

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["fuel_kg"] = None if not math.isfinite(self.fuel_kg) else self.fuel_kg
        return data

    @staticmethod
    def from_json(data: dict[str, Any]) -> CachedReference:
        fuel = data["fuel_kg"]
        return CachedReference(
            status=str(data["status"]),
            fuel_kg=math.nan if fuel is None else float(fuel),
            nodes=int(data["nodes"]),
            wall_s=float(data["wall_s"]),
        )


def _version(package: str) -> str:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "absent"


def _source_digest(*modules: Any) -> str:
    digest = hashlib.sha256()
    for module in modules:
        path = getattr(module, "__file__", None)
        digest.update(Path(path).read_bytes() if path else repr(module).encode())
    return digest.hexdigest()


def solver_fingerprint(*modules: Any) -> dict[str, str]:
    """The solver's identity: the source of ``fuel_optimal`` and of ``modules`` (the code that
    decides which solves to make), and the versions of cvxpy and Clarabel."""
    return {
        "source": _source_digest(fuel_optimal, *modules),
        "cvxpy": _version("cvxpy"),
        "clarabel": _version("clarabel"),
    }


def reference_key(
    vehicle: Vehicle,
    mission: Mission,
    initial: InitialState,
    settings: dict[str, Any],
    fingerprint: dict[str, str],
) -> str:
    """The entry's name: SHA-256 over the exact inputs of the solve (floats by ``repr``, which
    round-trips) and the solver's settings and fingerprint."""
    content = {
        "format": FORMAT,
        "vehicle": asdict(vehicle),
        "mission": asdict(mission),
        "initial": asdict(initial),
        "settings": settings,
        "solver": fingerprint,
    }
    text = json.dumps(content, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


class ReferenceCache:
    """The folder ``root``: entry ``k`` is ``root/k[:2]/k.json``."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.hits = 0
        self.misses = 0
        self.writes = 0

    def _path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.json"

    def get(self, key: str) -> CachedReference | None:
        try:
            entry = CachedReference.from_json(json.loads(self._path(key).read_text()))
        except (OSError, ValueError, KeyError, TypeError):
            self.misses += 1
            return None
        self.hits += 1
        return entry

    def put(self, key: str, entry: CachedReference) -> None:
        path = self._path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".", suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(entry.to_json(), f)
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
        self.writes += 1

    def counts(self) -> dict[str, Any]:
        return {"dir": str(self.root), "hits": self.hits, "misses": self.misses}
