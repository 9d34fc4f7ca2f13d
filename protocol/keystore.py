"""One identity per vehicle: its name, its MAVLink system id and its own signing key.

The guidance service holds a :class:`Keystore` of every vehicle it may guide; each vehicle holds
only its own :class:`VehicleKey`. A frame heard from vehicle ``name`` is checked with that
vehicle's key, and must come from that vehicle's system id; a frame to it is signed with its
key, so no vehicle can read as genuine what is meant for another, or speak for another.

Which entry a frame belongs to: over a transport that names its peers (zenoh, where the name is
the key expression's, authenticated by the router's or the service's access control), the entry
of that name; over one that only knows addresses (UDP), the entry of the frame's system id.
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pdg_errors import ConfigError
from protocol.keys import check_vehicle_name
from protocol.private_files import require_private_file
from protocol.signing import KEY_BYTES

MIN_SYSTEM_ID = 1
MAX_SYSTEM_ID = 249
"""Vehicle system ids: MAVLink's 1..255 less the guidance service's 250 and the ids ground
stations take (255 and the 251..254 just below it, by convention)."""


@dataclass(frozen=True)
class VehicleKey:
    """One vehicle's identity on the MAVLink link."""

    name: str
    system_id: int
    key: bytes = field(repr=False)

    def __post_init__(self) -> None:
        check_vehicle_name(self.name)
        if not MIN_SYSTEM_ID <= self.system_id <= MAX_SYSTEM_ID:
            raise ValueError(
                f"system id {self.system_id} of {self.name} not in {MIN_SYSTEM_ID}..{MAX_SYSTEM_ID}"
            )
        if len(self.key) != KEY_BYTES:
            raise ValueError(f"key of {self.name} must be {KEY_BYTES} bytes")


class Keystore(Mapping[str, VehicleKey]):
    """Every vehicle's :class:`VehicleKey`, by name; names and system ids are each unique."""

    def __init__(self, entries: Iterable[VehicleKey]) -> None:
        self._by_name: dict[str, VehicleKey] = {}
        self._by_system: dict[int, VehicleKey] = {}
        for entry in entries:
            if entry.name in self._by_name:
                raise ValueError(f"vehicle {entry.name} appears twice")
            other = self._by_system.get(entry.system_id)
            if other is not None:
                raise ValueError(
                    f"system id {entry.system_id} given to both {other.name} and {entry.name}"
                )
            self._by_name[entry.name] = self._by_system[entry.system_id] = entry

    def __getitem__(self, name: str) -> VehicleKey:
        return self._by_name[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._by_name)

    def __len__(self) -> int:
        return len(self._by_name)

    def entry_for(self, peer: str | None, system_id: int) -> VehicleKey | None:
        """The entry of the vehicle named ``peer``; with no name (a transport of addresses),
        the entry of ``system_id``. None when the store has none."""
        if peer is not None:
            return self._by_name.get(peer)
        return self._by_system.get(system_id)


def keystore_text(keystore: Keystore) -> str:
    """``keystore`` as the TOML that :func:`load_keystore` reads."""
    lines = ["# pdg keystore: every vehicle's MAVLink 2 signing key. Keep it mode 0600.", ""]
    for entry in keystore.values():
        lines += [
            f'[vehicles."{entry.name}"]',
            f"system_id = {entry.system_id}",
            f'key = "{entry.key.hex()}"',
            "",
        ]
    return "\n".join(lines)


def vehicle_key_text(entry: VehicleKey) -> str:
    """One vehicle's own entry as TOML (what :func:`load_vehicle_key` reads)."""
    return (
        f"# pdg vehicle identity of {entry.name}. Keep it mode 0600.\n"
        f'name = "{entry.name}"\nsystem_id = {entry.system_id}\nkey = "{entry.key.hex()}"\n'
    )


def load_keystore(path: Path) -> Keystore:
    """The keystore in ``path``; a bad file is a :class:`ConfigError` naming the field."""
    table = _read_toml(path)
    vehicles = table.get("vehicles")
    if not isinstance(vehicles, dict) or not vehicles:
        raise ConfigError("vehicles", "a table of at least one vehicle is required", str(path))
    entries = [_entry(f"vehicles.{name}", name, value, path) for name, value in vehicles.items()]
    try:
        return Keystore(entries)
    except ValueError as err:
        raise ConfigError("vehicles", str(err), str(path)) from None


def load_vehicle_key(path: Path) -> VehicleKey:
    """One vehicle's identity file, as :func:`vehicle_key_text` writes it."""
    table = _read_toml(path)
    name = table.get("name")
    if not isinstance(name, str):
        raise ConfigError("name", "a vehicle name (string) is required", str(path))
    return _entry("", name, table, path)


def _read_toml(path: Path) -> dict[str, Any]:
    require_private_file(path, "keystore")
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except OSError as err:
        raise ConfigError("keystore", f"cannot read: {err.strerror}", str(path)) from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError("keystore", f"not TOML: {err}", str(path)) from None


def _entry(prefix: str, name: str, table: Any, path: Path) -> VehicleKey:
    """One vehicle's fields, each checked with its own field name in the error."""
    where, source = (f"{prefix}." if prefix else ""), str(path)
    if not isinstance(table, dict):
        raise ConfigError(prefix or "vehicle", "must be a table", source)
    try:
        check_vehicle_name(name)
    except ValueError as err:
        raise ConfigError(prefix or "name", str(err), source) from None
    system_id, key_hex = table.get("system_id"), table.get("key")
    if not isinstance(system_id, int) or isinstance(system_id, bool):
        raise ConfigError(f"{where}system_id", "an integer is required", source)
    if not MIN_SYSTEM_ID <= system_id <= MAX_SYSTEM_ID:
        raise ConfigError(
            f"{where}system_id", f"must be in {MIN_SYSTEM_ID}..{MAX_SYSTEM_ID}", source
        )
    if not isinstance(key_hex, str):
        raise ConfigError(f"{where}key", "a hex string is required", source)
    try:
        key = bytes.fromhex(key_hex)
    except ValueError:
        raise ConfigError(f"{where}key", "not hex", source) from None
    if len(key) != KEY_BYTES:
        raise ConfigError(f"{where}key", f"must be {KEY_BYTES} bytes, got {len(key)}", source)
    return VehicleKey(name, system_id, key)
