"""Shared helpers for the deployed-topology tests: the compose file, read without PyYAML, and a
loopback deployment: a credentials folder from ``pdg credentials``, its router configuration
and the client configurations of docker/zenoh/, all on a loopback port."""

from __future__ import annotations

import json
import re
import socket
from dataclasses import dataclass
from pathlib import Path

import pytest

from protocol.credentials import ZenohLogin, load_vehicle_credentials
from tests.pdg_command import pdg

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"
COMPOSE_FILE = DOCKER / "compose.yaml"
ZENOH_DIR = DOCKER / "zenoh"
SERVICES = ("router", "guidance", "vehicles")
CREDENTIALS_SOURCE = "./credentials/"
"""Where compose.yaml takes the output of ``pdg credentials`` from (relative to docker/)."""
FLEET_CASE = "2"
"""The case whose vehicles compose flies and ``pdg credentials --case`` names."""

# What the container-side configurations name, and what the loopback copies name instead.
ROUTER_CONNECT = "tcp/router:7447"
USERS_FILE = "/etc/zenoh/users.txt"

_TOP_LEVEL_KEY = re.compile(r"^  ([A-Za-z0-9_.-]+):\s*$")
_COMMAND = re.compile(r"^    command:\s*(\[.*\])\s*$")
_LIST = re.compile(r"^    (volumes|secrets):\s*$")
_ITEM = re.compile(r"^      - (.+?)\s*$")
_SECRET_FILE = re.compile(r"^    file:\s*(\S+)\s*$")


@dataclass(frozen=True)
class ComposeService:
    command: tuple[str, ...]
    volumes: tuple[str, ...]  # short syntax, "source:target[:mode]"
    secrets: tuple[tuple[str, str], ...]  # (container path, the secret's file)

    def mounts(self) -> dict[str, str]:
        """Container path -> source (a path relative to docker/, or a named volume)."""
        pairs = (v.split(":") for v in self.volumes)
        return {parts[1]: parts[0] for parts in pairs} | dict(self.secrets)


def compose_secrets(text: str) -> dict[str, str]:
    """Each top-level secret's ``file``, in compose.yaml's layout (also docker-compose's)."""
    secrets: dict[str, str] = {}
    in_secrets, name = False, None
    for line in text.splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        if not line.startswith(" "):
            in_secrets, name = line.rstrip() == "secrets:", None
        elif in_secrets and (match := _TOP_LEVEL_KEY.match(line)):
            name = match.group(1)
        elif in_secrets and name is not None and (match := _SECRET_FILE.match(line)):
            secrets[name] = match.group(1)
    return secrets


def compose_services(text: str) -> dict[str, ComposeService]:
    """Each service's ``command``, ``volumes`` and ``secrets`` from docker/compose.yaml.

    Not a YAML parser: it reads the layout compose.yaml keeps (two-space indents, each
    ``command`` a one-line flow list and each service's secret a one-line object, both JSON).
    test_compose.py checks that it agrees with docker-compose's own reading of the file.
    """
    secret_files = compose_secrets(text)
    services: dict[str, ComposeService] = {}
    in_services = False
    name: str | None = None
    command: tuple[str, ...] = ()
    items: dict[str, list[str]] = {"volumes": [], "secrets": []}
    in_list: str | None = None

    def finish() -> None:
        if name is not None:
            used = (json.loads(item) for item in items["secrets"])
            secrets = tuple((s["target"], secret_files[s["source"]]) for s in used)
            services[name] = ComposeService(command, tuple(items["volumes"]), secrets)

    for line in text.splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        if not line.startswith(" "):
            finish()
            name, in_services = None, line.rstrip() == "services:"
            continue
        if not in_services:
            continue
        if match := _TOP_LEVEL_KEY.match(line):
            finish()
            name, command, in_list = match.group(1), (), None
            items = {"volumes": [], "secrets": []}
            continue
        if in_list is not None and (item := _ITEM.match(line)):
            items[in_list].append(item.group(1))
            continue
        in_list = match.group(1) if (match := _LIST.match(line)) else None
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
class LoopbackDeployment:
    """docker/ on this machine: a credentials folder made as docker/README.md says (``pdg
    credentials --case 2``) but with its router on ``127.0.0.1:port``; a copy of its router
    configuration naming its ``users.txt`` here instead of ``/etc/zenoh/users.txt``; and copies
    of docker/zenoh/*.json5 that connect to ``127.0.0.1:port`` instead of ``router:7447``."""

    port: int
    credentials: Path
    router: Path
    guidance: Path
    vehicle: Path

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def by_source(self) -> dict[str, Path]:
        """Source as compose names it (relative to docker/) -> what stands for it here."""
        credentials = self.credentials
        return {
            CREDENTIALS_SOURCE + "router/router.json5": self.router,
            CREDENTIALS_SOURCE + "router/users.txt": credentials / "router" / "users.txt",
            CREDENTIALS_SOURCE + "guidance": credentials / "guidance",
            CREDENTIALS_SOURCE + "vehicles": credentials / "vehicles",
            "./zenoh/guidance.json5": self.guidance,
            "./zenoh/vehicle.json5": self.vehicle,
        }

    def vehicle_login(self, name: str) -> ZenohLogin:
        return load_vehicle_credentials(self.credentials / "vehicles", name).login


def loopback_deployment(folder: Path) -> LoopbackDeployment:
    """Run ``pdg credentials`` into ``folder`` and make the loopback copies beside it."""
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    credentials = folder / "credentials"
    made = pdg(
        "credentials",
        "--out",
        str(credentials),
        "--case",
        FLEET_CASE,
        "--router-listen",
        endpoint,
    )
    assert made.returncode == 0, made.stderr
    copies = folder / "loopback"
    copies.mkdir()
    users = credentials / "router" / "users.txt"
    return LoopbackDeployment(
        port=port,
        credentials=credentials,
        router=rewrite(
            credentials / "router" / "router.json5",
            copies / "router.json5",
            {USERS_FILE: str(users)},
        ),
        guidance=rewrite(
            ZENOH_DIR / "guidance.json5", copies / "guidance.json5", {ROUTER_CONNECT: endpoint}
        ),
        vehicle=rewrite(
            ZENOH_DIR / "vehicle.json5", copies / "vehicle.json5", {ROUTER_CONNECT: endpoint}
        ),
    )


@pytest.fixture(scope="module")
def deployment(tmp_path_factory: pytest.TempPathFactory) -> LoopbackDeployment:
    """One loopback deployment per test module (``pdg credentials`` takes seconds here)."""
    return loopback_deployment(tmp_path_factory.mktemp("deployment"))
