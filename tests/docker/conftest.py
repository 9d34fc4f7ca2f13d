"""Shared helpers for the deployed-topology tests: the compose file, read without PyYAML, and
loopback copies of the zenoh JSON5 configurations in docker/zenoh/."""

from __future__ import annotations

import json
import re
import socket
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"
COMPOSE_FILE = DOCKER / "compose.yaml"
ZENOH_DIR = DOCKER / "zenoh"
SERVICES = ("router", "guidance", "vehicles")

# What the container-side configurations name, and what the loopback copies name instead.
ROUTER_LISTEN = "tcp/0.0.0.0:7447"
ROUTER_CONNECT = "tcp/router:7447"
USERS_FILE = "/etc/zenoh/users.txt"

_SERVICE = re.compile(r"^  ([A-Za-z0-9_.-]+):\s*$")
_COMMAND = re.compile(r"^    command:\s*(\[.*\])\s*$")
_VOLUMES = re.compile(r"^    volumes:\s*$")
_ITEM = re.compile(r"^      - (\S+)\s*$")


@dataclass(frozen=True)
class ComposeService:
    command: tuple[str, ...]
    volumes: tuple[str, ...]  # short syntax, "source:target[:mode]"

    def mounts(self) -> dict[str, str]:
        """Container path -> source (a path relative to docker/, or a named volume)."""
        pairs = (v.split(":") for v in self.volumes)
        return {parts[1]: parts[0] for parts in pairs}


def compose_services(text: str) -> dict[str, ComposeService]:
    """Each service's ``command`` and ``volumes`` from docker/compose.yaml.

    Not a YAML parser: it reads the layout compose.yaml keeps (two-space indents, each
    ``command`` a one-line flow list, which is JSON). test_compose.py checks that it agrees with
    docker-compose's own reading of the file.
    """
    services: dict[str, ComposeService] = {}
    in_services = False
    name: str | None = None
    command: tuple[str, ...] = ()
    volumes: list[str] = []
    in_volumes = False

    def finish() -> None:
        if name is not None:
            services[name] = ComposeService(command, tuple(volumes))

    for line in text.splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        if not line.startswith(" "):
            finish()
            name, in_services = None, line.rstrip() == "services:"
            continue
        if not in_services:
            continue
        if match := _SERVICE.match(line):
            finish()
            name, command, volumes, in_volumes = match.group(1), (), [], False
            continue
        if in_volumes and (item := _ITEM.match(line)):
            volumes.append(item.group(1))
            continue
        in_volumes = bool(_VOLUMES.match(line))
        if match := _COMMAND.match(line):
            command = tuple(json.loads(match.group(1)))
    finish()
    return services


def free_tcp_port() -> int:
    """A loopback TCP port that was free a moment ago (bind port 0, then release)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rewrite(source: Path, target: Path, replacements: dict[str, str]) -> Path:
    """Copy ``source`` to ``target``, replacing each key, which must occur exactly once."""
    text = source.read_text()
    for old, new in replacements.items():
        count = text.count(f'"{old}"')
        assert count == 1, f"{source.name}: expected one {old!r}, found {count}"
        text = text.replace(f'"{old}"', json.dumps(new))
    target.write_text(text)
    return target


@dataclass(frozen=True)
class LoopbackConfigs:
    """docker/zenoh/*.json5 with the router on ``127.0.0.1:port`` instead of ``router:7447``."""

    port: int
    router: Path
    guidance: Path
    vehicle: Path

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def by_source(self) -> dict[str, Path]:
        """Source file as compose names it (relative to docker/) -> its loopback copy."""
        return {
            "./zenoh/router.json5": self.router,
            "./zenoh/guidance.json5": self.guidance,
            "./zenoh/vehicle.json5": self.vehicle,
        }


@pytest.fixture
def loopback_configs(tmp_path: Path) -> LoopbackConfigs:
    port = free_tcp_port()
    folder = tmp_path / "zenoh"
    folder.mkdir()
    users = folder / "users.txt"
    users.write_text((ZENOH_DIR / "users.txt").read_text())
    endpoint = f"tcp/127.0.0.1:{port}"
    return LoopbackConfigs(
        port=port,
        router=rewrite(
            ZENOH_DIR / "router.json5",
            folder / "router.json5",
            {ROUTER_LISTEN: endpoint, USERS_FILE: str(users)},
        ),
        guidance=rewrite(
            ZENOH_DIR / "guidance.json5", folder / "guidance.json5", {ROUTER_CONNECT: endpoint}
        ),
        vehicle=rewrite(
            ZENOH_DIR / "vehicle.json5", folder / "vehicle.json5", {ROUTER_CONNECT: endpoint}
        ),
    )
