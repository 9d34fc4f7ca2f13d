"""The shipped paper scenario, and bad scenario files rejected with the offending field named."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pdg_errors import ConfigError, PdgError
from sim_vehicle.scenario import (
    MAX_DESCENT_SUBSTEPS,
    MAX_INITIAL_STATES,
    MAX_MAGNITUDE,
    MAX_SCENARIO_SAMPLES,
    MAX_STEPS,
    MAX_SUBSTEPS,
    MIN_DT_S,
    MIN_POSITIVE,
    load_scenario,
)
from sim_vehicle.site import LandingSite, geodetic_of
from tests.scenario_text import PAPER_VEHICLE_AND_MISSION

pytestmark = pytest.mark.timeout(30)

# ---------------------------------------------------------------------------------------------
# The paper's scenario
# ---------------------------------------------------------------------------------------------


def _column(case, attr: str) -> np.ndarray:
    return np.array([getattr(ic, attr) for ic in case.initial_states])


def test_paper_scenario_has_three_cases_of_twenty() -> None:
    scenario = load_scenario()
    assert [c.id for c in scenario.cases] == [1, 2, 3]
    assert [len(c.initial_states) for c in scenario.cases] == [20, 20, 20]


def test_paper_case_1_varies_rx() -> None:
    case = load_scenario().case(1)
    np.testing.assert_allclose(_column(case, "rx_m"), np.arange(-1800.0, 2001.0, 200.0))
    assert set(_column(case, "rz_m")) == {1500.0}
    assert set(_column(case, "vx_m_s")) == {100.0}
    assert set(_column(case, "vz_m_s")) == {-75.0}
    assert case.initial_states[0].rx_m == -1800.0
    assert case.initial_states[-1].rx_m == 2000.0


def test_paper_case_2_varies_rz() -> None:
    case = load_scenario().case(2)
    np.testing.assert_allclose(_column(case, "rz_m"), np.arange(1520.0, 1901.0, 20.0))
    assert set(_column(case, "rx_m")) == {-2000.0}
    assert set(_column(case, "vx_m_s")) == {100.0}
    assert set(_column(case, "vz_m_s")) == {-75.0}


def test_paper_case_3_varies_vx() -> None:
    case = load_scenario().case(3)
    np.testing.assert_allclose(_column(case, "vx_m_s"), np.arange(0.0, 191.0, 10.0))
    assert case.initial_states[-1].vx_m_s == 190.0
    assert set(_column(case, "rx_m")) == {1000.0}
    assert set(_column(case, "rz_m")) == {1500.0}
    assert set(_column(case, "vz_m_s")) == {-75.0}


def test_paper_vehicle_mission_disturbance() -> None:
    s = load_scenario()
    v, m, d = s.vehicle, s.mission, s.disturbance
    assert (v.wet_mass_kg, v.propellant_kg, v.isp_s) == (56000.0, 16000.0, 360.0)
    assert v.dry_mass_kg == 40000.0
    assert v.exhaust_velocity_m_s == pytest.approx(9.807 * 360.0)
    assert (v.fx_max_n, v.fz_max_n) == (2.0e6, 0.5e6)
    assert (m.tf_s, m.zf_m, m.dt_s, m.substeps) == (50.0, 0.5, 0.1, 10)
    assert m.steps == 500
    assert m.glide_slope_rad == pytest.approx(math.pi / 3)
    assert m.gravity_m_s2 == pytest.approx(3.7114)
    assert (d.amplitude_m_s2, d.frequency_rad_s, d.sigma_m_s2) == (0.5, 0.2, 0.1)
    off = d.off
    assert (off.amplitude_m_s2, off.sigma_m_s2) == (0.0, 0.0)


def test_unknown_case_id() -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario().case(4)
    assert info.value.field == "cases"


# ---------------------------------------------------------------------------------------------
# Bad files
# ---------------------------------------------------------------------------------------------

BASE = (
    PAPER_VEHICLE_AND_MISSION
    + """\
dt_s = 0.1
substeps = 10

[disturbance]
amplitude_m_s2 = 0.5
frequency_rad_s = 0.2
sigma_m_s2 = 0.1

[[cases]]
id = 1
name = "one"

[cases.grid]
rx_m = { start = -200.0, stop = 200.0, step = 100.0 }
rz_m = 1500.0
vx_m_s = 100.0
vz_m_s = -75.0
"""
)


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old  # guard against a no-op edit
    return text.replace(old, new, 1)


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def test_base_file_is_valid(tmp_path: Path) -> None:
    scenario = load_scenario(_write(tmp_path, BASE))
    assert [ic.rx_m for ic in scenario.case(1).initial_states] == [
        -200.0,
        -100.0,
        0.0,
        100.0,
        200.0,
    ]


BAD_FILES = {
    "unknown-vehicle-key": (
        _edit(BASE, "isp_s = 360.0\n", "isp_s = 360.0\nthrust_n = 1.0\n"),
        "vehicle.thrust_n",
    ),
    "missing-isp": (_edit(BASE, "isp_s = 360.0\n", ""), "vehicle.isp_s"),
    "negative-isp": (_edit(BASE, "isp_s = 360.0", "isp_s = -360.0"), "vehicle.isp_s"),
    "zero-isp": (_edit(BASE, "isp_s = 360.0", "isp_s = 0.0"), "vehicle.isp_s"),
    "string-isp": (_edit(BASE, "isp_s = 360.0", 'isp_s = "360"'), "vehicle.isp_s"),
    "bool-isp": (_edit(BASE, "isp_s = 360.0", "isp_s = true"), "vehicle.isp_s"),
    "nan-isp": (_edit(BASE, "isp_s = 360.0", "isp_s = nan"), "vehicle.isp_s"),
    "propellant-equals-wet": (
        _edit(BASE, "propellant_kg = 16000.0", "propellant_kg = 56000.0"),
        "vehicle.propellant_kg",
    ),
    "propellant-above-wet": (
        _edit(BASE, "propellant_kg = 16000.0", "propellant_kg = 60000.0"),
        "vehicle.propellant_kg",
    ),
    "glide-slope-95": (
        _edit(BASE, "glide_slope_deg = 60.0", "glide_slope_deg = 95.0"),
        "mission.glide_slope_deg",
    ),
    "glide-slope-90": (
        _edit(BASE, "glide_slope_deg = 60.0", "glide_slope_deg = 90.0"),
        "mission.glide_slope_deg",
    ),
    "tf-not-multiple-of-dt": (_edit(BASE, "tf_s = 50.0", "tf_s = 50.05"), "mission.dt_s"),
    "dt-not-dividing-tf": (_edit(BASE, "dt_s = 0.1", "dt_s = 0.3"), "mission.dt_s"),
    "float-substeps": (_edit(BASE, "substeps = 10", "substeps = 10.0"), "mission.substeps"),
    "negative-sigma": (
        _edit(BASE, "sigma_m_s2 = 0.1", "sigma_m_s2 = -0.1"),
        "disturbance.sigma_m_s2",
    ),
    "unknown-grid-axis": (
        _edit(BASE, "vz_m_s = -75.0\n", "vz_m_s = -75.0\nmass_kg = 1.0\n"),
        "cases[0].grid.mass_kg",
    ),
    "missing-grid-axis": (_edit(BASE, "vz_m_s = -75.0\n", ""), "cases[0].grid.vz_m_s"),
    "bad-range-key": (
        _edit(BASE, "step = 100.0 }", "step = 100.0, count = 3 }"),
        "cases[0].grid.rx_m.count",
    ),
    "empty-case-list": (
        BASE.split("[vehicle]")[0] + "cases = []\n" + BASE.split("[[cases]]")[0],
        "cases",
    ),
    "case-without-states": (
        BASE.split("[[cases]]")[0] + "[[cases]]\nid = 1\ninitial_states = []\n",
        "cases[0]",
    ),
    "missing-cases": (BASE.split("[[cases]]")[0], "cases"),
    "unknown-section": (BASE + "\n[extra]\nx = 1\n", "extra"),
    "missing-mission-section": (
        _edit(BASE, BASE[BASE.index("[mission]") : BASE.index("[disturbance]")], ""),
        "mission",
    ),
    "duplicate-case-ids": (BASE + BASE[BASE.index("[[cases]]") :], "cases"),
    "huge-thrust": (_edit(BASE, "fx_max_n = 2.0e6", "fx_max_n = 1e300"), "vehicle.fx_max_n"),
    "huge-negative-target": (
        _edit(BASE, "zf_m = 0.5\n", "zf_m = 0.5\ntarget_x_m = -1e10\n"),
        "mission.target_x_m",
    ),
    "huge-disturbance": (
        _edit(BASE, "amplitude_m_s2 = 0.5", "amplitude_m_s2 = 1e12"),
        "disturbance.amplitude_m_s2",
    ),
    "nan-in-a-grid-list": (
        _edit(BASE, "rz_m = 1500.0", "rz_m = [1500.0, nan]"),
        "cases[0].grid.rz_m[1]",
    ),
    "huge-grid-value": (_edit(BASE, "rz_m = 1500.0", "rz_m = 1e20"), "cases[0].grid.rz_m"),
    "tiny-wet-mass": (
        _edit(
            _edit(BASE, "wet_mass_kg = 56000.0", "wet_mass_kg = 1e-300"),
            "propellant_kg = 16000.0",
            "propellant_kg = 1e-301",
        ),
        "vehicle.wet_mass_kg",
    ),
    "tiny-tf": (
        _edit(_edit(BASE, "tf_s = 50.0", "tf_s = 1e-12"), "dt_s = 0.1", "dt_s = 1e-13"),
        "mission.tf_s",
    ),
    "too-many-samples": (_edit(BASE, "dt_s = 0.1", "dt_s = 1e-5"), "mission.dt_s"),
    "too-short-dt": (
        _edit(_edit(BASE, "tf_s = 50.0", "tf_s = 0.5"), "dt_s = 0.1", "dt_s = 5e-4"),
        "mission.dt_s",
    ),
    "too-many-descent-substeps": (
        _edit(_edit(BASE, "dt_s = 0.1", "dt_s = 0.01"), "substeps = 10", "substeps = 1000"),
        "mission.substeps",
    ),
    "too-many-states-over-cases": (  # 6000 + 6000 initial states
        (BASE + "[[cases]]" + _edit(BASE.split("[[cases]]")[1], "id = 1", "id = 2")).replace(
            "rz_m = 1500.0", "rz_m = { start = 1.0, stop = 1200.0, step = 1.0 }"
        ),
        "cases[1].grid",
    ),
    "too-many-scenario-samples": (
        _edit(
            _edit(_edit(BASE, "tf_s = 50.0", "tf_s = 100.0"), "dt_s = 0.1", "dt_s = 0.001"),
            "step = 100.0 }",
            "step = 10.0 }",
        ),
        "cases",
    ),
    "too-many-substeps": (_edit(BASE, "substeps = 10", "substeps = 100000"), "mission.substeps"),
    "zero-substeps": (_edit(BASE, "substeps = 10", "substeps = 0"), "mission.substeps"),
    "too-long-range": (_edit(BASE, "step = 100.0 }", "step = 1e-6 }"), "cases[0].grid.rx_m"),
    "too-large-grid": (
        _edit(
            _edit(BASE, "rz_m = 1500.0", "rz_m = { start = 1.0, stop = 1000.0, step = 1.0 }"),
            "vx_m_s = 100.0",
            "vx_m_s = { start = 1.0, stop = 100.0, step = 1.0 }",
        ),
        "cases[0].grid",
    ),
    "initial-states-not-an-array": (
        BASE.split("[[cases]]")[0] + "[[cases]]\nid = 1\ninitial_states = 1\n",
        "cases[0].initial_states",
    ),
    "bad-initial-state-key": (
        BASE
        + "\n[[cases]]\nid = 2\ninitial_states = [\n"
        + "  { rx_m = 1.0, rz_m = 2.0, vx_m_s = 0.0, vz_m_s = 0.0, m = 1.0 },\n]\n",
        "cases[1].initial_states[0].m",
    ),
}


@pytest.mark.parametrize(("text", "field"), list(BAD_FILES.values()), ids=list(BAD_FILES))
def test_bad_file_names_the_field(tmp_path: Path, text: str, field: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    err = info.value
    assert err.field == field
    assert err.source == str(path)
    assert field in str(err)
    assert isinstance(err, ValueError)
    assert isinstance(err, PdgError)


def test_nonexistent_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.toml"
    with pytest.raises(ConfigError) as info:
        load_scenario(missing)
    assert info.value.field == "file"
    assert info.value.source == str(missing)


def test_unreadable_file_directory(tmp_path: Path) -> None:
    """A directory cannot be read as a file (works even when the tests run as root)."""
    with pytest.raises(ConfigError) as info:
        load_scenario(tmp_path)
    assert info.value.field == "file"


def test_toml_syntax_error(tmp_path: Path) -> None:
    path = _write(tmp_path, _edit(BASE, "isp_s = 360.0", "isp_s = = 360.0"))
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert info.value.field == "toml"
    assert info.value.source == str(path)


def test_explicit_initial_states_load(tmp_path: Path) -> None:
    text = BASE.split("[disturbance]")[0] + (
        "[[cases]]\n"
        "id = 7\n"
        'name = "user"\n'
        "initial_states = [\n"
        "  { rx_m = 10.0, rz_m = 900.0, vx_m_s = -5.0, vz_m_s = -40.0 },\n"
        "  { rx_m = -30, rz_m = 1200, vx_m_s = 0, vz_m_s = -60 },\n"
        "]\n"
    )
    scenario = load_scenario(_write(tmp_path, text))
    assert [c.id for c in scenario.cases] == [7]
    case = scenario.case(7)
    assert case.name == "user"
    states = [(s.rx_m, s.rz_m, s.vx_m_s, s.vz_m_s) for s in case.initial_states]
    assert states == [(10.0, 900.0, -5.0, -40.0), (-30.0, 1200.0, 0.0, -60.0)]
    assert all(isinstance(s.rx_m, float) for s in case.initial_states)
    # no [disturbance] table: the documented defaults apply
    d = scenario.disturbance
    assert (d.amplitude_m_s2, d.frequency_rad_s, d.sigma_m_s2) == (0.5, 0.2, 0.1)


def test_grid_and_explicit_states_combine(tmp_path: Path) -> None:
    text = _edit(
        BASE,
        'name = "one"\n',
        'name = "one"\ninitial_states = [{ rx_m = 5.0, rz_m = 6.0, vx_m_s = 7.0, vz_m_s = 8.0 }]\n',
    )
    states = load_scenario(_write(tmp_path, text)).case(1).initial_states
    assert len(states) == 6
    assert (states[-1].rx_m, states[-1].vz_m_s) == (5.0, 8.0)


def test_grid_list_axis_is_cartesian(tmp_path: Path) -> None:
    text = _edit(BASE, "rz_m = 1500.0\n", "rz_m = [1000.0, 1500.0]\n")
    states = load_scenario(_write(tmp_path, text)).case(1).initial_states
    assert len(states) == 10
    assert {(s.rx_m, s.rz_m) for s in states} == {
        (x, z) for x in (-200.0, -100.0, 0.0, 100.0, 200.0) for z in (1000.0, 1500.0)
    }


def test_the_bounds_themselves_are_accepted(tmp_path: Path) -> None:
    """Values at the bounds load: the limits are inclusive and reach far past the paper."""
    text = _edit(BASE, "fx_max_n = 2.0e6", f"fx_max_n = {MAX_MAGNITUDE!r}")
    text = _edit(text, "zf_m = 0.5\n", f"zf_m = 0.5\ntarget_x_m = {-MAX_MAGNITUDE!r}\n")
    text = _edit(text, "sigma_m_s2 = 0.1", f"sigma_m_s2 = {MIN_POSITIVE!r}")
    text = _edit(text, "substeps = 10", f"substeps = {MAX_DESCENT_SUBSTEPS // MAX_STEPS}")
    text = _edit(text, "tf_s = 50.0", f"tf_s = {MIN_DT_S * MAX_STEPS!r}")
    text = _edit(text, "dt_s = 0.1", f"dt_s = {MIN_DT_S!r}")
    text = _edit(text, "isp_s = 360.0", f"isp_s = {MIN_POSITIVE!r}")
    scenario = load_scenario(_write(tmp_path, text))
    assert scenario.vehicle.fx_max_n == MAX_MAGNITUDE
    assert scenario.mission.target_x_m == -MAX_MAGNITUDE
    assert scenario.mission.dt_s == MIN_DT_S
    assert scenario.mission.steps == MAX_STEPS
    assert scenario.mission.steps * scenario.mission.substeps == MAX_DESCENT_SUBSTEPS
    assert scenario.vehicle.isp_s == MIN_POSITIVE
    per_sample = _edit(BASE, "substeps = 10", f"substeps = {MAX_SUBSTEPS}")
    per_sample = _edit(
        per_sample, "dt_s = 0.1", f"dt_s = {50.0 * MAX_SUBSTEPS / MAX_DESCENT_SUBSTEPS!r}"
    )
    assert load_scenario(_write(tmp_path, per_sample)).mission.substeps == MAX_SUBSTEPS
    tf_s = MAX_SCENARIO_SAMPLES / MAX_INITIAL_STATES / 10  # dt_s = 0.1
    rz = f"rz_m = {{ start = 1.0, stop = {MAX_INITIAL_STATES / 10}, step = 1.0 }}"
    two_cases = BASE + "[[cases]]" + _edit(BASE.split("[[cases]]")[1], "id = 1", "id = 2")
    two_cases = _edit(two_cases.replace("rz_m = 1500.0", rz), "tf_s = 50.0", f"tf_s = {tf_s!r}")
    scenario = load_scenario(_write(tmp_path, two_cases))
    states = sum(len(c.initial_states) for c in scenario.cases)
    assert states == MAX_INITIAL_STATES
    assert states * scenario.mission.steps == MAX_SCENARIO_SAMPLES


# ---------------------------------------------------------------------------------------------
# The landing site
# ---------------------------------------------------------------------------------------------

ONE_IC = (
    "\n[[cases]]\ninitial_states = [{ rx_m = 0.0, rz_m = 1500.0, vx_m_s = 0.0, vz_m_s = -75.0 }]\n"
)


def test_the_paper_scenario_lands_at_jezero_on_mars() -> None:
    site = load_scenario().site
    assert (site.latitude_deg, site.longitude_deg, site.altitude_m) == (18.4447, 77.4508, -2569.0)
    assert site.planet_radius_m == 3_389_500.0


def test_a_scenario_without_a_site_gets_the_default(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(PAPER_VEHICLE_AND_MISSION + ONE_IC)
    assert load_scenario(path).site == LandingSite()


@pytest.mark.parametrize(
    ("site", "field"),
    [
        ("latitude_deg = 91.0", "site.latitude_deg"),
        ("longitude_deg = -180.5", "site.longitude_deg"),
        ("planet_radius_m = 0.0", "site.planet_radius_m"),
        ("altitude_m = 'high'", "site.altitude_m"),
        ("heading_deg = 3.0", "site.heading_deg"),
    ],
)
def test_a_bad_site_names_its_field(tmp_path: Path, site: str, field: str) -> None:
    path = tmp_path / "s.toml"
    path.write_text(PAPER_VEHICLE_AND_MISSION + f"\n[site]\n{site}\n" + ONE_IC)
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    assert err.value.field == field


def test_the_map_wraps_downrange_onto_the_meridian() -> None:
    site = LandingSite(10.0, 20.0, -100.0, 1000.0)
    eighth = geodetic_of(site, math.pi / 4 * 1000.0, 50.0)  # an eighth of a great circle
    assert eighth.latitude_deg == pytest.approx(55.0)
    assert (eighth.longitude_deg, eighth.altitude_m) == (20.0, -50.0)
