"""``[dispersion]``: a family's campaign envelope, read from its scenario, and its default."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pdg_errors import ConfigError
from sim_vehicle.dispersion import Dispersion, dispersion_rng, draw, envelope
from sim_vehicle.scenario import load_scenario
from tests.scenario_text import SHORT_APPROACH

pytestmark = pytest.mark.timeout(30)

TABLE = """
[dispersion]
rx0_range_m = [-100.0, 100.0]
rz0_range_m = [40.0, 60.0]
vz0_range_m_s = [-9.0, -6.0]
isp_fraction = 0.0
"""


def _file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "family.toml"
    path.write_text(text)
    return path


def test_the_paper_scenario_keeps_the_campaign_of_the_defaults() -> None:
    paper = load_scenario()
    assert paper.dispersion == Dispersion()
    assert envelope(paper) == Dispersion()


def test_a_table_gives_its_fields_and_the_defaults_the_rest(tmp_path: Path) -> None:
    scenario = load_scenario(_file(tmp_path, SHORT_APPROACH + TABLE))
    spec = envelope(scenario)
    assert spec is scenario.dispersion
    assert spec == Dispersion(
        rx0_range_m=(-100.0, 100.0),
        rz0_range_m=(40.0, 60.0),
        vz0_range_m_s=(-9.0, -6.0),
        isp_fraction=0.0,
    )
    d = draw(spec, scenario, dispersion_rng(0, 3))
    assert -100.0 <= d.initial.rx_m <= 100.0
    assert 40.0 <= d.initial.rz_m <= 60.0
    assert d.vehicle.isp_s == scenario.vehicle.isp_s


def test_without_a_table_the_envelope_is_the_bounding_box_of_the_initial_states(
    tmp_path: Path,
) -> None:
    scenario = load_scenario(_file(tmp_path, SHORT_APPROACH))
    assert scenario.dispersion is None
    spec = envelope(scenario)
    defaults = Dispersion()
    assert (spec.rx0_range_m, spec.rz0_range_m) == ((-6.0, 8.0), (50.0, 50.0))
    assert (spec.vx0_range_m_s, spec.vz0_range_m_s) == ((-1.5, 1.0), (-8.0, -7.0))
    for name in ("wet_mass_fraction", "isp_fraction", "fx_max_fraction", "fz_max_fraction"):
        assert getattr(spec, name) == getattr(defaults, name)
    assert spec.amplitude_range_m_s2 == defaults.amplitude_range_m_s2
    assert spec.sigma_range_m_s2 == defaults.sigma_range_m_s2
    rz = [draw(spec, scenario, dispersion_rng(0, i)).initial.rz_m for i in range(20)]
    np.testing.assert_array_equal(rz, 50.0)  # a zero-width axis stays put


@pytest.mark.parametrize(
    ("table", "field"),
    [
        ("rx0_range_m = [100.0, -100.0]\n", "dispersion.rx0_range_m"),
        ("rx0_range_m = [1.0, 2.0, 3.0]\n", "dispersion.rx0_range_m"),
        ("rx0_range_m = 5.0\n", "dispersion.rx0_range_m"),
        ("rz0_range_m = [-5.0, 10.0]\n", "dispersion.rz0_range_m"),
        ("vx0_range_m_s = [0.0, nan]\n", "dispersion.vx0_range_m_s[1]"),
        ("vz0_range_m_s = ['a', 1.0]\n", "dispersion.vz0_range_m_s[0]"),
        ("isp_fraction = 1.5\n", "dispersion.isp_fraction"),
        ("wet_mass_fraction = [0.1, 0.2]\n", "dispersion.wet_mass_fraction"),
        ("sigma_range_m_s2 = [-0.1, 0.1]\n", "dispersion.sigma_range_m_s2"),
        ("frequency_range_rad_s = [0.1, 0.2]\n", "dispersion.frequency_range_rad_s"),
    ],
)
def test_a_bad_field_is_named(tmp_path: Path, table: str, field: str) -> None:
    path = _file(tmp_path, SHORT_APPROACH + "\n[dispersion]\n" + table)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert info.value.field == field
    assert str(path) in str(info.value)


def test_a_dispersion_that_is_not_a_table_is_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario(_file(tmp_path, "dispersion = 1\n" + SHORT_APPROACH))
    assert info.value.field == "dispersion"
