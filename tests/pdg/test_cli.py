"""``pdg`` commands run as subprocesses, the way a user runs them."""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

import pytest

from protocol.links import LinkOptions
from protocol.signing import DEFAULT_KEY_ENV
from sim_vehicle.app import VehicleRunConfig, fly_all
from tests.integration.conftest import start_service
from tests.pdg_command import pdg
from tests.scenario_text import PAPER_VEHICLE_AND_MISSION

REQUIRED_FIELDS = {
    "case", "ic", "law", "seed", "landed", "crashed", "miss_m", "touchdown_speed_m_s",
    "vx_f_m_s", "vz_f_m_s", "fuel_kg", "min_glide_slope_margin_m", "max_abs_fx_n",
    "max_abs_fz_n", "fx_saturated_s", "fz_saturated_s", "wall_s",
}  # fmt: skip

SMALL = (
    PAPER_VEHICLE_AND_MISSION
    + """
[[cases]]
id = 7
name = "two points"
initial_states = [
  { rx_m = -2000.0, rz_m = 1600.0, vx_m_s = 100.0, vz_m_s = -75.0 },
  { rx_m = -2000.0, rz_m = 1800.0, vx_m_s = 100.0, vz_m_s = -75.0 },
]
"""
)


@pytest.fixture
def small_scenario(tmp_path: Path) -> Path:
    path = tmp_path / "small.toml"
    path.write_text(SMALL)
    return path


@pytest.mark.timeout(90)
def test_json_to_stdout_is_clean_and_complete(small_scenario: Path) -> None:
    done = pdg("simulate", "--scenario", str(small_scenario), "--law", "critic", "--json", "-")
    assert done.returncode == 0, done.stderr
    records = json.loads(done.stdout)  # stdout holds nothing but the JSON
    assert len(records) == 2
    for record in records:
        assert record.keys() >= REQUIRED_FIELDS
        assert record["case"] == 7
        assert record["law"] == "critic"
        assert record["landed"] is True
        assert record["miss_m"] < 1.0
    assert "case 7: two points" in done.stderr  # the table moved to stderr


@pytest.mark.timeout(90)
def test_table_on_stdout_and_plots_written(small_scenario: Path, tmp_path: Path) -> None:
    plots = tmp_path / "plots"
    done = pdg(
        "simulate", "--scenario", str(small_scenario), "--law", "zemzev", "--plots", str(plots),
        "--quiet",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "landed 2/2" in done.stdout
    names = sorted(p.name for p in plots.glob("*.png"))
    assert names == [
        f"case7_zemzev_{n}.png" for n in sorted(["trajectory", "velocity", "thrust", "mass"])
    ]
    assert all(p.stat().st_size > 1000 for p in plots.glob("*.png"))


@pytest.mark.timeout(60)
def test_bad_scenario_names_the_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(SMALL.replace("isp_s = 360.0", "isp_s = -1.0"))
    done = pdg("simulate", "--scenario", str(bad))
    assert done.returncode == 2
    assert "vehicle.isp_s" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.timeout(60)
def test_bad_law_params_are_reported(small_scenario: Path) -> None:
    done = pdg("simulate", "--scenario", str(small_scenario), "--law-params", '{"nope": 1}')
    assert done.returncode == 2
    assert "nope" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.timeout(60)
def test_help_defines_landed() -> None:
    done = pdg("simulate", "--help")
    assert done.returncode == 0
    assert "'landed' means" in done.stdout
    assert "-0.5 m" in done.stdout


@pytest.mark.timeout(60)
def test_keygen_writes_a_private_key_the_link_loads(tmp_path: Path) -> None:
    from protocol.signing import load_key

    key_file = tmp_path / "key.hex"
    assert pdg("keygen", str(key_file)).returncode == 0
    assert key_file.stat().st_mode & 0o777 == 0o600
    assert len(load_key(str(key_file))) == 32
    again = pdg("keygen", str(key_file))  # never overwrites
    assert again.returncode == 2
    assert "refusing to overwrite" in again.stderr


def _environment_without_key() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k != DEFAULT_KEY_ENV}


@pytest.mark.timeout(60)
@pytest.mark.parametrize("command", ["service", "vehicle"])
def test_links_refuse_to_start_without_a_signing_key(command: str, tmp_path: Path) -> None:
    done = pdg(command, env=_environment_without_key())
    assert done.returncode == 2
    assert f"pdg {command}: error: signing_key: " in done.stderr
    for hint in ("pdg keygen FILE", "--key-file", "PDG_MAVLINK_KEY", "--insecure-no-signing"):
        assert hint in done.stderr
    bad = tmp_path / "bad.key"
    bad.write_text("not a key")
    bad.chmod(0o600)
    done = pdg(command, "--key-file", str(bad), env=_environment_without_key())
    assert done.returncode == 2
    assert f"{bad}: signing_key: not hex" in done.stderr


@pytest.mark.timeout(90)
def test_insecure_no_signing_flies_unsigned_and_says_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(DEFAULT_KEY_ENV)
    service = start_service(tmp_path, signed=False)
    try:
        link = LinkOptions(port=service.port, no_signing=True)
        config = VehicleRunConfig(case_id=2, ics=(0,), out_dir=tmp_path, link=link)
        (summary,) = fly_all(config, threading.Event())
    finally:
        service.stop()
    assert summary.error is None, summary.error
    assert summary.landed
    assert "MAVLink 2 signing is OFF (--insecure-no-signing)" in service.log_path.read_text()
