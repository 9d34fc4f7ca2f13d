"""Certified references: lossless relaxations whose thrust lands, and the campaign's counts."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import pytest

from service.guidance.fuel_optimal import FuelOptimalResult
from sim_vehicle import reference
from sim_vehicle.campaign import FlightPart, format_summary, make_record, summarise
from sim_vehicle.certification import (
    LOSSLESS_TOLERANCE,
    NOT_LANDED,
    NOT_LOSSLESS,
    certify,
    max_thrust_acceleration_m_s2,
    slack_tolerance_m_s2,
)
from sim_vehicle.dispersion import Dispersion, dispersion_rng, draw
from sim_vehicle.reference import (
    add_fuel_ratios,
    certify_reference,
    reference_fuels,
    resimulate,
    solve_draw_reference,
    solve_reference,
)
from sim_vehicle.reference_cache import CachedReference
from sim_vehicle.scenario import InitialState, load_scenario

BASE = load_scenario()
PAPER_IC = BASE.case(2).initial_states[0]  # (-2000, 1520) m, (100, -75) m/s
NODES = 50


@pytest.fixture(scope="module")
def solved() -> FuelOptimalResult:
    return solve_reference(BASE, PAPER_IC, nodes=NODES)


@pytest.mark.timeout(60)
def test_a_lossless_paper_ic_certifies(solved: FuelOptimalResult) -> None:
    ref = certify_reference(solved, BASE, PAPER_IC)
    cert = ref.certificate
    assert ref.certified
    assert cert.status == cert.solver_status == "optimal"
    assert cert.slack_tolerance_m_s2 == pytest.approx(
        LOSSLESS_TOLERANCE * math.hypot(2.0e6, 0.5e6) / 40000.0
    )
    assert 0 <= cert.slack_max_m_s2 < 1e-2 * cert.slack_tolerance_m_s2  # with margin
    assert cert.open_loop_landed is True
    assert cert.open_loop_miss_m <= 1.0
    assert cert.open_loop_speed_m_s <= 1.0
    assert cert.open_loop_min_cone_margin_m >= -0.5
    assert ref.fuel_kg == solved.fuel_kg


@pytest.mark.timeout(60)
def test_a_large_slack_is_not_lossless_even_when_it_lands(solved: FuelOptimalResult) -> None:
    flight = resimulate(solved, BASE, PAPER_IC)
    assert flight.landed
    tolerance = slack_tolerance_m_s2(BASE.vehicle)
    at_limit = certify(replace(solved, slack_max_m_s2=tolerance), BASE.vehicle, flight)
    assert at_limit.certified
    for slack in (2.0 * tolerance, 0.1 * max_thrust_acceleration_m_s2(BASE.vehicle), math.nan):
        cert = certify(replace(solved, slack_max_m_s2=slack), BASE.vehicle, flight)
        assert cert.status == NOT_LOSSLESS
        assert not cert.certified
        assert cert.solver_status == "optimal"
        assert cert.open_loop_landed is True  # the flight is still recorded
        assert cert.open_loop_miss_m == flight.miss_m


@pytest.mark.timeout(60)
def test_a_reference_whose_open_loop_flight_misses_is_not_certified(
    solved: FuelOptimalResult,
) -> None:
    weak = replace(solved, thrust_n=0.99 * solved.thrust_n)  # 1 % short of its own plan
    ref = certify_reference(weak, BASE, PAPER_IC)
    cert = ref.certificate
    assert cert.status == NOT_LANDED
    assert cert.lossless
    assert cert.open_loop_landed is False
    assert cert.open_loop_miss_m > 1.0 or cert.open_loop_speed_m_s > 1.0
    assert math.isnan(ref.fuel_kg)


@pytest.mark.timeout(60)
def test_an_unsolved_reference_keeps_the_solver_status(solved: FuelOptimalResult) -> None:
    nan = math.nan
    infeasible = replace(solved, status="infeasible", fuel_kg=nan, slack_max_m_s2=nan)
    cert = certify(infeasible, BASE.vehicle, None)
    assert (cert.status, cert.solver_status) == ("infeasible", "infeasible")
    assert not cert.certified
    assert cert.open_loop_landed is None
    assert math.isnan(cert.slack_max_m_s2)
    assert math.isnan(cert.open_loop_miss_m)
    with pytest.raises(ValueError, match="open-loop"):
        certify(solved, BASE.vehicle, None)


@pytest.mark.timeout(60)
def test_fuel_ratios_use_certified_references_only(
    solved: FuelOptimalResult, monkeypatch: pytest.MonkeyPatch
) -> None:
    inflated = replace(solved, slack_max_m_s2=1.0)
    monkeypatch.setattr(reference, "solve_reference", lambda scenario, initial: inflated)
    fuels = reference_fuels(BASE, [(2, 0)])
    assert math.isnan(fuels[(2, 0)])
    records: list[dict[str, Any]] = [{"case": 2, "ic": 0, "fuel_kg": solved.fuel_kg}]
    add_fuel_ratios(records, fuels)
    assert math.isnan(records[0]["fuel_ratio"])
    monkeypatch.setattr(reference, "solve_reference", lambda scenario, initial: solved)
    add_fuel_ratios(records, reference_fuels(BASE, [(2, 0)]))
    assert records[0]["fuel_ratio"] == pytest.approx(1.0)


@pytest.mark.timeout(60)
def test_an_uncertified_check_grid_is_refined() -> None:
    # riding the cone: 20 and 40 nodes agree on the fuel, but at 40 the thrust cuts the cone
    # between nodes by more than the landed tolerance; 60 nodes land
    edge = InitialState(1500.0, 1530.0, 80.0, -80.0)
    coarse = solve_reference(BASE, edge, nodes=20)
    check = certify_reference(solve_reference(BASE, edge, nodes=40), BASE, edge)
    assert abs(coarse.fuel_kg - check.result.fuel_kg) <= 1e-3 * check.result.fuel_kg
    assert check.status == NOT_LANDED
    result = solve_draw_reference(BASE, edge, 20, 60)
    assert result.certified
    assert result.nodes == 60


def _entry(status: str, solver_status: str, slack: float, miss: float) -> CachedReference:
    fuel = math.nan if solver_status == "infeasible" else 5000.0
    return CachedReference(status, fuel, 100, 0.01, solver_status, slack, miss, 0.0, 0.0)


def test_a_campaign_record_of_an_uncertified_draw_is_counted_apart() -> None:
    entries = [
        _entry("optimal", "optimal", 1e-9, 0.01),
        _entry("optimal", "optimal", 1e-9, 0.02),
        _entry(NOT_LOSSLESS, "optimal", 1500.0, 400.0),
        _entry(NOT_LANDED, "optimal", 1e-9, 2.0),
        _entry("infeasible", "infeasible", math.nan, math.nan),
    ]
    landed = [True, False, True, True, False]  # the law lands two uncertified draws
    records = []
    for i, (entry, ok) in enumerate(zip(entries, landed, strict=True)):
        outcome = {
            "landed": ok, "precise": ok, "crashed": not ok and i == 4, "cone_violated": False,
            "box_violated": False, "miss_m": 0.1 if ok else 5.0, "touchdown_speed_m_s": 0.1,
            "min_glide_slope_margin_m": 1.0, "fuel_kg": 2500.0,
        }  # fmt: skip
        d = draw(Dispersion(), BASE, dispersion_rng(0, i))
        records.append(make_record("x", 0, i, d, FlightPart(i, outcome, 0.1), entry, 500))
    assert [r["feasible"] for r in records] == [True, True, False, False, False]
    lossy = records[2]
    assert lossy["reference_status"] == NOT_LOSSLESS
    assert lossy["reference_solver_status"] == "optimal"
    assert lossy["reference_slack_max_m_s2"] == 1500.0
    assert lossy["reference_open_loop_miss_m"] == 400.0
    assert lossy["reference_fuel_kg"] is None  # its fuel is fictitious: no ratio
    assert lossy["fuel_ratio"] is None
    assert records[0]["fuel_ratio"] == pytest.approx(0.5)
    assert records[4]["reference_open_loop_miss_m"] is None

    s = summarise(records)
    assert (s["draws"], s["feasible"], s["infeasible"], s["uncertified"]) == (5, 2, 1, 2)
    assert (s["not_lossless"], s["not_landed"]) == (1, 1)
    assert s["landed"] == 1
    assert s["landed_rate"] == pytest.approx(0.5)  # over the certified-feasible draws only
    assert (s["uncertified_landed"], s["uncertified_crashed"]) == (2, 0)
    assert (s["infeasible_landed"], s["infeasible_crashed"]) == (0, 1)
    assert s["fuel_ratio"]["max"] == pytest.approx(0.5)
    assert s["reference_status"] == {"optimal": 2, NOT_LOSSLESS: 1, NOT_LANDED: 1, "infeasible": 1}
    text = format_summary(s)
    assert "2/5 certified feasible" in text
    assert "2 not certified (1 not lossless, 1 not landed open loop" in text
    assert "landed 1/2 certified feasible = 50.0%" in text
