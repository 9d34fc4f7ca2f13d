"""A fleet's credentials, one identity per vehicle: the files ``pdg credentials`` writes and the
service and vehicles read.

Layout of a credentials folder (every file mode 0600, every folder 0700), one sub-folder per
party, so that each party is given only its own:

- ``guidance/keystore.toml``: every vehicle's name, system id and signing key
  (:mod:`protocol.keystore`); ``guidance/zenoh.toml``: the guidance's zenoh login;
  ``guidance/users.txt``: every vehicle's zenoh login, which the service checks when it listens
  itself (peer mode);
- ``vehicles/<name>.toml``: that vehicle's name, system id, key and zenoh login;
- ``router/router.json5`` and ``router/users.txt``: a zenohd configuration whose access control
  lets each vehicle put only on its own ``out`` key and hear only its own ``in`` key.
"""

from __future__ import annotations

import json
import os
import secrets
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pdg_errors import ConfigError
from protocol.access_control import GUIDANCE_USER, fleet_access_control
from protocol.keystore import (
    MAX_SYSTEM_ID,
    MIN_SYSTEM_ID,
    Keystore,
    VehicleKey,
    keystore_text,
    load_keystore,
    load_vehicle_key,
    vehicle_key_text,
)
from protocol.private_files import require_private_file

KEYSTORE_FILE = "keystore.toml"
LOGIN_FILE = "zenoh.toml"
USERS_FILE = "users.txt"


@dataclass(frozen=True)
class ZenohLogin:
    """What a session presents to the listener or router it connects to."""

    user: str
    password: str = field(repr=False)

    @property
    def dictionary_line(self) -> str:
        return f"{self.user}:{self.password}"


@dataclass(frozen=True)
class VehicleCredentials:
    """One vehicle's own identity: its key entry and its zenoh login."""

    key: VehicleKey
    login: ZenohLogin


@dataclass(frozen=True)
class GuidanceCredentials:
    """The service's: every vehicle's key, its own login, and the vehicles' logins."""

    keystore: Keystore
    login: ZenohLogin
    vehicle_logins: tuple[str, ...] | None = field(repr=False)
    """``user:password`` lines of every vehicle, for a service that listens itself; None
    without ``users.txt`` (a service behind a router, which checks the logins itself)."""


def _login_text(login: ZenohLogin) -> str:
    return f'[zenoh]\nuser = "{login.user}"\npassword = "{login.password}"\n'


def _login_of(table: dict[str, Any], path: Path) -> ZenohLogin:
    zenoh = table.get("zenoh")
    if not isinstance(zenoh, dict):
        raise ConfigError("zenoh", "a [zenoh] table with user and password is required", str(path))
    user, password = zenoh.get("user"), zenoh.get("password")
    for name, value in (("user", user), ("password", password)):
        if not isinstance(value, str) or not value or ":" in value:
            raise ConfigError(f"zenoh.{name}", "a non-empty string without ':'", str(path))
    return ZenohLogin(str(user), str(password))


def _read_login(path: Path) -> ZenohLogin:
    require_private_file(path, "credentials")
    try:
        with path.open("rb") as f:
            return _login_of(tomllib.load(f), path)
    except OSError as err:
        raise ConfigError("credentials", f"cannot read: {err.strerror}", str(path)) from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError("credentials", f"not TOML: {err}", str(path)) from None


def load_vehicle_credentials(folder: Path, name: str) -> VehicleCredentials:
    """Vehicle ``name``'s credentials, ``folder/<name>.toml``; the file must be that vehicle's."""
    path = folder / f"{name}.toml"
    try:
        found = path.is_file()
    except OSError as err:  # a folder this user may not enter
        raise ConfigError("--credentials", f"cannot read: {err.strerror}", str(path)) from None
    if not found:
        raise ConfigError("--credentials", f"no credentials for vehicle {name}", str(path))
    key = load_vehicle_key(path)
    if key.name != name:
        raise ConfigError("name", f"is {key.name}, expected {name}", str(path))
    return VehicleCredentials(key, _read_login(path))


def load_guidance_credentials(folder: Path) -> GuidanceCredentials:
    """The service's credentials folder (``guidance/`` of :func:`write_fleet_credentials`)."""
    if not folder.is_dir():
        raise ConfigError("--keystore", "not a folder", str(folder))
    keystore = load_keystore(folder / KEYSTORE_FILE)
    login = _read_login(folder / LOGIN_FILE)
    users = folder / USERS_FILE
    if not users.exists():
        return GuidanceCredentials(keystore, login, None)
    require_private_file(users, "credentials")
    try:
        lines = tuple(line.strip() for line in users.read_text().splitlines() if line.strip())
    except OSError as err:
        raise ConfigError("credentials", f"cannot read: {err.strerror}", str(users)) from None
    known = {line.split(":", 1)[0] for line in lines}
    missing = sorted(set(keystore) - known)
    if missing:
        raise ConfigError("users", f"no zenoh login for {', '.join(missing)}", str(users))
    return GuidanceCredentials(keystore, login, lines)


def _password() -> str:
    return secrets.token_urlsafe(24)


def allocate(names: Sequence[str], first_system_id: int = MIN_SYSTEM_ID) -> Keystore:
    """A fresh key for each of ``names``, and system ids numbered on from ``first_system_id``:
    unique, or a :class:`ConfigError` when there are more vehicles than MAVLink ids."""
    last = first_system_id + len(names) - 1
    if first_system_id < MIN_SYSTEM_ID or last > MAX_SYSTEM_ID:
        raise ConfigError(
            "vehicles",
            f"{len(names)} vehicles from system id {first_system_id} need ids up to {last}; "
            f"MAVLink gives vehicles {MIN_SYSTEM_ID}..{MAX_SYSTEM_ID}",
        )
    try:
        return Keystore(
            VehicleKey(name, first_system_id + k, secrets.token_bytes(32))
            for k, name in enumerate(names)
        )
    except ValueError as err:
        raise ConfigError("vehicles", str(err)) from None


def router_config(vehicles: Sequence[str], listen: str, users_path: str) -> dict[str, Any]:
    """A zenohd configuration: listens on ``listen``, no scouting, user/password from
    ``users_path`` (the path the router will see), the fleet's access control."""
    return {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"dictionary_file": users_path}}},
        "access_control": fleet_access_control(vehicles),
    }


def write_fleet_credentials(
    out: Path,
    names: Sequence[str],
    *,
    first_system_id: int = MIN_SYSTEM_ID,
    router_listen: str = "tcp/0.0.0.0:7447",
    router_users_path: str = "/etc/zenoh/users.txt",
) -> Keystore:
    """Write the credentials folder ``out`` (which must not exist yet) for ``names``."""
    keystore = allocate(names, first_system_id)
    try:
        out.mkdir(mode=0o700, parents=True)
    except FileExistsError:
        raise ConfigError("--out", "exists; refusing to overwrite credentials", str(out)) from None
    except OSError as err:
        raise ConfigError("--out", f"cannot create: {err.strerror}", str(out)) from None
    guidance = ZenohLogin(GUIDANCE_USER, _password())
    logins = {name: ZenohLogin(name, _password()) for name in keystore}
    vehicle_lines = "".join(login.dictionary_line + "\n" for login in logins.values())
    _write(out / "guidance" / KEYSTORE_FILE, keystore_text(keystore))
    _write(out / "guidance" / LOGIN_FILE, _login_text(guidance))
    _write(out / "guidance" / USERS_FILE, vehicle_lines)
    for name, entry in keystore.items():
        _write(
            out / "vehicles" / f"{name}.toml", vehicle_key_text(entry) + _login_text(logins[name])
        )
    _write(out / "router" / USERS_FILE, guidance.dictionary_line + "\n" + vehicle_lines)
    router = router_config(list(keystore), router_listen, router_users_path)
    _write(out / "router" / "router.json5", json.dumps(router, indent=1) + "\n")
    return keystore


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(mode=0o700, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
