"""The deployed topology of docker/compose.yaml: the file validates with a real compose
implementation, its zenoh configurations load, and its three services, run as plain processes
with the commands compose gives them, land vehicles through a zenoh router."""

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
from protocol.signing import SIGNATURE_BLOCK_LEN
from tests.docker.conftest import (
    COMPOSE_FILE,
    DOCKER,
    ROOT,
    SERVICES,
    ZENOH_DIR,
    LoopbackConfigs,
    compose_services,
)
from tests.pdg_command import pdg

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


def test_normalised_commands_reads_both_compose_layouts() -> None:
    v1 = "services:\n  a:\n    command:\n    - run\n    - '2'\n    image: x\nversion: '3.9'\n"
    v2 = 'name: docker\nservices:\n  a:\n    command:\n      - run\n      - "2"\n    image: x\n'
    assert normalised_commands(v1) == normalised_commands(v2) == {"a": ("run", "2")}


def generated_key(tmp_path: Path) -> str:
    """A key made the way docker/compose.yaml says: ``pdg keygen FILE``, then its contents."""
    key_file = tmp_path / "mavlink.key"
    done = pdg("keygen", str(key_file))
    assert done.returncode == 0, done.stderr
    return key_file.read_text().strip()


@pytest.mark.timeout(90)
def test_compose_file_validates(tmp_path: Path) -> None:
    exe = docker_compose()
    # Signing is on: without a key in the environment compose refuses the file.
    keyless = {k: v for k, v in os.environ.items() if k != "PDG_MAVLINK_KEY"}
    refused = subprocess.run(
        [exe, "-f", str(COMPOSE_FILE), "config"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=50,
        env=keyless,
    )
    assert refused.returncode != 0
    assert "set PDG_MAVLINK_KEY" in refused.stderr, refused.stderr
    key = generated_key(tmp_path)
    assert key not in COMPOSE_FILE.read_text()
    env = {**keyless, "PDG_MAVLINK_KEY": key}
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

    # The commands compose runs: docker-compose's reading agrees with the file's.
    ours = compose_services(COMPOSE_FILE.read_text())
    theirs = normalised_commands(done.stdout)
    assert set(theirs) == set(SERVICES), done.stdout
    for name in SERVICES:
        assert theirs[name] == ours[name].command, name
    assert theirs["router"] == ("-c", "/etc/zenoh/router.json5")
    assert theirs["guidance"] == ("service", "--zenoh-config", "/etc/pdg/zenoh-guidance.json5")
    vehicles = theirs["vehicles"]
    assert vehicles[0] == "vehicle"
    assert _option(vehicles, "--case") == "2"
    assert _option(vehicles, "--zenoh-config") == "/etc/pdg/zenoh-vehicle.json5"
    assert _option(vehicles, "--out") == "/out"
    assert "image: eclipse/zenoh:" in done.stdout
    assert done.stdout.count(f"PDG_MAVLINK_KEY: {key}") == 2  # guidance and vehicles


def _option(command: tuple[str, ...], flag: str) -> str:
    assert flag in command, f"{flag} missing from {command}"
    return command[command.index(flag) + 1]


def test_compose_mounts_every_zenoh_config() -> None:
    """Each config path a command names is mounted from docker/zenoh/, and that file exists."""
    services = compose_services(COMPOSE_FILE.read_text())
    assert set(services) == set(SERVICES)
    for name, service in services.items():
        mounts = service.mounts()
        config_paths = [a for a in service.command if a.endswith(".json5")]
        assert config_paths, f"{name} names no zenoh config"
        for path in config_paths:
            assert path in mounts, f"{name}: {path} is not mounted"
            assert (DOCKER / mounts[path]).is_file(), mounts[path]
    assert (DOCKER / services["router"].mounts()["/etc/zenoh/users.txt"]).is_file()


@pytest.mark.parametrize(
    ("name", "mode"),
    [("router.json5", "router"), ("guidance.json5", "client"), ("vehicle.json5", "client")],
)
def test_zenoh_config_loads(name: str, mode: str) -> None:
    """zenoh rejects unknown keys, so loading checks every key against zenoh's own schema."""
    config = zenoh.Config.from_file(str(ZENOH_DIR / name))
    assert json.loads(config.get_json("mode")) == mode
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    if mode == "router":
        assert json.loads(config.get_json("listen/endpoints")) == ["tcp/0.0.0.0:7447"]
        assert json.loads(config.get_json("access_control/enabled")) is True
    else:
        assert json.loads(config.get_json("connect/endpoints")) == ["tcp/router:7447"]


def test_loopback_copies_point_at_the_test_router(loopback_configs: LoopbackConfigs) -> None:
    endpoint = [loopback_configs.endpoint]
    router = zenoh.Config.from_file(str(loopback_configs.router))
    assert json.loads(router.get_json("listen/endpoints")) == endpoint
    for path in (loopback_configs.guidance, loopback_configs.vehicle):
        assert json.loads(zenoh.Config.from_file(str(path)).get_json("connect/endpoints")) == (
            endpoint
        )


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
def test_process_topology(tmp_path: Path, loopback_configs: LoopbackConfigs) -> None:
    services = compose_services(COMPOSE_FILE.read_text())
    out = tmp_path / "out"
    out.mkdir()
    local: dict[str, Path] = {**loopback_configs.by_source(), "vehicle-out": out}
    guidance_argv = _local_argv(services["guidance"].command, services["guidance"].mounts(), local)
    vehicles_argv = _local_argv(services["vehicles"].command, services["vehicles"].mounts(), local)
    assert str(loopback_configs.guidance) in guidance_argv
    assert str(loopback_configs.vehicle) in vehicles_argv
    assert str(out) in vehicles_argv
    # Two landers of the case instead of all twenty keep this test short.
    vehicles_argv += ["--ics", "0,1", "--start-timeout", "20"]
    guidance_argv += ["--stats", str(tmp_path / "service.json")]
    # compose hands both sides the same signing key in PDG_MAVLINK_KEY; so does this test.
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "PDG_MAVLINK_KEY": generated_key(tmp_path)}

    router = _start_router(loopback_configs.router, env)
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

        for tlog in sorted(out.glob("*.tlog")):  # both directions, every frame signed
            flags = [frame[2] for frame in tlog_frames(tlog.read_bytes())]
            assert flags, tlog
            assert all(f & IFLAG_SIGNED for f in flags), tlog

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
