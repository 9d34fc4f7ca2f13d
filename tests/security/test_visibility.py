"""Rejections that people see: hostile frames against a running ``pdg service`` and ``pdg
vehicle`` show in their logs, as STATUSTEXT and in their counters while they run, and keys that
differ are named as such on both sides.

Every party is a zenoh peer with a config file of the test's (``--zenoh-config``: no zenoh
login), so that frames signed with any key reach the MAVLink checks. The attacker is a session
of the test's own, connected to the service and listened to by the vehicle, so that it reaches
each directly: it puts forged (another key), unsigned and replayed frames on the vehicle's
``out`` key (to the service) and on its ``in`` key (to the vehicle).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from protocol import keys
from protocol.codec import Codec, split_frames
from protocol.links import SERVICE_COMPONENT_ID, SERVICE_SYSTEM_ID, VEHICLE_COMPONENT_ID
from protocol.messages import Heartbeat, StatusText
from protocol.rate_limit import RateLimitedCounts
from protocol.signing import DEFAULT_KEY_ENV, Signing, generate_key, parse_key
from protocol.zenoh_transport import ZenohConfig, open_session
from service.launcher import UP_LINE, free_port, helper_process, wait_for_line
from tests.pdg_command import pdg

VEHICLE = "lander-c1-00"  # case 1, IC 0: MAVLink system 1
STRANGER = "intruder"  # a name the service never heard a correctly signed frame from
REASONS = ("bad_signature", "unsigned", "replay")
ROUNDS = 6
"""Attack rounds, 0.2 s apart; each puts one frame of each reason on each key."""


def zenoh_file(path: Path, listen: tuple[str, ...] = (), connect: tuple[str, ...] = ()) -> Path:
    """A zenoh JSON5 file of a peer without login or scouting."""
    config = {
        "mode": "peer",
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    path.write_text(json.dumps(config))
    return path


@contextlib.contextmanager
def running_service(tmp_path: Path, port: int) -> Iterator[tuple[subprocess.Popen[bytes], Path]]:
    """``pdg service`` listening on ``port``, signing with $PDG_MAVLINK_KEY, writing
    ``service.json`` (``--stats``) and ``service.log``; stopped (SIGTERM) after the block."""
    config = zenoh_file(tmp_path / "service.json5", listen=(f"tcp/127.0.0.1:{port}",))
    log_path, stats = tmp_path / "service.log", tmp_path / "service.json"
    command = [sys.executable, "-m", "pdg.cli", "service", "--zenoh-config", str(config),
               "--stats", str(stats)]  # fmt: skip
    with helper_process(command, log_path) as process:
        wait_for_line(process, log_path, UP_LINE, 30.0, "service")
        yield process, stats


def vehicle_args(tmp_path: Path, out: Path, *connect: int, args: tuple[str, ...]) -> list[str]:
    """``pdg vehicle`` for case 1, IC 0, a zenoh peer connecting to each port of ``connect``."""
    config = zenoh_file(
        tmp_path / "vehicle.json5", connect=tuple(f"tcp/127.0.0.1:{p}" for p in connect)
    )
    return ["vehicle", "--case", "1", "--ics", "0", "--zenoh-config", str(config),
            "--out", str(out), *args]  # fmt: skip


def wait_until(condition: Callable[[], Any], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def hostile_frames(system_id: int, component_id: int, guidance: bool) -> dict[str, bytes]:
    """A forged (another key) and an unsigned HEARTBEAT claiming ``system_id``."""
    heartbeat = Heartbeat(is_guidance=guidance, active=True)
    forger = Codec(system_id, component_id, Signing(parse_key(generate_key()), system_id % 256))
    return {
        "bad_signature": forger.encode(heartbeat)[0],
        "unsigned": Codec(system_id, component_id).encode(heartbeat)[0],
    }


def warning_counts(log_text: str, source: str, reason: str) -> list[int]:
    """The counts of the service's rate-limited warnings about ``reason`` from ``source``."""
    pattern = rf"WARNING .*rejected (\d+) frame\(s\) from {re.escape(source)}: {reason}\b"
    return [int(n) for n in re.findall(pattern, log_text)]


def decoded(payload: bytes) -> object:
    """What a frame the service sent says (it signs with the test's key)."""
    (frame,) = split_frames(payload)
    codec = Codec(1, VEHICLE_COMPONENT_ID, Signing(parse_key(os.environ[DEFAULT_KEY_ENV]), 1))
    return codec.decode(frame).message


def capture_into(payloads: list[bytes]) -> Callable[[Any], None]:
    """A zenoh callback that only appends each sample's payload to ``payloads``."""
    return lambda sample: payloads.append(sample.payload.to_bytes())


def live_counts(stats: Path) -> dict[str, int]:
    """The service's counters by reason for the vehicle's link, as its --stats file has them."""
    if not stats.exists():
        return {}
    by_peer: dict[str, dict[str, int]] = json.loads(stats.read_text())["decode_rejections_by_peer"]
    return by_peer.get(VEHICLE, {})


@pytest.mark.timeout(90)
def test_hostile_frames_show_in_logs_statustext_and_live_counters(tmp_path: Path) -> None:
    out = tmp_path / "vehicle"
    service_port, attacker_port = free_port(), free_port()
    captured: dict[str, list[bytes]] = {"out": [], "in": [], STRANGER: []}
    with contextlib.ExitStack() as stack:
        service, stats = stack.enter_context(running_service(tmp_path, service_port))
        attacker = open_session(
            ZenohConfig(
                listen=(f"tcp/127.0.0.1:{attacker_port}",),
                connect=(f"tcp/127.0.0.1:{service_port}",),
            )
        )
        stack.callback(attacker.close)
        for way, key in (
            ("out", keys.vehicle_out(VEHICLE)),
            ("in", keys.vehicle_in(VEHICLE)),
            (STRANGER, keys.vehicle_in(STRANGER)),
        ):
            attacker.declare_subscriber(key, capture_into(captured[way]))
        flight = ("--mode", "realtime", "--speed", "20")
        vehicle = stack.enter_context(
            helper_process(
                [
                    sys.executable,
                    "-m",
                    "pdg.cli",
                    *vehicle_args(tmp_path, out, service_port, attacker_port, args=flight),
                ],
                tmp_path / "vehicle.log",
            )
        )
        service_log = tmp_path / "service.log"
        wait_until(
            lambda: (
                captured["in"] and captured["out"] and "session opened" in service_log.read_text()
            ),
            30.0,
            "the vehicle's session and a genuine frame each way",
        )
        to_service = hostile_frames(1, VEHICLE_COMPONENT_ID, guidance=False)
        to_vehicle = hostile_frames(SERVICE_SYSTEM_ID, SERVICE_COMPONENT_ID, guidance=True)
        to_service["replay"], to_vehicle["replay"] = captured["out"][0], captured["in"][0]
        for _ in range(ROUNDS):
            for reason in REASONS:
                attacker.put(keys.vehicle_out(VEHICLE), to_service[reason])
                attacker.put(keys.vehicle_in(VEHICLE), to_vehicle[reason])
                attacker.put(keys.vehicle_out(STRANGER), to_service[reason])
            time.sleep(0.2)
        wait_until(lambda: all(r in live_counts(stats) for r in REASONS), 10.0, "live counters")
        assert service.poll() is None  # read from the running service's --stats file
        vehicle.wait(timeout=60)  # flown to the end (landed or not: the machine's load decides)
    assert service.returncode == 0
    final = live_counts(stats)  # as written on exit
    log_text = service_log.read_text()
    for reason in REASONS:
        counts = warning_counts(log_text, f"{VEHICLE} (system 1)", reason)
        assert counts, (reason, log_text)
        assert len(counts) < ROUNDS, (reason, counts)  # rate-limited: one line a second at most
        assert sum(counts) <= final[reason], (reason, counts, final)
        assert warning_counts(log_text, f"{STRANGER} (system 1)", reason), (reason, log_text)
    told = [decoded(payload) for payload in captured[STRANGER]]
    assert not any(isinstance(m, StatusText) for m in told), told  # no reflection
    tlog = (out / f"{VEHICLE}.tlog").read_bytes()
    assert b"guidance rejected frame: " in tlog  # the service's STATUSTEXT, as the vehicle got it
    assert b"link rejected " in tlog  # the vehicle's own, as it sent them
    record = json.loads((out / f"{VEHICLE}.json").read_text())
    assert record["error"] is None, record["error"]
    events = " | ".join(e["event"] for e in record["events"])
    vehicle_log = (out / "pdg.log").read_text()
    for reason in REASONS:
        assert record["decode_rejections"].get(reason, 0) >= 1, (reason, record)
        assert f"frame(s): {reason}" in events, (reason, events)
        assert re.search(rf"INFO .*link rejected \d+ frame\(s\): {reason}", vehicle_log)


@pytest.mark.timeout(60)
def test_keys_that_differ_are_named_on_both_sides(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "vehicle"
    port = free_port()
    with running_service(tmp_path, port):  # holds the test's key
        monkeypatch.setenv(DEFAULT_KEY_ENV, generate_key())  # the vehicle holds another
        done = pdg(*vehicle_args(tmp_path, out, port, args=("--start-timeout", "2.5")))
    record = json.loads((out / f"{VEHICLE}.json").read_text())
    assert done.returncode == 1
    assert record["error"]["reason"] == "key_mismatch", record["error"]
    assert "key differs from the one the service holds" in record["error"]["message"]
    assert "key differs" in done.stderr
    assert "is the service up" not in done.stderr + (out / "pdg.log").read_text()
    service_log = (tmp_path / "service.log").read_text()
    assert re.search(
        rf"WARNING .*frame\(s\) from vehicle {VEHICLE} \(system 1\): bad_signature: .*"
        "its key differs from the one this service holds",
        service_log,
    ), service_log


def test_rate_limited_counts_release_once_per_interval_with_the_count_held() -> None:
    now = [0.0]
    counts: RateLimitedCounts[str] = RateLimitedCounts(1.0, lambda: now[0])
    assert counts.add("replay") == 1  # the first at once
    assert [counts.add("replay") for _ in range(4)] == [0, 0, 0, 0]
    assert counts.add("unsigned") == 1  # each key on its own
    assert counts.due() == []
    now[0] = 1.0
    assert counts.due() == [("replay", 4)]  # held ones, when the interval has passed
    assert counts.due() == []
    now[0] = 1.5
    assert counts.add("replay") == 0
    now[0] = 2.0
    assert counts.add("replay", 2) == 3
