"""The embedded default is closed: a local process without the credentials can neither read
setpoints nor attract vehicles.

Running processes: ``pdg service`` in its default peer mode on loopback, with one key per vehicle
(``--keystore``, as ``pdg demo`` runs it) or with one shared key, and ``pdg vehicle`` landing two
vehicles through it. The rogue is a zenoh peer of this test that does all it can: it connects to
the service's listener (with no login, and with a wrong one), listens on a port of its own,
scouts by multicast and gossips, and subscribes to every key.
"""

from __future__ import annotations

import json
import os
import sys
import threading
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import pytest
import zenoh

from protocol.signing import DEFAULT_KEY_ENV
from service.launcher import UP_LINE, free_port, wait_for_line
from tests.pdg_command import pdg, start_logged


class Rogue:
    """A zenoh peer that tries to join: it counts every sample it hears and every peer that
    ever connects to it."""

    def __init__(self, service_port: int, login: tuple[str, str] | None) -> None:
        config = zenoh.Config()
        config.insert_json5("mode", '"peer"')
        config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{free_port()}"]))
        config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{service_port}"]))
        config.insert_json5("scouting/multicast/enabled", "true")
        config.insert_json5("scouting/gossip/enabled", "true")
        if login is not None:
            config.insert_json5("transport/auth/usrpwd/user", json.dumps(login[0]))
            config.insert_json5("transport/auth/usrpwd/password", json.dumps(login[1]))
        self.session = zenoh.open(config)
        self.heard: list[str] = []
        self.peers_seen: set[str] = set()
        self._subscriber = self.session.declare_subscriber("**", self._on_sample)
        self._stop = threading.Event()
        self._watch = threading.Thread(target=self._watch_peers, daemon=True)
        self._watch.start()

    def _on_sample(self, sample: Any) -> None:
        self.heard.append(str(sample.key_expr))

    def _watch_peers(self) -> None:
        while not self._stop.wait(0.05):
            self.peers_seen.update(str(z) for z in self.session.info.peers_zid())

    def close(self) -> None:
        self._stop.set()
        self._watch.join(timeout=5)
        self._subscriber.undeclare()
        self.session.close()


@pytest.fixture(params=["keystore", "shared-key"])
def service(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[dict[str, Any]]:
    """``pdg service`` in the embedded peer default, up; how a vehicle process joins it."""
    port = free_port()
    env = dict(os.environ)
    serve = [sys.executable, "-m", "pdg.cli", "service", "--port", str(port)]
    fly = ["--port", str(port)]
    if request.param == "keystore":
        creds = tmp_path / "credentials"
        made = pdg("credentials", "--out", str(creds), "--case", "2", "--ics", "0,1", timeout=60)
        assert made.returncode == 0, made.stderr
        env.pop(DEFAULT_KEY_ENV)
        serve += ["--keystore", str(creds / "guidance")]
        fly += ["--credentials", str(creds / "vehicles")]
    with ExitStack() as stack:
        process = start_logged(serve, tmp_path / "service.log", stack, env)
        wait_for_line(process, tmp_path / "service.log", UP_LINE, 30.0, "service")
        rogue_login = ("lander-c2-00", "a-guess") if request.param == "keystore" else None
        yield {"port": port, "env": env, "fly": fly, "tmp": tmp_path, "rogue_login": rogue_login}


@pytest.mark.timeout(90)
def test_a_process_without_credentials_reads_nothing_and_attracts_no_one(
    service: dict[str, Any],
) -> None:
    """With per-vehicle keys the rogue guesses a vehicle's password; with a shared key it
    comes with no login at all."""
    tmp = service["tmp"]
    rogue = Rogue(service["port"], service["rogue_login"])
    try:
        with ExitStack() as stack:
            argv = [sys.executable, "-m", "pdg.cli", "vehicle", "--case", "2", "--ics", "0,1"]
            argv += [*service["fly"], "--out", str(tmp / "out"), "--start-timeout", "20"]
            vehicles = start_logged(argv, tmp / "vehicles.log", stack, service["env"])
            rc = vehicles.wait(timeout=60)
    finally:
        rogue.close()
    assert rc == 0, (tmp / "vehicles.log").read_text()[-3000:]
    summaries = [json.loads(p.read_text()) for p in sorted((tmp / "out").glob("*.json"))]
    assert [s["landed"] for s in summaries] == [True, True]
    assert sum(s["failsafe_samples"].get("guided", 0) for s in summaries) > 0
    assert rogue.heard == []  # not one setpoint, not one state
    assert rogue.peers_seen == set()  # neither the service nor any vehicle connected to it
