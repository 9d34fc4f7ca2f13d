"""The deployed topology of docker/compose.yaml: the file validates with a real compose
implementation, it mounts what ``pdg credentials`` writes, its zenoh configurations load, and its
three services, run as plain processes with the commands compose gives them and a credentials
folder of their own, land vehicles through a zenoh router, each vehicle with its own key."""

from __future__ import annotations

import json
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import zenoh

from protocol.codec import CRC_LEN, HEADER_LEN, IFLAG_SIGNED
from protocol.keystore import load_vehicle_key
from protocol.signing import DEFAULT_KEY_ENV, SIGNATURE_BLOCK_LEN, SIGNATURE_LEN, signature_of
from tests.docker.conftest import (
    COMPOSE_FILE,
    CREDENTIALS_SOURCE,
    DOCKER,
    FLEET_CASE,
    ROOT,
    SERVICES,
    USERS_FILE,
    ZENOH_DIR,
    LoopbackDeployment,
    compose_secrets,
    compose_services,
)

INSTALL_HINT = "apt-get install -y --no-install-recommends docker-compose"

# The zenoh router of the compose topology (zenohd there), as a Python process: a zenoh
# session in router mode from the given JSON5 file, open until SIGTERM or SIGINT.
ROUTER_SCRIPT = """
import signal, sys, threading
import zenoh
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
signal.signal(signal.SIGINT, lambda *_: stop.set())
session = zenoh.open(zenoh.Config.from_file(sys.argv[1]))
print("ready", flush=True)
stop.wait()
session.close()
print("closed", flush=True)
"""


def docker_compose() -> str:
    exe = shutil.which("docker-compose")
    if exe is None:
        message = f"docker-compose is not on PATH (install it: {INSTALL_HINT})"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    return exe


_SERVICE_LINE = re.compile(r"^  ([A-Za-z0-9_.-]+):\s*$")
_BLOCK_ITEM = re.compile(r"^    (?:  )?- (.*)$")  # compose v1 indents 4, v2 6


def _yaml_scalar(text: str) -> str:
    """A scalar as docker-compose's ``config`` prints it (plain, 'single' or "double")."""
    if len(text) >= 2 and text[0] == text[-1] == "'":
        return text[1:-1].replace("''", "'")
    if len(text) >= 2 and text[0] == text[-1] == '"':
        return str(json.loads(text))
    return text


def normalised_commands(config_output: str) -> dict[str, tuple[str, ...]]:
    """Each service's command from ``docker-compose config`` (block lists under ``command:``)."""
    commands: dict[str, tuple[str, ...]] = {}
    service: str | None = None
    items: list[str] | None = None
    in_services = False
    for line in config_output.splitlines():
        if not line.startswith(" "):
            in_services, service = line.rstrip() == "services:", None
            continue
        if not in_services:
            continue
        if match := _SERVICE_LINE.match(line):
            service, items = match.group(1), None
            continue
        if line.rstrip() == "    command:" and service is not None:
            items = []
            continue
        if items is not None and service is not None and (item := _BLOCK_ITEM.match(line)):
            items.append(_yaml_scalar(item.group(1).strip()))
            commands[service] = tuple(items)
            continue
        items = None
    return commands


@pytest.mark.timeout(10)
def test_normalised_commands_reads_both_compose_layouts() -> None:
    v1 = "services:\n  a:\n    command:\n    - run\n    - '2'\n    image: x\nversion: '3.9'\n"
    v2 = 'name: docker\nservices:\n  a:\n    command:\n      - run\n      - "2"\n    image: x\n'
    assert normalised_commands(v1) == normalised_commands(v2) == {"a": ("run", "2")}


@pytest.mark.timeout(90)
def test_compose_file_validates() -> None:
    exe = docker_compose()
    # No shared key any more: the file needs nothing from the environment.
    env = {k: v for k, v in os.environ.items() if k != DEFAULT_KEY_ENV}
    assert DEFAULT_KEY_ENV not in COMPOSE_FILE.read_text()
    done = subprocess.run(
        [exe, "-f", str(COMPOSE_FILE), "config"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=50,
        env=env,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    listed = subprocess.run(
        [exe, "-f", str(COMPOSE_FILE), "config", "--services"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=50,
        env=env,
    )
    assert listed.returncode == 0, listed.stdout + listed.stderr
    assert sorted(listed.stdout.split()) == sorted(SERVICES)

    # The commands and secrets compose uses: docker-compose's reading agrees with the file's.
    text = COMPOSE_FILE.read_text()
    ours = compose_services(text)
    theirs = normalised_commands(done.stdout)
    assert set(theirs) == set(SERVICES), done.stdout
    for name in SERVICES:
        assert theirs[name] == ours[name].command, name
    secret_files = {name: str((DOCKER / f).resolve()) for name, f in compose_secrets(text).items()}
    assert compose_secrets(done.stdout) == secret_files, done.stdout
    assert theirs["router"] == ("-c", "/etc/zenoh/router.json5")
    assert theirs["guidance"] == (
        "service",
        "--zenoh-config",
        "/etc/pdg/zenoh-guidance.json5",
        "--keystore",
        "/run/secrets/guidance",
    )
    vehicles = theirs["vehicles"]
    assert vehicles[0] == "vehicle"
    assert _option(vehicles, "--case") == FLEET_CASE
    assert _option(vehicles, "--zenoh-config") == "/etc/pdg/zenoh-vehicle.json5"
    assert _option(vehicles, "--credentials") == "/run/secrets/vehicles"
    assert _option(vehicles, "--out") == "/out"
    assert "image: eclipse/zenoh:" in done.stdout
    assert DEFAULT_KEY_ENV not in done.stdout


def _option(command: tuple[str, ...], flag: str) -> str:
    assert flag in command, f"{flag} missing from {command}"
    return command[command.index(flag) + 1]


PATH_FLAGS = ("-c", "--zenoh-config", "--keystore", "--credentials", "--out")


@pytest.mark.timeout(60)
def test_compose_mounts_what_pdg_credentials_writes(deployment: LoopbackDeployment) -> None:
    """Each path a command names is mounted; the zenoh client files from docker/zenoh/, every
    credential as a secret (docker creates a missing volume source, never a secret's) from a
    file or folder that ``pdg credentials`` writes; each service gets only its own part."""
    services = compose_services(COMPOSE_FILE.read_text())
    assert set(services) == set(SERVICES)
    local = deployment.by_source()
    for name, service in services.items():
        mounts = service.mounts()
        named = [service.command[i + 1] for i, a in enumerate(service.command) if a in PATH_FLAGS]
        assert named, f"{name} names no path"
        for path in named:
            assert path in mounts, f"{name}: {path} is not mounted"
        for volume in service.volumes:
            assert not volume.startswith(CREDENTIALS_SOURCE), f"{name}: {volume} is no secret"
        for target, source in service.secrets:
            assert source.startswith(CREDENTIALS_SOURCE), (name, source)
            assert local[source].exists(), (name, target, source)
        for source in mounts.values():
            if source.startswith("./zenoh/"):
                assert (DOCKER / source).is_file(), source
    secrets = {name: {s for _, s in service.secrets} for name, service in services.items()}
    assert secrets == {
        "router": {
            CREDENTIALS_SOURCE + "router/router.json5",
            CREDENTIALS_SOURCE + "router/users.txt",
        },
        "guidance": {CREDENTIALS_SOURCE + "guidance"},
        "vehicles": {CREDENTIALS_SOURCE + "vehicles"},
    }
    # The generated router configuration reads its users where compose mounts them.
    generated = zenoh.Config.from_file(str(deployment.credentials / "router" / "router.json5"))
    users_file = json.loads(generated.get_json("transport/auth/usrpwd/dictionary_file"))
    assert users_file == USERS_FILE
    assert services["router"].mounts()[USERS_FILE] == CREDENTIALS_SOURCE + "router/users.txt"


@pytest.mark.timeout(10)
@pytest.mark.parametrize("name", ["guidance.json5", "vehicle.json5"])
def test_client_config_loads_without_a_login(name: str) -> None:
    """zenoh rejects unknown keys, so loading checks every key against zenoh's own schema; the
    login comes from the credentials, never from these files."""
    config = zenoh.Config.from_file(str(ZENOH_DIR / name))
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/router:7447"]
    assert json.loads(config.get_json("transport/auth/usrpwd/user")) is None
    assert json.loads(config.get_json("transport/auth/usrpwd/password")) is None


@pytest.mark.timeout(60)
def test_generated_router_config_loads(deployment: LoopbackDeployment) -> None:
    config = zenoh.Config.from_file(str(deployment.router))
    assert json.loads(config.get_json("mode")) == "router"
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("listen/endpoints")) == [deployment.endpoint]
    assert json.loads(config.get_json("access_control/enabled")) is True
    assert json.loads(config.get_json("access_control/default_permission")) == "deny"


@pytest.mark.timeout(60)
def test_loopback_copies_point_at_the_test_router(deployment: LoopbackDeployment) -> None:
    users = json.loads(
        zenoh.Config.from_file(str(deployment.router)).get_json(
            "transport/auth/usrpwd/dictionary_file"
        )
    )
    assert users == str(deployment.credentials / "router" / "users.txt")
    for path in (deployment.guidance, deployment.vehicle):
        endpoints = zenoh.Config.from_file(str(path)).get_json("connect/endpoints")
        assert json.loads(endpoints) == [deployment.endpoint]


class _Process:
    """A child process whose output goes to a log file; killed if still alive at the end."""

    def __init__(self, name: str, argv: list[str], log: Path, env: dict[str, str]) -> None:
        self.name, self.log_path = name, log
        self._log = log.open("w")
        self.popen = subprocess.Popen(
            argv, cwd=ROOT, stdout=self._log, stderr=subprocess.STDOUT, env=env
        )

    def tail(self, chars: int = 3000) -> str:
        self._log.flush()
        return f"--- {self.name} ---\n" + self.log_path.read_text()[-chars:]

    def terminate_within(self, timeout_s: float) -> int:
        self.popen.send_signal(signal.SIGTERM)
        return self.popen.wait(timeout=timeout_s)

    def cleanup(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait(timeout=10)
        self._log.close()


def _start_router(config: Path, env: dict[str, str]) -> subprocess.Popen[str]:
    """The router process, once it says its session is open (else it is killed)."""
    router = subprocess.Popen(
        [sys.executable, "-c", ROUTER_SCRIPT, str(config)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    lines: queue.Queue[str] = queue.Queue()
    assert router.stdout is not None
    stdout = router.stdout

    def pump() -> None:
        for line in stdout:
            lines.put(line)

    threading.Thread(target=pump, daemon=True).start()
    seen = []
    try:
        while True:
            line = lines.get(timeout=15)
            seen.append(line)
            if line.strip() == "ready":
                return router
    except queue.Empty:
        router.kill()
        router.wait(timeout=10)
        raise AssertionError("the zenoh router did not start:\n" + "".join(seen)) from None


def tlog_frames(data: bytes) -> list[bytes]:
    """The MAVLink 2 frames of a tlog: each after its 8-byte timestamp."""
    frames, pos = [], 0
    while pos < len(data):
        start = pos + 8
        signed = data[start + 2] & IFLAG_SIGNED
        end = (
            start + HEADER_LEN + data[start + 1] + CRC_LEN + (SIGNATURE_BLOCK_LEN if signed else 0)
        )
        frames.append(data[start:end])
        pos = end
    return frames


def _signed_with(key: bytes, frame: bytes) -> bool:
    return signature_of(key, frame[:-SIGNATURE_LEN]) == frame[-SIGNATURE_LEN:]


def _local_argv(
    command: tuple[str, ...], mounts: dict[str, str], local: dict[str, Path]
) -> list[str]:
    """A compose command for this machine: the pdg entry point, and host paths for the
    container paths it names (a mounted file by its loopback copy, a volume by a folder)."""
    argv = [sys.executable, "-m", "pdg.cli"]
    for arg in command:
        source = mounts.get(arg)
        argv.append(str(local[source]) if source is not None else arg)
    return argv


@pytest.mark.timeout(90)
def test_process_topology(tmp_path: Path, deployment: LoopbackDeployment) -> None:
    services = compose_services(COMPOSE_FILE.read_text())
    out = tmp_path / "out"
    out.mkdir()
    local: dict[str, Path] = {**deployment.by_source(), "vehicle-out": out}
    guidance_argv = _local_argv(services["guidance"].command, services["guidance"].mounts(), local)
    vehicles_argv = _local_argv(services["vehicles"].command, services["vehicles"].mounts(), local)
    assert str(deployment.guidance) in guidance_argv
    assert str(deployment.credentials / "guidance") in guidance_argv
    assert str(deployment.vehicle) in vehicles_argv
    assert str(deployment.credentials / "vehicles") in vehicles_argv
    assert str(out) in vehicles_argv
    # Two landers of the case instead of all twenty keep this test short.
    vehicles_argv += ["--ics", "0,1", "--start-timeout", "20"]
    guidance_argv += ["--stats", str(tmp_path / "service.json")]
    # Like compose: no shared key anywhere, only the credentials.
    env = {k: v for k, v in os.environ.items() if k != DEFAULT_KEY_ENV}
    env["PYTHONUNBUFFERED"] = "1"

    router = _start_router(deployment.router, env)
    started: list[_Process] = []
    try:
        guidance = _Process("guidance", guidance_argv, tmp_path / "guidance.log", env)
        started.append(guidance)
        vehicles = _Process("vehicles", vehicles_argv, tmp_path / "vehicles.log", env)
        started.append(vehicles)
        try:
            rc = vehicles.popen.wait(timeout=40)
        except subprocess.TimeoutExpired:
            raise AssertionError(
                "vehicles did not finish\n" + vehicles.tail() + guidance.tail()
            ) from None
        assert rc == 0, vehicles.tail() + guidance.tail()

        summaries = {p.stem: json.loads(p.read_text()) for p in sorted(out.glob("*.json"))}
        assert sorted(summaries) == ["lander-c2-00", "lander-c2-01"], vehicles.tail()
        for name, summary in summaries.items():
            assert summary["error"] is None, (name, summary["error"])
            assert summary["landed"] is True, (name, summary)
            assert summary["precise"] is True, (name, summary)
            assert summary["miss_m"] < 1.0, (name, summary["miss_m"])

        # Both directions, every frame signed with that vehicle's own key and no other's.
        keys = {
            name: load_vehicle_key(deployment.credentials / "vehicles" / f"{name}.toml").key
            for name in summaries
        }
        for name, key in keys.items():
            frames = tlog_frames((out / f"{name}.tlog").read_bytes())
            assert frames, name
            assert all(frame[2] & IFLAG_SIGNED for frame in frames), name
            assert all(_signed_with(key, frame) for frame in frames), name
            others = [k for n, k in keys.items() if n != name]
            assert not any(_signed_with(k, frame) for k in others for frame in frames), name

        assert guidance.popen.poll() is None, "the service exited early\n" + guidance.tail()
        assert guidance.terminate_within(5) == 0, guidance.tail()
        assert (tmp_path / "service.json").is_file(), guidance.tail()
        stats = json.loads((tmp_path / "service.json").read_text())
        assert stats["decode_rejections"] == {}, stats
        assert router.poll() is None, "the router exited early"
        router.send_signal(signal.SIGTERM)
        assert router.wait(timeout=5) == 0
    finally:
        for process in started:
            process.cleanup()
        if router.poll() is None:
            router.kill()
        router.wait(timeout=10)
        if router.stdout is not None:
            router.stdout.close()
