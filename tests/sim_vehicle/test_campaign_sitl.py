"""``pdg campaign --sitl``: the draws flown through a real service and SITL fleet over zenoh give
the in-process campaign's records, bit for bit."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from protocol.codec import wire_setpoint, wire_state
from protocol.messages import Setpoint, SetpointKind, VehicleState
from sim_vehicle.campaign import WALL_FIELDS, CampaignConfig, run_campaign
from sim_vehicle.dynamics import TruthState
from sim_vehicle.scenario import load_scenario
from sim_vehicle.telemetry import received_command, report
from tests.pdg_command import pdg, pdg_in_group


def strip_wall(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in WALL_FIELDS} for r in records]


@pytest.mark.timeout(90)
def test_sitl_campaign_reproduces_the_in_process_records(tmp_path: Path) -> None:
    draws, seed = 4, 3
    run_dir, plots = tmp_path / "sitl", tmp_path / "plots"
    done = pdg_in_group(
        "campaign", "--sitl", "--draws", str(draws), "--seed", str(seed), "--workers", "2",
        "--sitl-wave", "2", "--reference-nodes", "20", "--no-cache", "--out", str(run_dir),
        "--json", "-", "--plots", str(plots),
        timeout=80,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    document = json.loads(done.stdout)
    expected = run_campaign(
        CampaignConfig(draws=draws, seed=seed, workers=1, reference_nodes=20),
        load_scenario(),
    )
    assert strip_wall(document["records"]) == strip_wall(expected)

    sitl = document["summary"]["sitl"]
    assert (sitl["vehicles"], sitl["waves"], sitl["wave"]) == (draws, 2, 2)
    assert (sitl["compared"], sitl["identical"]) == (draws, draws)
    assert sitl["differing"] == sitl["failed"] == []
    service = sitl["service"]
    assert service["exit"] == 0
    assert service["vehicles"] == draws
    assert service["setpoints"] == sum(round(r["t_end_s"] * 10) for r in expected)
    assert service["state_rejections"] == 0
    assert service["decode_rejections"] == {}
    assert sitl["vehicle_decode_rejections"] == 0
    assert document["summary"]["flights"] == "sitl"

    assert (run_dir / "mavlink.key").stat().st_mode & 0o777 == 0o600  # a key for the run
    assert "guidance service up" in (run_dir / "service.log").read_text()
    assert f"sitl: {draws} vehicles in 2 waves" in done.stderr
    assert f"identical to the in-process flight: {draws}/{draws} draws" in done.stderr
    assert "campaign: law critic-cone, seed 3" in done.stderr
    assert (plots / "campaign_critic-cone_miss_m.png").exists()


def test_the_in_process_loop_sees_the_wire_resolution() -> None:
    """What the in-process loop's lander reports and applies is what the codec delivers:
    the stamp of every sample of a descent, and states and commands at float32."""
    rng = np.random.default_rng(0)
    dry = 20_000.0
    for k in range(0, 501):
        r, v = rng.uniform(-3000, 3000, 2), rng.uniform(-200, 200, 2)
        mass = float(rng.uniform(dry, 60_000.0))
        sample = report(TruthState(k * 0.1, r, v, mass), dry)
        wire = wire_state(VehicleState(k * 0.1, r, v, mass, mass - dry))
        assert sample.time_s == wire.time_s
        assert np.array_equal(sample.r_m, wire.r_m)
        assert np.array_equal(sample.v_m_s, wire.v_m_s)
        assert (sample.mass_kg, sample.propellant_kg) == (wire.mass_kg, wire.propellant_kg)
        force = rng.uniform(-2e6, 2e6, 2)
        command = wire_setpoint(Setpoint(sample.time_s, force, SetpointKind.FORCE))
        assert np.array_equal(received_command(force), command.value)
        assert command.time_s == sample.time_s


def test_a_wave_needs_free_system_ids() -> None:
    done = pdg("campaign", "--sitl", "--sitl-wave", "250", "--draws", "1", timeout=30)
    assert done.returncode == 2
    assert "sitl_wave" in done.stderr
