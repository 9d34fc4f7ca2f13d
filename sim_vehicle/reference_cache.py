"""A content-addressed on-disk cache of campaign references, one small JSON file per entry.

An entry is what a campaign record keeps of a draw's certified fuel-optimal reference (its
certified and solver statuses, fuel, node count, slack, open-loop miss, speed and cone margin,
and the wall seconds its solve took), under the SHA-256 of everything the solve and its
certification depend on: the vehicle, the mission and the initial state (their exact float
values), the node counts, refinement and lossless tolerances, the linearisation count, the
source of the solver module (:mod:`service.guidance.fuel_optimal`) and of the modules that
refine, fly and certify it, and the versions of cvxpy and Clarabel. Any change to one of these
is a different key, so a stale entry is never read; a record built from an entry is identical
to one built from a fresh solve.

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

FORMAT = 2
"""Bumped when an entry's layout or meaning changes (2: certified status, slack, open loop)."""


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/pdg/references``, or ``~/.cache/pdg/references``."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "pdg" / "references"


_FLOATS = (
    "fuel_kg",
    "slack_max_m_s2",
    "open_loop_miss_m",
    "open_loop_speed_m_s",
    "open_loop_min_cone_margin_m",
)
"""The entry's float fields: NaN (unsolved) is stored as null."""


@dataclass(frozen=True)
class CachedReference:
    """What a campaign record keeps of one certified reference solve (NaN when unsolved)."""

    status: str
    """Certified status (:mod:`sim_vehicle.certification`): the solver's when certified,
    ``not_lossless`` or ``not_landed`` when not, the solver's when unsolved."""
    fuel_kg: float
    """The solver's fuel; used only when certified."""
    nodes: int
    wall_s: float
    """Wall seconds the solve took when it was made (perhaps in an earlier run)."""
    solver_status: str
    slack_max_m_s2: float
    open_loop_miss_m: float
    open_loop_speed_m_s: float
    open_loop_min_cone_margin_m: float

    @property
    def certified(self) -> bool:
        return self.status in fuel_optimal.SOLVED

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        for name in _FLOATS:
            data[name] = None if not math.isfinite(data[name]) else data[name]
        return data

    @staticmethod
    def from_json(data: dict[str, Any]) -> CachedReference:
        floats = {name: math.nan if data[name] is None else float(data[name]) for name in _FLOATS}
        return CachedReference(
            status=str(data["status"]),
            nodes=int(data["nodes"]),
            wall_s=float(data["wall_s"]),
            solver_status=str(data["solver_status"]),
            **floats,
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
