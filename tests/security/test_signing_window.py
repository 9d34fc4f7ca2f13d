"""The MAVLink 2 signing rules in full: a frame stamped too far ahead of the receiver's clock is
refused, so one validly signed forged-future frame can never lock a stream.

Running processes: ``pdg service`` with the test's shared key and ``pdg vehicle`` flying one
lander in lockstep (each sample waits for its setpoint, so a blocked stream shows as held
samples), both clients of a zenoh router (a router-mode session of this test), which forwards
whatever anyone puts. The attacker holds the shared key, the strongest position one key
allows, and for the whole flight sends validly signed frames on the lander's own stream toward
the service stamped 30 s ahead, and frames from the service's system toward the lander stamped
2^48 - 1.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pytest

from protocol import keys
from protocol.codec import Codec
from protocol.links import SERVICE_COMPONENT_ID, SERVICE_SYSTEM_ID
from protocol.messages import Setpoint, SetpointKind, VehicleState
from protocol.signing import SIGNING_EPOCH_UNIX_S, TIMESTAMP_UNITS_PER_S, Signing
from protocol.zenoh_transport import ZenohConfig, open_session
from service.launcher import UP_LINE, free_port, wait_for_line
from tests.pdg_command import start_logged, stop_group

VICTIM = "lander-c2-00"
LAST_TIMESTAMP_S = SIGNING_EPOCH_UNIX_S + ((1 << 48) - 1) / TIMESTAMP_UNITS_PER_S


@pytest.mark.timeout(90)
def test_forged_future_frames_lock_no_stream(tmp_path: Path, mavlink_key: str) -> None:
    key = bytes.fromhex(mavlink_key)
    port = free_port()
    ahead = Codec(1, 1, Signing(key, 1, clock=lambda: time.time() + 30.0))  # the lander's stream
    last = Signing(key, 0, clock=lambda: LAST_TIMESTAMP_S)  # a codec each: all stamped 2^48-1
    stop, sent = threading.Event(), [0]
    with ExitStack() as stack:

        def start(argv: list[str], name: str) -> subprocess.Popen[bytes]:
            return start_logged(argv, tmp_path / f"{name}.log", stack)

        endpoint = f"tcp/127.0.0.1:{port}"
        router = open_session(ZenohConfig(mode="router", listen=(endpoint,)))
        stack.callback(router.close)
        link = ["--zenoh-mode", "client", "--connect", endpoint]
        stats = tmp_path / "service.json"
        serve = ["service", *link, "--stats", str(stats)]
        service = start([sys.executable, "-m", "pdg.cli", *serve], "service")
        wait_for_line(service, tmp_path / "service.log", UP_LINE, 30.0, "service")
        session = open_session(ZenohConfig.client(endpoint))
        stack.callback(session.close)

        def attack() -> None:
            t = 0.0
            while not stop.wait(0.01):
                t += 0.1
                state = VehicleState(t, np.array([0.0, 1500.0]), np.zeros(2), 1900.0, 400.0)
                session.put(keys.vehicle_out(VICTIM), b"".join(ahead.encode(state)))
                sp = Setpoint(t, np.zeros(2), SetpointKind.FORCE)
                forged = Codec(SERVICE_SYSTEM_ID, SERVICE_COMPONENT_ID, last).encode(
                    sp, target_system=1
                )
                session.put(keys.vehicle_in(VICTIM), b"".join(forged))
                sent[0] += 2

        attacker = threading.Thread(target=attack, daemon=True)
        attacker.start()
        stack.callback(attacker.join, 5)
        stack.callback(stop.set)
        fly = ["vehicle", "--case", "2", "--ics", "0", *link]
        vehicle = start(
            [sys.executable, "-m", "pdg.cli", *fly, "--out", str(tmp_path / "out")], "vehicle"
        )
        assert vehicle.wait(timeout=60) == 0, (tmp_path / "vehicle.log").read_text()[-2000:]
        stop.set()
        stop_group(service)
    summary = json.loads((tmp_path / "out" / f"{VICTIM}.json").read_text())
    assert summary["landed"] is True
    assert set(summary["failsafe_samples"]) == {"guided"}, summary["failsafe_samples"]
    assert summary["decode_rejections"].get("future", 0) > 0  # what came toward the lander
    service_counts = json.loads(stats.read_text())["decode_rejections_by_peer"][VICTIM]
    assert service_counts.get("future", 0) > 0, service_counts
    assert sent[0] > 20
