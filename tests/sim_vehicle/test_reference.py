"""``pdg reference`` run as a subprocess, the way a user runs it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.pdg_command import pdg
from tests.scenario_text import PAPER_VEHICLE_AND_MISSION

REQUIRED_FIELDS = {
    "case", "ic", "fuel_kg", "status", "solve_s", "nodes", "iterations", "rx0_m", "rz0_m",
    "vx0_m_s", "vz0_m_s", "lower_bound_kg", "resim_miss_m", "resim_landed", "certified",
    "solver_status", "solver_fuel_kg", "slack_max_m_s2", "slack_tolerance_m_s2",
    "resim_speed_m_s",
}  # fmt: skip

SMALL = (
    PAPER_VEHICLE_AND_MISSION
    + """
[[cases]]
id = 2
name = "one paper IC and one that cannot land"
initial_states = [
  { rx_m = -2000.0, rz_m = 1520.0, vx_m_s = 100.0, vz_m_s = -75.0 },
  { rx_m = 3000.0, rz_m = 200.0, vx_m_s = 0.0, vz_m_s = -150.0 },
]
"""
)


@pytest.fixture
def small_scenario(tmp_path: Path) -> Path:
    path = tmp_path / "small.toml"
    path.write_text(SMALL)
    return path


@pytest.mark.timeout(90)
def test_json_records_to_stdout(small_scenario: Path) -> None:
    done = pdg(
        "reference", "--case", "2", "--scenario", str(small_scenario), "--json", "-",
        "--nodes", "100",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    records = json.loads(done.stdout)  # stdout holds nothing but the JSON
    assert [r["ic"] for r in records] == [0, 1]
    for record in records:
        assert record.keys() >= REQUIRED_FIELDS
        assert record["case"] == 2
        assert record["nodes"] == 100
    ok, bad = records
    assert ok["status"] == ok["solver_status"] == "optimal"
    assert ok["certified"] is True
    assert ok["slack_max_m_s2"] < 1e-3 * ok["slack_tolerance_m_s2"]
    assert ok["fuel_kg"] == ok["solver_fuel_kg"]
    assert abs(ok["fuel_kg"] - 4266.0) / 4266.0 < 0.01  # FINDINGS.md section 4
    assert ok["solve_s"] > 0
    assert ok["resim_landed"] is True
    assert ok["resim_miss_m"] < 0.05
    # The infeasible IC is a record with its status, not a crash; NaN is written as null.
    assert "infeasible" in bad["status"]
    assert bad["certified"] is False
    assert bad["fuel_kg"] is None
    assert bad["slack_max_m_s2"] is None
    assert bad["resim_miss_m"] is None
    assert "case 2:" in done.stderr
    assert "solved 1/2, certified 1/2 (0 not lossless, 0 not landed" in done.stderr


@pytest.mark.timeout(90)
def test_table_to_stdout_and_json_file(small_scenario: Path, tmp_path: Path) -> None:
    out = tmp_path / "ref.json"
    done = pdg(
        "reference", "--scenario", str(small_scenario), "--nodes", "50", "--iterations", "2",
        "--json", str(out), "--quiet", "--lower-bound",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "fuel-optimal reference, 50 nodes" in done.stdout
    assert done.stderr == ""
    records = json.loads(out.read_text())
    assert records[0]["iterations"] == 2
    assert records[0]["lower_bound_kg"] <= records[0]["fuel_kg"] + 1e-6


@pytest.mark.timeout(60)
def test_bad_node_count_is_rejected(small_scenario: Path) -> None:
    done = pdg("reference", "--scenario", str(small_scenario), "--nodes", "1")
    assert done.returncode == 2
    assert "--nodes" in done.stderr
    assert "Traceback" not in done.stderr
