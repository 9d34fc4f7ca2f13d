"""One identity per vehicle, end to end, in the router topology: an attacker holding one
vehicle's full credentials (its zenoh login and its signing key) can neither steer, slow nor lock
out another vehicle.

Running processes: a zenohd stand-in (a router-mode session from the ``router.json5`` that
``pdg credentials`` writes, in a process of its own), ``pdg service --keystore`` and one
``pdg vehicle --credentials`` flying a victim and a bystander in lockstep (each sample waits for
its setpoint, so any state the service failed to answer shows as a held sample), all zenoh
clients of the router.
The attacker is a zenoh client of the same router with the third vehicle's login, signing with
that vehicle's key, and tries for the whole flight: forged states under the victim's name, a
far-future frame on the victim's stream, forged setpoints on the victim's input, the victim's
system id under its own name, a far-future frame on its own stream, and listening to
everything.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from protocol import keys
from protocol.codec import Codec
from protocol.credentials import load_vehicle_credentials
from protocol.messages import Setpoint, SetpointKind, VehicleState
from protocol.signing import DEFAULT_KEY_ENV, Signing
from service.launcher import UP_LINE, free_port, wait_for_line
from tests.pdg_command import pdg, start_logged, stop_group

ROUTER_SCRIPT = """
import json, signal, sys, threading
import zenoh
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
config = json.loads(open(sys.argv[1]).read())
config["transport"]["auth"]["usrpwd"]["dictionary_file"] = sys.argv[2]
session = zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
print("ready", flush=True)
stop.wait()
session.close()
"""
ATTACKER, VICTIM, BYSTANDER = "lander-c2-00", "lander-c2-01", "lander-c2-02"
FAR_FUTURE_S = 30.0


def _start(argv: list[str], log: Path, stack: ExitStack) -> subprocess.Popen[bytes]:
    """``argv`` with no shared key in its environment at all."""
    env = {k: v for k, v in os.environ.items() if k != DEFAULT_KEY_ENV}
    return start_logged(argv, log, stack, env)


class Attacker:
    """The third vehicle's identity turned against the others, on a thread of its own."""

    def __init__(self, credentials: Path, endpoint: str, mode: str, victim_system: int) -> None:
        own = load_vehicle_credentials(credentials, ATTACKER)
        config = zenoh.Config()
        config.insert_json5("mode", json.dumps(mode))
        config.insert_json5("connect/endpoints", json.dumps([endpoint]))
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("transport/auth/usrpwd/user", json.dumps(own.login.user))
        config.insert_json5("transport/auth/usrpwd/password", json.dumps(own.login.password))
        self.session = zenoh.open(config)
        self.heard: Counter[str] = Counter()
        self.sent: Counter[str] = Counter()
        self._own_payloads: set[bytes] = set()
        self._subscriber = self.session.declare_subscriber("pdg/**", self._on_sample)
        key, own_system = own.key.key, own.key.system_id
        now = time.time
        self._as_victim = Codec(victim_system, 1, Signing(key, victim_system))
        self._as_victim_future = Codec(
            victim_system, 1, Signing(key, 7, clock=lambda: now() + FAR_FUTURE_S)
        )
        self._own_future = Codec(own_system, 1, Signing(key, 9, clock=lambda: now() + FAR_FUTURE_S))
        self._as_service = Codec(250, 191, Signing(key, 0))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _on_sample(self, sample: Any) -> None:
        """What reaches the attacker from others (its own session also hands it its own puts,
        which do not count)."""
        if sample.payload.to_bytes() not in self._own_payloads:
            self.heard[str(sample.key_expr)] += 1

    def _put(self, key: str, frames: list[bytes], what: str) -> None:
        payload = b"".join(frames)
        self._own_payloads.add(payload)
        self.session.put(key, payload)
        self.sent[what] += 1

    def _run(self) -> None:
        t = 0.0
        while not self._stop.wait(0.02):
            t += 0.1
            state = VehicleState(
                t, np.array([100.0, 1000.0]), np.array([0.0, -10.0]), 1800.0, 300.0
            )
            setpoint = Setpoint(t, np.zeros(2), SetpointKind.FORCE)
            victim_out, victim_in = keys.vehicle_out(VICTIM), keys.vehicle_in(VICTIM)
            own_out = keys.vehicle_out(ATTACKER)
            self._put(victim_out, self._as_victim.encode(state), "state_as_victim")
            self._put(victim_out, self._as_victim_future.encode(state), "future_as_victim")
            sp = self._as_service.encode(setpoint, target_system=self._as_victim.system_id)
            self._put(victim_in, sp, "setpoint_to_victim")
            self._put(own_out, self._as_victim.encode(state), "victim_id_on_own_key")
            self._put(own_out, self._as_victim_future.encode(state), "future_on_own_key")
            self._put(own_out, self._own_future.encode(state), "own_future")

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._subscriber.undeclare()
        self.session.close()


@pytest.fixture(params=["router", "peer"])
def fleet(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[dict[str, Any]]:
    """Credentials for three vehicles and the service guiding: through a router, or listening
    itself in peer mode (which then enforces the same access control on its own links)."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    creds = tmp_path / "credentials"
    made = pdg(
        "credentials",
        "--out",
        str(creds),
        "--case",
        "2",
        "--ics",
        "0,1,2",
        "--router-listen",
        endpoint,
        timeout=60,
    )
    assert made.returncode == 0, made.stderr
    with ExitStack() as stack:
        if request.param == "peer":  # the embedded default: the service listens itself
            link = ["--port", str(port)]
            yield from _serve(creds, endpoint, link, "peer", tmp_path, stack)
            return
        link = ["--zenoh-mode", "client", "--connect", endpoint]
        router = _start(
            [
                sys.executable,
                "-c",
                ROUTER_SCRIPT,
                str(creds / "router" / "router.json5"),
                str(creds / "router" / "users.txt"),
            ],
            tmp_path / "router.log",
            stack,
        )
        wait_for_line(router, tmp_path / "router.log", "ready", 20.0, "router")
        yield from _serve(creds, endpoint, link, "client", tmp_path, stack)


def _serve(
    creds: Path, endpoint: str, link: list[str], mode: str, tmp: Path, stack: ExitStack
) -> Iterator[dict[str, Any]]:
    """``pdg service --keystore`` up on ``link``; what the test needs to reach it."""
    argv = [sys.executable, "-m", "pdg.cli", "service", "--keystore", str(creds / "guidance")]
    stats = ["--stats", str(tmp / "service.json")]
    service = _start([*argv, *link, *stats], tmp / "service.log", stack)
    wait_for_line(service, tmp / "service.log", UP_LINE, 30.0, "service")
    yield {
        "creds": creds,
        "endpoint": endpoint,
        "link": link,
        "mode": mode,
        "service": service,
        "tmp": tmp,
    }


@pytest.mark.timeout(120)
def test_one_vehicles_credentials_cannot_steer_slow_or_lock_out_another(
    fleet: dict[str, Any],
) -> None:
    creds, endpoint, tmp = fleet["creds"], fleet["endpoint"], fleet["tmp"]
    victim_system = load_vehicle_credentials(creds / "vehicles", VICTIM).key.system_id
    attacker = Attacker(creds / "vehicles", endpoint, fleet["mode"], victim_system)
    try:
        attacker.start()
        out = tmp / "out"
        with ExitStack() as stack:
            vehicles = _start(
                [
                    sys.executable,
                    "-m",
                    "pdg.cli",
                    "vehicle",
                    "--case",
                    "2",
                    "--ics",
                    "1,2",
                    "--credentials",
                    str(creds / "vehicles"),
                    *fleet["link"],
                    "--mode",
                    "lockstep",
                    "--start-timeout",
                    "20",
                    "--out",
                    str(out),
                ],
                tmp / "vehicles.log",
                stack,
            )
            rc = vehicles.wait(timeout=90)
    finally:
        attacker.close()
    service = fleet["service"]
    stop_group(service)
    log = (tmp / "vehicles.log").read_text()[-3000:] + (tmp / "service.log").read_text()[-3000:]
    assert rc == 0, log
    summaries = {
        name: json.loads((out / f"{name}.json").read_text()) for name in (VICTIM, BYSTANDER)
    }
    for name, summary in summaries.items():  # lockstep: every state answered, none held
        assert summary["landed"] is True, (name, summary)
        assert set(summary["failsafe_samples"]) == {"guided"}, (name, summary["failsafe_samples"])
    victim_events = summaries[VICTIM]["counters"]
    assert not any("signature" in k or "future" in k for k in victim_events), victim_events
    # nothing the attacker sent under the victim's name, or to it, arrived; its own key did
    assert sum(attacker.sent.values()) > 50
    assert not [k for k in attacker.heard if VICTIM in k or BYSTANDER in k], attacker.heard
    stats = json.loads((tmp / "service.json").read_text())
    assert not stats["rejections"].get(VICTIM), stats["rejections"]
    by_peer = stats["decode_rejections_by_peer"]
    assert VICTIM not in by_peer, by_peer
    assert {"wrong_system", "future"} <= set(by_peer.get(ATTACKER, {})), by_peer
