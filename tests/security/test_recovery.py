"""Recovery inside the hold: after the service is killed (SIGKILL) mid-descent and a new
``pdg service`` is started on the same port, every lander is guided again, over zenoh and over
UDP, well within its hold time of the new process being up; and the restarted service answers
the state it had to refuse as soon as the vehicle's announcement opens its session."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from protocol.codec import Codec
from protocol.link import MavlinkLink
from protocol.messages import Command, CommandRequest, Setpoint, VehicleState
from protocol.transport import MemoryBus
from service.config import ServiceConfig
from service.launcher import UP_LINE
from service.server import GuidanceServer
from sim_vehicle.announcement import announcement_of
from sim_vehicle.failsafe import FailsafeConfig
from sim_vehicle.fault_sweep import RESTART_TRANSPORTS, RESTORED_EVENT
from sim_vehicle.scenario import load_scenario
from tests.pdg_command import pdg_in_group
from tests.scenario_text import SHORT_APPROACH
from tests.service.test_server import drain

"""Two landers, each 6 s of realtime flight: short enough for a test, long enough that the
restarted service (up about 2 s after the kill at 0.5 s here) still has seconds to guide."""
RESTART_AT_S = 0.5
DT_S = 0.1
HELD_SAMPLES_BOUND = 2 * round(FailsafeConfig().hold_s / DT_S)
"""Samples flown on hold or fallback from the new service being up to guided again: at most
twice the hold (10). ``pdg faults --sections restart`` measured 1-3 with the bounded zenoh
retry and 21-22 with zenoh's default (docs/sitl.md, Fault sweep); the margin is for a loaded
CI machine."""


@pytest.mark.timeout(90)
def test_every_lander_is_guided_again_soon_after_a_killed_service_is_back(
    tmp_path: Path,
) -> None:
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT_APPROACH)
    json_path = tmp_path / "report.json"
    done = pdg_in_group(
        "faults", "--sections", "restart", "--scenario", str(scenario), "--case", "1",
        "--ics", "0,1", "--restart-at-s", str(RESTART_AT_S), "--no-fuel-ratio",
        "--out", str(tmp_path / "out"), "--json", str(json_path),
        timeout=80,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    assert load_scenario(scenario).mission.dt_s == DT_S
    report = json.loads(json_path.read_text())
    cells = {cell["transport"]: cell for cell in report["cells"]["restart"]}
    assert set(cells) == set(RESTART_TRANSPORTS) == {"zenoh", "udp"}
    for transport, cell in cells.items():
        assert (cell["n"], cell["landed"], cell["crashed"], cell["errors"]) == (2, 2, 0, 0)
        service_logs = tmp_path / "out" / "restart"
        first, second = (service_logs / f"service-{transport}-{n}.log" for n in (1, 2))
        assert UP_LINE in first.read_text()
        assert UP_LINE in second.read_text()  # a second process, on the same port
        assert "stopping" not in first.read_text()  # the first was killed, not stopped
        records = [r for r in report["records"] if r["cell"] == cell["label"]]
        assert len(records) == 2
        for record in records:
            recovery = record["restart"]
            assert RESTART_AT_S <= recovery["up_s"] <= recovery["guided_again_s"], transport
            restored = [e["t_s"] for e in record["events"] if e["event"] == RESTORED_EVENT]
            assert recovery["guided_again_s"] in restored
            assert recovery["first_state_s"] is not None  # the new process heard it
            assert recovery["up_to_guided_s"] > 0.0
            assert 0 <= recovery["failsafe_samples_after_up"] <= HELD_SAMPLES_BOUND, transport
        assert cell["failsafe_samples_after_up_max"] <= HELD_SAMPLES_BOUND
    assert "over zenoh: every lander flew its guidance again" in done.stderr + done.stdout


@pytest.mark.timeout(30)
def test_a_restarted_service_answers_the_refused_state_once_the_vehicle_announces() -> None:
    scenario = load_scenario()
    bus = MemoryBus()
    server = GuidanceServer(
        ServiceConfig(default_law="zemzev"), MavlinkLink(bus.endpoint(bus.SERVICE), Codec(250, 191))
    )
    lander = MavlinkLink(bus.endpoint("lander-1"), Codec(1, 1))
    other = MavlinkLink(bus.endpoint("lander-2"), Codec(2, 1))

    def pump() -> None:
        server.tick(server.link.recv_many(0.0))

    state = VehicleState(25.0, np.array([50.0, 400.0]), np.array([-5.0, -20.0]), 50e3, 10e3)
    lander.send(state)  # mid-descent, to a service that knows nothing of it
    pump()
    requests = [m.command for m in drain(lander) if isinstance(m, CommandRequest)]
    assert requests == [Command.REQUEST_ANNOUNCEMENT]
    announcement = announcement_of(scenario.vehicle, scenario.mission)
    other.send(announcement)  # another vehicle's announcement answers nothing of lander-1's
    pump()
    assert not [m for m in drain(lander) if isinstance(m, Setpoint)]
    lander.send(announcement)
    pump()
    answer = drain(lander)
    commands = [m.command for m in answer if isinstance(m, CommandRequest)]
    assert commands == [Command.MISSION_START]
    assert [m.time_s for m in answer if isinstance(m, Setpoint)] == [25.0]  # in that sample
    lander.send(announcement)  # announced again: the refused state is not answered twice
    pump()
    assert not [m for m in drain(lander) if isinstance(m, Setpoint)]
    assert server.peers["lander-1"].rejections == {"no_announcement": 1}
