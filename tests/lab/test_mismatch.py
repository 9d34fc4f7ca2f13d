"""``pdg lab mismatch``: the suite as data, the verdict rule, the comparison of adaptive against
frozen, and a tiny run whose page and JSON agree with its records."""

from __future__ import annotations

import json
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any

import pytest

from lab.families import CampaignSettings
from lab.mismatch import (
    ADAPTIVE_BETTER,
    ALL_FAMILIES,
    CASES,
    FROZEN_BETTER,
    NO_DIFFERENCE,
    SUITE,
    MismatchConfig,
    Variant,
    case_row,
    compare,
    fly_mismatch,
    mismatch_document,
    run,
    variants,
    verdict,
)
from pdg_errors import ConfigError
from sim_vehicle.scenario import load_scenario

PAPER = Path(str(resources.files("sim_vehicle").joinpath("scenarios/paper.toml")))


@pytest.mark.parametrize(
    ("adaptive", "frozen", "fuel", "expected"),
    [
        (10, 9, 5.0, ADAPTIVE_BETTER),  # more landings wins, whatever the fuel
        (9, 10, -5.0, FROZEN_BETTER),
        (10, 10, -1.0, ADAPTIVE_BETTER),  # as many, 1 % less fuel
        (10, 10, -0.99, NO_DIFFERENCE),
        (10, 10, 1.0, FROZEN_BETTER),
        (10, 10, 0.5, NO_DIFFERENCE),
        (10, 10, None, NO_DIFFERENCE),  # no draw both landed
        (0, 0, None, NO_DIFFERENCE),
    ],
)
def test_verdict_rule(adaptive: int, frozen: int, fuel: float | None, expected: str) -> None:
    assert verdict(adaptive, frozen, fuel) == expected


def _record(seed: int, draw: int, landed: bool, fuel: float, **extra: Any) -> dict[str, Any]:
    return {"seed": seed, "draw": draw, "landed": landed, "fuel_kg": fuel, **extra}


def test_compare_pairs_draws_and_takes_the_median_over_both_landed() -> None:
    adaptive = [
        _record(0, 0, True, 98.0),
        _record(0, 1, True, 99.0),
        _record(0, 2, True, 50.0),  # frozen crashed here: no fuel pair
        _record(1, 0, True, 101.0),
    ]
    frozen = [
        _record(1, 0, True, 100.0),  # order does not matter: matched by seed and draw
        _record(0, 2, False, 10.0),
        _record(0, 1, True, 100.0),
        _record(0, 0, True, 100.0),
    ]
    c = compare(adaptive, frozen)
    assert c["adaptive_landed"] == 4
    assert c["frozen_landed"] == 3
    assert c["landed_difference"] == 1
    assert c["both_landed"] == 3
    assert c["median_fuel_difference_pct"] == pytest.approx(-1.0)
    assert c["verdict"] == ADAPTIVE_BETTER
    assert compare(frozen, frozen)["verdict"] == NO_DIFFERENCE


def test_case_row_counts_all_draws_and_certified_ones() -> None:
    records = [
        _record(
            0, 0, True, 1.0, feasible=True, crashed=False, cone_violated=False, fuel_ratio=1.02
        ),
        _record(
            0, 1, True, 1.0, feasible=False, crashed=False, cone_violated=False, fuel_ratio=None
        ),
        _record(0, 2, False, 1.0, feasible=True, crashed=True, cone_violated=True, fuel_ratio=0.9),
    ]
    row = case_row(records)
    assert (row["draws"], row["certified"]) == (3, 2)
    assert (row["landed"], row["landed_certified"]) == (2, 1)
    assert (row["crashed"], row["cone_violated"]) == (1, 1)
    assert row["fuel_ratio_p50"] == pytest.approx(1.02)  # the crashed draw's ratio is left out


def test_the_suite_as_truths() -> None:
    scenario = load_scenario(PAPER)
    isp = scenario.vehicle.isp_s
    expected = {
        "thrust-0.85": {"thrust_scale": 0.85},
        "thrust-0.90": {"thrust_scale": 0.90},
        "lag-0.1": {"thrust_lag_s": 0.1},
        "lag-0.3": {"thrust_lag_s": 0.3},
        "isp-0.9": {"isp_s": 0.9 * isp},
        "bias-z-down-0.3": {"bias_z_m_s2": -0.3},
        "bias-x-0.2": {"bias_x_m_s2": 0.2},
        "combined": {
            "thrust_scale": 0.9, "thrust_lag_s": 0.2, "isp_s": 0.9 * isp, "bias_z_m_s2": -0.2
        },
        "none": {},
    }  # fmt: skip
    assert set(CASES) == set(expected)
    assert SUITE[0].name == "none"
    for name, given in expected.items():
        truth = CASES[name].truth(scenario)
        for field_name, value in given.items():
            assert getattr(truth, field_name) == pytest.approx(value), (name, field_name)
        flown = replace(scenario, truth=truth)
        assert flown.vehicle == scenario.vehicle  # the announcement is untouched
        assert flown.plant_vehicle.isp_s == pytest.approx(given.get("isp_s", isp))


def test_variants_fly_the_adaptive_laws_twice() -> None:
    flown = variants(("critic-cone", "zemzev-cone", "critic"))
    assert [v.label for v in flown] == [
        "critic-cone adaptive", "critic-cone frozen", "zemzev-cone", "critic adaptive",
        "critic frozen",
    ]  # fmt: skip
    assert Variant("critic", False).params == {"adapt": False}
    assert Variant("convex").params == {}
    with pytest.raises(ConfigError, match="cases"):
        MismatchConfig(cases=("nope",))
    with pytest.raises(ConfigError, match="laws"):
        MismatchConfig(laws=())


@pytest.mark.timeout(60)
def test_a_tiny_run_writes_a_page_and_json_that_agree_with_the_records(tmp_path: Path) -> None:
    settings = CampaignSettings(
        draws=2, seeds=(0,), workers=1, cache_dir=tmp_path / "refs", quiet=True
    )
    config = MismatchConfig(
        out_dir=tmp_path / "out",
        scenarios=(PAPER,),
        laws=("critic-cone", "zemzev-cone"),
        cases=("none", "combined"),
        settings=settings,
    )
    assert run(config) == 0
    document = json.loads((tmp_path / "out" / "mismatch.json").read_text())
    page = (tmp_path / "out" / "mismatch.md").read_text()
    assert (tmp_path / "out" / "figures" / "mismatch.png").stat().st_size > 0
    assert [c["name"] for c in document["suite"]] == ["none", "combined"]
    assert document["suite"][1]["truth"]["paper"]["thrust_lag_s"] == 0.2
    labels = ["critic-cone adaptive", "critic-cone frozen", "zemzev-cone"]
    assert [v["label"] for v in document["settings"]["variants"]] == labels
    assert len(document["campaigns"]) == 2 * 3
    # flown again from the cache: the same rows and comparisons
    result = fly_mismatch(config)
    again = mismatch_document(config, result)
    assert again["rows"] == document["rows"]
    assert again["comparisons"] == document["comparisons"]
    for case in ("none", "combined"):
        adaptive = result.records[(case, "paper", "critic-cone adaptive", 0)]
        frozen = result.records[(case, "paper", "critic-cone frozen", 0)]
        c = next(
            c
            for c in document["comparisons"]
            if (c["case"], c["family"], c["law"]) == (case, ALL_FAMILIES, "critic-cone")
        )
        assert c["adaptive_landed"] == sum(bool(r["landed"]) for r in adaptive)
        assert c["frozen_landed"] == sum(bool(r["landed"]) for r in frozen)
        row = f"| {case} | {CASES[case].describe()} | critic-cone | {c['adaptive_landed']}/2 |"
        assert row in page
        assert f"## {case}: {CASES[case].describe()}" in page
