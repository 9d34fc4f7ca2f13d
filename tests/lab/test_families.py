"""``pdg lab families``: the tables agree with the campaigns' records; ``--no-disturbance``
flies the same draws; campaigns sharing one pool give the records of one process."""

from __future__ import annotations

import json
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any

import pytest

from lab.families import (
    DISTURBANCE_SETTINGS,
    KEPT_FIELDS,
    CampaignSettings,
    FamiliesConfig,
    Flight,
    Flyer,
    load_families,
    run,
    shipped_families,
    table_row,
)
from pdg.cli import build_parser
from pdg_errors import ConfigError
from sim_vehicle.campaign import WALL_FIELDS, CampaignConfig, fly_campaign, summarise
from sim_vehicle.scenario import Truth, load_scenario
from tests.pdg_command import pdg

SCENARIOS = resources.files("sim_vehicle").joinpath("scenarios")
GFOLD = Path(str(SCENARIOS.joinpath("gfold_light.toml")))
DRAW_FIELDS = (
    "rx0_m",
    "rz0_m",
    "vx0_m_s",
    "vz0_m_s",
    "wet_mass_kg",
    "isp_s",
    "fx_max_n",
    "fz_max_n",
)


def without_walls(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in WALL_FIELDS} for r in records]


def test_the_shipped_families_are_every_scenario_file() -> None:
    names = [f.name for f in shipped_families()]
    shipped = sorted(
        e.name.removesuffix(".toml") for e in SCENARIOS.iterdir() if e.name.endswith(".toml")
    )
    assert names == shipped
    assert {"paper", "gfold_light", "heavy_low_twr", "steep_short", "lunar_high_twr"} <= set(names)
    assert [f.name for f in load_families(())] == names
    with pytest.raises(ConfigError, match="scenarios"):
        load_families((GFOLD, GFOLD))


@pytest.mark.timeout(60)
def test_a_tiny_run_writes_tables_that_agree_with_the_records(tmp_path: Path) -> None:
    settings = CampaignSettings(
        draws=2, seeds=(0,), workers=1, cache_dir=tmp_path / "refs", quiet=True
    )
    config = FamiliesConfig(
        out_dir=tmp_path / "out", scenarios=(GFOLD,), laws=("zemzev-cone",), settings=settings
    )
    assert run(config) == 0
    document = json.loads((tmp_path / "out" / "families.json").read_text())
    page = (tmp_path / "out" / "families.md").read_text()
    assert document["settings"]["laws"] == ["zemzev-cone"]
    assert document["settings"]["seeds"] == [0]
    assert document["settings"]["disturbance"] == ["off", "on"]
    assert list(document["families"]) == ["gfold_light"]
    assert len(document["campaigns"]) == 2
    assert len(document["pooled"]) == 2
    assert (tmp_path / "out" / "figures" / "families_gfold_light_fuel_ratio.png").stat().st_size > 0
    assert "figures/families_gfold_light_fuel_ratio.png" in page
    scenario = load_scenario(GFOLD)
    for disturbance in DISTURBANCE_SETTINGS:
        # the same campaign flown again (its references from the cache): the same numbers
        campaign = CampaignConfig(
            law="zemzev-cone",
            draws=2,
            seed=0,
            workers=1,
            cache_dir=tmp_path / "refs",
            disturbance=disturbance,
        )
        records = fly_campaign(campaign, scenario).records
        expected = summarise(records)
        pooled = next(p for p in document["pooled"] if p["disturbance"] is disturbance)
        assert pooled["seed"] == [0]
        for name in (
            "draws",
            "feasible",
            "landed",
            "crashed",
            "cone_violated",
            "uncertified",
            "infeasible",
        ):
            assert pooled[name] == expected[name], name
        assert pooled["fuel_ratio"] == expected["fuel_ratio"]
        assert pooled["min_glide_slope_margin_m"] == expected["min_glide_slope_margin_m"]
        assert table_row("zemzev-cone", disturbance, pooled) in page
        landed = sum(bool(r["landed"]) for r in records if r["feasible"])
        certified = sum(bool(r["feasible"]) for r in records)
        assert f"| {landed}/{certified} |" in table_row("zemzev-cone", disturbance, pooled)


@pytest.mark.timeout(60)
def test_no_disturbance_flies_the_same_draws_with_the_truth_bias_kept() -> None:
    scenario = load_scenario(GFOLD)
    config = CampaignConfig(law="zemzev-cone", draws=3, seed=4, workers=1, reference=False)
    on = fly_campaign(config, scenario).records
    off = fly_campaign(replace(config, disturbance=False), scenario).records
    for a, b in zip(on, off, strict=True):
        assert [a[k] for k in DRAW_FIELDS] == [b[k] for k in DRAW_FIELDS]
        assert b["amplitude_m_s2"] == 0.0
        assert b["sigma_m_s2"] == 0.0
    assert any(r["amplitude_m_s2"] > 0.0 for r in on)
    assert [r["fuel_kg"] for r in on] != [r["fuel_kg"] for r in off]
    biased = replace(scenario, truth=Truth(bias_z_m_s2=-0.3))
    off_biased = fly_campaign(replace(config, disturbance=False), biased).records
    assert [r["fuel_kg"] for r in off_biased] != [r["fuel_kg"] for r in off]  # the bias is flown


@pytest.mark.timeout(60)
def test_the_command_records_the_disturbance_setting() -> None:
    done = pdg(
        "campaign", "--law", "zemzev-cone", "--draws", "2", "--workers", "1", "--no-reference",
        "--no-disturbance", "--law-params", "{}", "--scenario", str(GFOLD), "--json", "-",
        "--quiet", timeout=50,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    document = json.loads(done.stdout)
    assert document["summary"]["disturbance"] is False
    assert "disturbance off" in done.stderr
    assert all(r["amplitude_m_s2"] == 0.0 and r["sigma_m_s2"] == 0.0 for r in document["records"])


@pytest.mark.timeout(90)
def test_campaigns_sharing_a_pool_give_the_records_of_one_process(tmp_path: Path) -> None:
    scenario = load_scenario(GFOLD)
    flights = [
        Flight("gfold_light", scenario, law, 1, False) for law in ("zemzev-cone", "critic-cone")
    ]
    alone = CampaignSettings(draws=3, seeds=(1,), workers=1, cache_dir=tmp_path, quiet=True)
    with Flyer(alone, None) as flyer:
        expected = [flyer.fly(f) for f in flights]
    with Flyer(replace(alone, workers=2), None) as flyer:
        assert flyer.executor is not None
        shared = [flyer.fly(f) for f in flights]
    assert [without_walls(r) for r in shared] == [without_walls(r) for r in expected]
    assert set(expected[0][0]) == set(KEPT_FIELDS)


def test_bad_settings_name_the_field() -> None:
    with pytest.raises(ConfigError, match="seeds"):
        CampaignSettings(seeds=())
    with pytest.raises(ConfigError, match="seeds"):
        CampaignSettings(seeds=(0, -1))
    with pytest.raises(ConfigError, match="draws"):
        CampaignSettings(draws=0)
    with pytest.raises(ConfigError, match="laws"):
        FamiliesConfig(laws=("nope",))
    with pytest.raises(ConfigError, match="law_params"):
        CampaignConfig(law="zemzev-cone", law_params={"nope": 1})


def test_the_command_line_builds_the_config() -> None:
    args = build_parser().parse_args(
        ["lab", "families", "--laws", "zemzev-cone,convex", "--seeds", "2,3", "--draws", "7",
         "--scenarios", f"{GFOLD},{GFOLD}", "--no-cache"]
    )  # fmt: skip
    assert args.laws == ("zemzev-cone", "convex")
    assert args.seeds == (2, 3)
    assert args.draws == 7
    assert args.scenarios == (GFOLD, GFOLD)
    assert args.no_cache
    defaults = build_parser().parse_args(["lab", "families"])
    assert defaults.laws == ("critic-cone", "convex", "zemzev-cone")
    assert defaults.seeds == (0, 1, 2, 3, 4)
