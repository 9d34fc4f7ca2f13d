"""Traffic per source is bounded over zenoh too: a vehicle whose credentials are turned into a
flood on its own key (the only key its login may put on) cannot starve the others.

Running processes: ``pdg service --keystore`` in the embedded peer default, and ``pdg vehicle
--credentials`` flying two landers in lockstep (each sample waits for its setpoint, so a state
the service failed to answer shows as a held sample). The flooder is a zenoh peer of this test
with the third vehicle's login, putting garbage on its own ``out`` key as fast as it can for the
whole flight.
"""

from __future__ import annotations

import json
import os
import secrets
import sys
import threading
from contextlib import ExitStack
from pathlib import Path

import pytest
import zenoh

from protocol import keys
from protocol.credentials import load_vehicle_credentials
from protocol.signing import DEFAULT_KEY_ENV
from service.launcher import UP_LINE, free_port, wait_for_line
from tests.pdg_command import pdg, start_logged, stop_group

FLOODER = "lander-c2-00"


@pytest.mark.timeout(120)
def test_a_vehicle_flooding_its_own_key_cannot_starve_the_others(tmp_path: Path) -> None:
    creds = tmp_path / "credentials"
    made = pdg("credentials", "--out", str(creds), "--case", "2", "--ics", "0,1,2", timeout=60)
    assert made.returncode == 0, made.stderr
    port = free_port()
    env = {k: v for k, v in os.environ.items() if k != DEFAULT_KEY_ENV}
    login = load_vehicle_credentials(creds / "vehicles", FLOODER).login
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("transport/auth/usrpwd/user", json.dumps(login.user))
    config.insert_json5("transport/auth/usrpwd/password", json.dumps(login.password))
    stop, sent = threading.Event(), [0]
    with ExitStack() as stack:
        serve = ["service", "--keystore", str(creds / "guidance"), "--port", str(port)]
        stats = tmp_path / "service.json"
        service = start_logged(
            [sys.executable, "-m", "pdg.cli", *serve, "--stats", str(stats)],
            tmp_path / "service.log",
            stack,
            env,
        )
        wait_for_line(service, tmp_path / "service.log", UP_LINE, 30.0, "service")
        session = zenoh.open(config)
        stack.callback(session.close)
        garbage = [b"\xfd" + secrets.token_bytes(40) for _ in range(64)]

        def flood() -> None:
            key = keys.vehicle_out(FLOODER)
            while not stop.is_set():
                for payload in garbage:
                    session.put(key, payload)
                sent[0] += len(garbage)

        flooder = threading.Thread(target=flood, daemon=True)
        flooder.start()
        stack.callback(flooder.join, 5)
        stack.callback(stop.set)
        fly = ["vehicle", "--case", "2", "--ics", "1,2", "--credentials", str(creds / "vehicles")]
        fly += ["--port", str(port), "--out", str(tmp_path / "out"), "--start-timeout", "20"]
        vehicles = start_logged(
            [sys.executable, "-m", "pdg.cli", *fly], tmp_path / "vehicles.log", stack, env
        )
        rc = vehicles.wait(timeout=90)
        stop.set()
        stop_group(service)
    assert rc == 0, (tmp_path / "vehicles.log").read_text()[-2000:]
    for name in ("lander-c2-01", "lander-c2-02"):
        summary = json.loads((tmp_path / "out" / f"{name}.json").read_text())
        assert summary["landed"] is True
        assert set(summary["failsafe_samples"]) == {"guided"}, summary["failsafe_samples"]
    counts = json.loads(stats.read_text())
    assert counts["intake_drops"].get("source_limit", 0) > 0, counts["intake_drops"]
    assert sent[0] > 10_000
