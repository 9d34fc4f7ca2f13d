"""Monte Carlo campaigns: reproducible dispersions, records, the summary, and the command."""

from __future__ import annotations

import json
import math
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pdg_errors import ConfigError
from sim_vehicle.campaign import (
    CampaignConfig,
    run_campaign,
    solve_draw_reference,
    summarise,
    wilson_interval,
)
from sim_vehicle.dispersion import Dispersion, dispersion_rng, draw
from sim_vehicle.outcome import Outcome
from sim_vehicle.scenario import InitialState, load_scenario
from tests.pdg_command import pdg

BASE = load_scenario()
PARAMETERS = (
    "rx0_m", "rz0_m", "vx0_m_s", "vz0_m_s", "wet_mass_kg", "isp_s", "fx_max_n", "fz_max_n",
    "amplitude_m_s2", "sigma_m_s2",
)  # fmt: skip
REQUIRED_FIELDS = {
    "draw", "law", "seed", *PARAMETERS, *(f.name for f in fields(Outcome)), "wall_s",
    "feasible", "reference_status", "reference_fuel_kg", "fuel_ratio",
    "reference_solver_status", "reference_slack_max_m_s2", "reference_open_loop_miss_m",
    "reference_open_loop_speed_m_s", "reference_open_loop_min_cone_margin_m",
}  # fmt: skip
PAPER_IC = Dispersion(  # case 3's IC at vx0 = 100 m/s, vehicle and disturbance dispersed
    rx0_range_m=(1000.0, 1000.0),
    rz0_range_m=(1500.0, 1500.0),
    vx0_range_m_s=(100.0, 100.0),
    vz0_range_m_s=(-75.0, -75.0),
)
IMPOSSIBLE = Dispersion(  # far outside the cone, low and falling fast: no descent can land
    rx0_range_m=(3000.0, 3000.0),
    rz0_range_m=(200.0, 200.0),
    vx0_range_m_s=(0.0, 0.0),
    vz0_range_m_s=(-150.0, -150.0),
)


def within(value: float, low: float, high: float) -> bool:
    """low <= value <= high, give or take float32 rounding (relative 1e-7)."""
    return low - 1e-7 * max(1.0, abs(low)) <= value <= high + 1e-7 * max(1.0, abs(high))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), index=st.integers(0, 10**6))
def test_draws_are_reproducible_and_inside_the_bounds(seed: int, index: int) -> None:
    spec = Dispersion()
    d = draw(spec, BASE, dispersion_rng(seed, index))
    assert draw(spec, BASE, dispersion_rng(seed, index)) == d
    p = d.parameters()
    v = BASE.vehicle
    assert within(p["rx0_m"], *spec.rx0_range_m)
    assert within(p["rz0_m"], *spec.rz0_range_m)
    assert within(p["vx0_m_s"], *spec.vx0_range_m_s)
    assert within(p["vz0_m_s"], *spec.vz0_range_m_s)
    assert within(p["amplitude_m_s2"], *spec.amplitude_range_m_s2)
    assert within(p["sigma_m_s2"], *spec.sigma_range_m_s2)
    for name, base_value, fraction in (
        ("wet_mass_kg", v.wet_mass_kg, spec.wet_mass_fraction),
        ("isp_s", v.isp_s, spec.isp_fraction),
        ("fx_max_n", v.fx_max_n, spec.fx_max_fraction),
        ("fz_max_n", v.fz_max_n, spec.fz_max_fraction),
    ):
        assert within(p[name], base_value * (1 - fraction), base_value * (1 + fraction)), name
    # only propellant changes with the mass; the frequency is the base scenario's
    assert d.vehicle.dry_mass_kg == pytest.approx(v.dry_mass_kg)
    assert d.disturbance.frequency_rad_s == BASE.disturbance.frequency_rad_s


def test_draws_differ_between_indices_and_seeds() -> None:
    spec = Dispersion()
    a = draw(spec, BASE, dispersion_rng(0, 0))
    assert draw(spec, BASE, dispersion_rng(0, 1)) != a
    assert draw(spec, BASE, dispersion_rng(1, 0)) != a


def test_zero_spread_gives_the_base_vehicle() -> None:
    spec = Dispersion(wet_mass_fraction=0, isp_fraction=0, fx_max_fraction=0, fz_max_fraction=0)
    assert draw(spec, BASE, np.random.default_rng(5)).vehicle == BASE.vehicle


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"rz0_range_m": (1900.0, 1500.0)}, "dispersion.rz0_range_m"),
        ({"isp_fraction": 1.5}, "dispersion.isp_fraction"),
        ({"sigma_range_m_s2": (-0.1, 0.1)}, "dispersion.sigma_range_m_s2"),
        ({"rz0_range_m": (-5.0, 10.0)}, "dispersion.rz0_range_m"),
    ],
)
def test_bad_spec_names_the_field(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError) as err:
        Dispersion(**kwargs)
    assert err.value.field == field


def strip_wall(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if not k.endswith("wall_s")} for r in records]


@pytest.fixture(scope="module")
def parallel_records() -> list[dict[str, Any]]:
    config = CampaignConfig(law="critic-cone", draws=6, seed=11, workers=2, reference=False)
    return run_campaign(config, BASE)


@pytest.mark.timeout(60)
def test_tiny_parallel_campaign_records_and_summary(parallel_records: list[dict[str, Any]]) -> None:
    records = parallel_records
    assert [r["draw"] for r in records] == list(range(6))
    for r in records:
        assert r.keys() >= REQUIRED_FIELDS
        assert r["law"] == "critic-cone"
        assert r["seed"] == 11
        assert r["feasible"] is None  # no reference: unknown, and counted
        assert r["fuel_ratio"] is None
        assert r["wall_s"] > 0
    s = summarise(records)
    assert s["draws"] == s["feasible"] == 6
    assert s["infeasible"] == 0
    assert s["reference"] is False
    assert s["landed"] == sum(r["landed"] for r in records)
    assert s["landed_rate"] == pytest.approx(s["landed"] / 6)
    assert s["crashed"] == sum(r["crashed"] for r in records)
    miss = s["miss_m"]
    assert miss["p50"] <= miss["p95"] <= miss["p99"] <= miss["max"]
    assert miss["max"] == max(r["miss_m"] for r in records)
    margin = s["min_glide_slope_margin_m"]
    assert margin["min"] <= margin["p1"] <= margin["p5"]
    assert s["fuel_ratio"] == {"p50": None, "p95": None, "p99": None, "max": None}


@pytest.mark.timeout(60)
def test_same_seed_gives_identical_records_whatever_the_workers(
    parallel_records: list[dict[str, Any]],
) -> None:
    config = CampaignConfig(law="critic-cone", draws=6, seed=11, workers=1, reference=False)
    assert strip_wall(run_campaign(config, BASE)) == strip_wall(parallel_records)


@pytest.mark.timeout(60)
def test_reference_marks_an_impossible_draw_infeasible_and_excludes_it() -> None:
    feasible = run_campaign(
        CampaignConfig(
            draws=2, seed=4, workers=1, reference_nodes=20, refine_nodes=60, dispersion=PAPER_IC
        ),
        BASE,
    )
    impossible = run_campaign(
        CampaignConfig(
            draws=1, seed=4, workers=1, reference_nodes=20, refine_nodes=60, dispersion=IMPOSSIBLE
        ),
        BASE,
    )
    for r in feasible:
        assert r.keys() >= REQUIRED_FIELDS
        assert r["feasible"] is True
        assert r["reference_status"] == r["reference_solver_status"] == "optimal"
        assert r["reference_slack_max_m_s2"] < 1e-6
        assert r["reference_open_loop_miss_m"] <= 1.0
        assert r["reference_open_loop_speed_m_s"] <= 1.0
        assert r["reference_fuel_kg"] > 0
        assert r["fuel_ratio"] == pytest.approx(r["fuel_kg"] / r["reference_fuel_kg"])
        assert (r["reference_nodes"], r["reference_refined"]) == (40, False)  # 20 and 40 agree
    (bad,) = impossible
    assert bad["feasible"] is False
    assert "infeasible" in bad["reference_status"]
    assert bad["reference_solver_status"] == bad["reference_status"]
    assert bad["reference_slack_max_m_s2"] is None
    assert bad["reference_open_loop_miss_m"] is None
    assert bad["reference_fuel_kg"] is None
    assert bad["fuel_ratio"] is None
    assert not bad["landed"]
    assert (bad["reference_nodes"], bad["reference_refined"]) == (60, True)  # fine-grid verdict

    s = summarise([*feasible, *impossible])
    assert s["draws"] == 3
    assert s["feasible"] == 2
    assert s["infeasible"] == 1
    assert s["uncertified"] == 0
    assert s["landed"] == sum(r["landed"] for r in feasible)  # the bad draw counts nowhere
    assert s["landed_rate"] == pytest.approx(s["landed"] / 2)
    assert s["crashed"] == sum(r["crashed"] for r in feasible)
    assert s["infeasible_crashed"] == int(bad["crashed"])
    assert s["reference_status"]["optimal"] == 2
    assert s["reference_refined"] == 1


@pytest.mark.timeout(60)
def test_reference_near_the_edge_of_feasibility_is_refined() -> None:
    # riding the cone: the optimum converges like 1/N, so 20 and 40 nodes disagree
    edge = InitialState(1700.0, 1530.0, 80.0, -80.0)
    result = solve_draw_reference(BASE, edge, 20, 60)
    assert result.certified
    assert result.nodes == 60


@pytest.mark.timeout(60)
def test_a_relaxation_that_is_not_lossless_is_refined_and_stays_uncertified() -> None:
    # past the cone's reach: every grid's optimum burns fictitious propellant
    beyond = InitialState(2190.0, 1530.0, 80.0, -80.0)
    result = solve_draw_reference(BASE, beyond, 20, 60)
    assert result.result.solved
    assert result.status == "not_lossless"
    assert result.nodes == 60
    assert result.certificate.slack_max_m_s2 > 1e6 * result.certificate.slack_tolerance_m_s2
    assert result.certificate.open_loop_miss_m > 100.0
    assert math.isnan(result.fuel_kg)


def synthetic(draw_index: int, feasible: bool | None, **outcome: Any) -> dict[str, Any]:
    record: dict[str, Any] = {
        "draw": draw_index, "law": "x", "seed": 0, "landed": True, "precise": True,
        "crashed": False, "cone_violated": False, "box_violated": False, "miss_m": 0.1,
        "touchdown_speed_m_s": 0.1, "min_glide_slope_margin_m": 1.0, "fuel_ratio": 1.1,
        "wall_s": 0.1, "feasible": feasible, "reference_wall_s": 0.01,
        "reference_refined": False,
        "reference_status": {True: "optimal", False: "infeasible", None: None}[feasible],
    }  # fmt: skip
    record.update(outcome)
    return record


def test_summary_of_synthetic_records() -> None:
    records = [synthetic(i, True, miss_m=float(i)) for i in range(100)]
    records += [synthetic(100, True, landed=False, crashed=True, min_glide_slope_margin_m=-9.0)]
    records += [synthetic(101, False, landed=False, crashed=True, miss_m=1e6, fuel_ratio=None)]
    s = summarise(records)
    assert (s["feasible"], s["infeasible"], s["landed"], s["crashed"]) == (101, 1, 100, 1)
    assert s["infeasible_crashed"] == 1
    assert s["landed_rate"] == pytest.approx(100 / 101)
    low, high = s["landed_rate_ci95"]
    assert low < 100 / 101 < high
    assert s["miss_m"]["max"] == 99.0  # the infeasible draw's miss is left out
    assert s["miss_m"]["p50"] == pytest.approx(np.percentile([*range(100), 0.1], 50))
    assert s["min_glide_slope_margin_m"]["min"] == -9.0
    assert s["reference_status"] == {"optimal": 101, "infeasible": 1}


def test_summary_with_no_feasible_draw() -> None:
    s = summarise([synthetic(0, False, landed=False)])
    assert s["feasible"] == 0
    assert s["landed_rate"] is None
    assert s["landed_rate_ci95"] is None
    assert s["miss_m"]["p50"] is None


def test_wilson_interval() -> None:
    assert wilson_interval(0, 0) is None
    low, high = wilson_interval(50, 100) or (0, 0)
    assert low == pytest.approx(0.4038, abs=1e-4)
    assert high == pytest.approx(0.5962, abs=1e-4)


@pytest.mark.timeout(90)
def test_command_writes_json_and_plots(tmp_path: Path) -> None:
    done = pdg(
        "campaign", "--draws", "2", "--workers", "1", "--seed", "2", "--no-reference",
        "--json", "-", "--plots", str(tmp_path), timeout=80,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    document = json.loads(done.stdout)  # stdout holds nothing but the JSON
    assert document["summary"]["draws"] == 2
    assert [r["draw"] for r in document["records"]] == [0, 1]
    assert document["dispersion"]["rx0_range_m"] == [-2200.0, 2200.0]
    assert "campaign: law critic-cone, seed 2" in done.stderr
    assert "p50" in done.stderr
    names = {p.name for p in tmp_path.glob("*.png")}
    assert {
        "campaign_critic-cone_miss_m.png",
        "campaign_critic-cone_touchdown_speed_m_s.png",
        "campaign_critic-cone_cone_margin.png",
        "campaign_critic-cone_initial_rx_vx.png",
    } <= names


def test_command_rejects_a_bad_draw_count() -> None:
    done = pdg("campaign", "--draws", "0", timeout=30)
    assert done.returncode == 2
    assert "draws" in done.stderr
