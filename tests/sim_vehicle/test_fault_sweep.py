"""``pdg faults``: its cells, its failsafe bookkeeping, and a small sweep through the protocol."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from protocol.keys import check_vehicle_name
from sim_vehicle.fault_sweep import (
    EARLY_OUTAGE_START_S,
    FALLBACK_EVENT,
    HOLD_EVENT,
    RESTORED_EVENT,
    Recovery,
    SweepConfig,
    cells,
    failsafe_response,
    restart_record,
)
from tests.pdg_command import pdg, pdg_in_group


@pytest.mark.timeout(10)
def test_the_default_sweep_covers_the_issue_grid_and_both_worst_moments() -> None:
    sweep = cells(SweepConfig(), tf_s=50.0)
    grid = {(c.loss, c.latency_ms, c.jitter_ms) for c in sweep["grid"]}
    assert len(sweep["grid"]) == 20
    assert (0.3, 100.0, 50.0) in grid
    assert (0.5, 200.0, 100.0) in grid
    windows = {(c.moment, c.outage) for c in sweep["outages"]}
    for d in (0.5, 1.0, 2.0, 5.0):
        assert ("early", (EARLY_OUTAGE_START_S, EARLY_OUTAGE_START_S + d)) in windows
        assert ("final", (50.0 - d, 50.0)) in windows
    assert [c.transport for c in sweep["restart"]] == ["zenoh", "udp"]
    assert all(c.link_faults() is None for c in sweep["restart"])
    for section in sweep.values():
        for cell in section:
            check_vehicle_name(cell.label)  # raises on a name zenoh keys cannot carry
    faults = sweep["outages"][0].link_faults()
    assert faults is not None
    assert faults.outages == ((EARLY_OUTAGE_START_S, EARLY_OUTAGE_START_S + 0.5),)
    assert faults.bernoulli_loss == 0.0


def _events(*pairs: tuple[float, str]) -> dict[str, object]:
    return {"vehicle": "v", "ic": 3, "events": [{"t_s": t, "event": e} for t, e in pairs]}


@pytest.mark.timeout(10)
def test_failsafe_response_reads_the_first_transitions_after_the_outage_starts() -> None:
    summary = _events(
        (0.0, "guidance setpoints engaged"),
        (0.4, HOLD_EVENT),  # before the outage: not its response
        (0.5, RESTORED_EVENT),
        (1.1, HOLD_EVENT),
        (1.5, FALLBACK_EVENT),
        (6.0, RESTORED_EVENT),
        (7.0, HOLD_EVENT),
    )
    assert failsafe_response(summary, 1.0) == {
        "hold_s": 1.1,
        "fallback_s": 1.5,
        "guided_again_s": 6.0,
    }
    never = failsafe_response(_events((45.1, HOLD_EVENT), (45.4, FALLBACK_EVENT)), 45.0)
    assert never["guided_again_s"] is None
    # near touchdown the hold is shorter than a sample: straight to the fallback, and back
    direct = failsafe_response(_events((49.6, FALLBACK_EVENT), (49.8, RESTORED_EVENT)), 49.5)
    assert direct == {"hold_s": None, "fallback_s": 49.6, "guided_again_s": 49.8}


@pytest.mark.timeout(10)
def test_restart_record_counts_samples_from_the_new_service_up_and_hearing_the_vehicle() -> None:
    summary = _events((25.0, HOLD_EVENT), (25.4, FALLBACK_EVENT), (28.4, RESTORED_EVENT))
    stats = {"first_state_s": {"v": 28.2}, "first_setpoint_s": {"v": 28.3}}
    # up (wall 100.0) while the vehicle flew its 27.9 s sample; guided again 0.25 s later
    recovery = Recovery(up_s=100.0, descent_at_up_s={"v": 27.9}, guided_s={"v": 100.25})
    record = restart_record(summary, stats, 0.1, recovery, speed=2.0)
    assert record["samples_to_guided"] == 2
    assert record["failsafe_samples_after_up"] == 5
    assert record["up_to_guided_s"] == pytest.approx(0.5)  # sim seconds at speed 2
    assert record["first_setpoint_s"] == 28.3
    unseen = restart_record(summary, {}, 0.1, Recovery(), speed=1.0)
    assert unseen["samples_to_guided"] is None
    assert unseen["up_to_guided_s"] is None
    # a UDP lander: the service knows it by its source address
    by_address = Recovery(service_peers={"v": "127.0.0.1:40000"})
    udp_stats = {"first_state_s": {"127.0.0.1:40000": 28.2}}
    assert restart_record(summary, udp_stats, 0.1, by_address, 1.0)["samples_to_guided"] == 2


@pytest.mark.timeout(60)
def test_an_unknown_section_is_refused() -> None:
    done = pdg("faults", "--sections", "grid,weather")
    assert done.returncode == 2
    assert "weather" in done.stderr


@pytest.mark.timeout(240)
def test_bench_flies_a_small_sweep_through_outages_and_a_service_restart(tmp_path: Path) -> None:
    """``pdg lab bench --quick`` flies ``pdg faults`` with IC 19 of case 1 at speed 4: one grid
    cell, 5 s outages at both worst moments, and a killed and restarted service."""
    json_path = tmp_path / "bench.json"
    done = pdg_in_group(
        "lab",
        "bench",
        "--sections",
        "faults",
        "--quick",
        "--json",
        str(json_path),
        "--out",
        str(tmp_path),
        timeout=220,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    out = tmp_path / "faults"
    report = json.loads((out / "sweep.json").read_text())
    grid, outages, restart = (report["cells"][s] for s in ("grid", "outages", "restart"))
    assert len(grid) == 1
    assert grid[0]["n"] == 1
    assert grid[0]["crashed"] == 0
    assert (out / "plots" / "grid.png").stat().st_size > 0
    assert "| outages | final-5s |" in (out / "sweep.md").read_text()
    # a 5 s outage at either worst moment: no crash, failsafe reported, inside the cone
    # tolerance (the cone rider starts the early outage moving out of the cone)
    assert {c["moment"] for c in outages} == {"early", "final"}
    for cell in outages:
        assert cell["crashed"] == 0
        assert cell["errors"] == 0
        assert cell["min_cone_margin_m"] >= -0.5
        start, end = cell["outage_s"]
        (response,) = cell["responses"]
        assert start <= response["hold_s"] <= response["fallback_s"] < end
        if cell["moment"] == "early":  # guided again once the link is back (sim clock)
            assert end <= response["guided_again_s"] <= end + 2.0
    faults = [r["link_faults"] for r in report["records"] if r["cell"].startswith("early")]
    assert faults[0]["downlink"]["lost_outage"] > 0
    # the restarted service guides every lander again after hearing it, on the sim clock: 1-2
    # samples unloaded, 5 measured on a loaded machine; 20 (2 s of a 50 s descent) is the bound
    assert [c["transport"] for c in restart] == ["zenoh"]  # quick; both: test_recovery.py
    for cell in restart:
        assert cell["crashed"] == 0
        assert cell["errors"] == 0
        restarted = [r["restart"] for r in report["records"] if r["cell"] == cell["label"]]
        assert len(restarted) == cell["n"] == 1
        restart_at_s = report["config"]["restart_at_s"]
        for r in restarted:
            assert r["first_state_s"] is not None
            assert r["guided_again_s"] is not None
            assert restart_at_s <= r["first_state_s"] <= r["guided_again_s"]
            assert 0 <= r["samples_to_guided"] <= 20
        assert cell["samples_to_guided_max"] == max(r["samples_to_guided"] for r in restarted)
    summary = json.loads(json_path.read_text())["sections"]["faults"]["summary"]
    worst = max(c["samples_to_guided_max"] for c in restart)
    assert summary["restart"]["samples_to_guided_max"] == worst
    assert summary["outages"]["landers"] == 2
