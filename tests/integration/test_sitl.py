"""The SITL over the real protocol: service process + vehicles, zenoh and UDP, on loopback."""

from __future__ import annotations

import gc
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from protocol.links import LinkOptions
from service.guidance import DEFAULT_LAW
from sim_vehicle.app import VehicleRunConfig, fly_all
from sim_vehicle.scenario import load_scenario
from sim_vehicle.simulate import SimulateConfig, run_cases
from tests.scenario_text import SHORT_APPROACH

IGNORED = {"wall_s"}  # the only field that depends on the machine


def assert_stops_on_sigterm(svc: Any) -> None:
    """The service exits cleanly on SIGTERM, within a bound far above the 0.06 s it takes
    unloaded, so that machine load cannot break it (a 1 s bound could)."""
    returncode, seconds = svc.stop()
    assert returncode == 0
    assert seconds < 5.0


def simulate_records(case_id: int) -> dict[int, dict[str, Any]]:
    runs = run_cases(SimulateConfig(law=DEFAULT_LAW, cases=(case_id,), seed=0), load_scenario())
    return {r["ic"]: r for r in runs[0].records}


def assert_records_identical(sim: dict[int, dict[str, Any]], flown: list[dict[str, Any]]) -> None:
    assert len(flown) == len(sim)
    for record in flown:
        assert record.get("error") is None, record.get("error")
        expected = sim[record["ic"]]
        for key, value in expected.items():
            if key not in IGNORED:
                assert record[key] == value, (record["ic"], key, record[key], value)


@pytest.mark.timeout(240)
def test_lockstep_over_zenoh_reproduces_simulate(service_factory: Any, tmp_path: Path) -> None:
    svc = service_factory()
    config = VehicleRunConfig(case_id=1, out_dir=tmp_path, link=LinkOptions(port=svc.port))
    flown = [
        s.as_dict() for s in fly_all(config, threading.Event())
    ]  # 20 vehicles at once, one service
    assert_records_identical(simulate_records(1), flown)
    for record in flown:
        assert record["failsafe_samples"] == {"guided": 500}
    assert_stops_on_sigterm(svc)


@pytest.mark.timeout(240)
def test_lockstep_over_udp_reproduces_simulate(service_factory: Any, tmp_path: Path) -> None:
    svc = service_factory(transport="udp")
    link = LinkOptions(transport="udp", udp_service=("127.0.0.1", svc.port))
    run = VehicleRunConfig(case_id=1, out_dir=tmp_path, link=link)
    flown = [s.as_dict() for s in fly_all(run, threading.Event())]
    assert_records_identical(simulate_records(1), flown)
    assert_stops_on_sigterm(svc)


@pytest.mark.timeout(180)
def test_realtime_speed_1_lands(service_factory: Any, tmp_path: Path) -> None:
    """At the wall clock's own pace, the last seconds of a descent (6 s, 60 samples)."""
    svc = service_factory()
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT_APPROACH)
    config = VehicleRunConfig(
        scenario_path=scenario, case_id=1, ics=(0,), mode="realtime", speed=1.0,
        out_dir=tmp_path, link=LinkOptions(port=svc.port),
    )  # fmt: skip
    (summary,) = fly_all(config, threading.Event())
    record = summary.as_dict()
    assert record.get("error") is None
    assert record["precise"], record
    modes = record["failsafe_samples"]
    # guided, and the fallback rare: unloaded only before the very first setpoint arrives; a
    # loaded machine can stall a setpoint past the 0.5 s hold now and then, not for 10 %
    assert sum(modes.values()) == 60, modes
    assert modes.get("guided", 0) > 0, modes
    assert modes.get("fallback", 0) <= 0.1 * 60, modes
    svc.stop()


@pytest.fixture
def realtime_interpreter() -> Any:
    """What ``pdg`` sets for its processes (see pdg.cli): a short GIL switch interval, since
    zenoh's threads must take the GIL, and no collections of the start-up heap."""
    switch, thresholds = sys.getswitchinterval(), gc.get_threshold()
    sys.setswitchinterval(2e-4)
    gc.freeze()
    gc.set_threshold(50_000, 20, 100)
    yield
    gc.set_threshold(*thresholds)
    gc.unfreeze()
    sys.setswitchinterval(switch)


@pytest.mark.timeout(180)
def test_realtime_speed_10_guides_all_20_with_one_service(
    service_factory: Any, tmp_path: Path, realtime_interpreter: Any
) -> None:
    """20 landers at 10x realtime against one service on 2 cores: every one is guided and
    lands on target, inside bounds that a late setpoint can cost. (The full landed definition
    held for all 20 in 80 of 80 runs of `pdg demo --speed 10` measured on this machine,
    docs/sitl.md; a test on a busier machine asserts the bounds, not luck.)"""
    svc = service_factory()
    config = VehicleRunConfig(
        case_id=1, mode="realtime", speed=10.0, out_dir=tmp_path, link=LinkOptions(port=svc.port)
    )
    flown = [
        s.as_dict() for s in fly_all(config, threading.Event())
    ]  # one thread flies all 20 (sim_vehicle.fleet)
    assert len(flown) == 20
    for record in flown:
        assert record.get("error") is None, record["error"]
        assert not record["crashed"]
        assert record["miss_m"] <= 1.0
        assert record["touchdown_speed_m_s"] <= 2.5
        assert record["min_glide_slope_margin_m"] >= -5.0
        assert not record["box_violated"]
        modes = record["failsafe_samples"]
        assert sum(modes.values()) == 500
        # the service guides every lander: the share of samples that fly a setpoint answering
        # them moves with the machine's load (19-99 % measured, docs/sitl.md), so the test
        # asserts that guidance arrived, not how much of it was on time
        assert modes.get("guided", 0) >= 1, modes
    assert_stops_on_sigterm(svc)


@pytest.mark.timeout(120)
def test_vehicle_without_service_fails_with_reason_and_logs(tmp_path: Path) -> None:
    from tests.integration.conftest import free_port

    config = VehicleRunConfig(
        case_id=2, ics=(0,), start_timeout_s=1.5, out_dir=tmp_path,
        link=LinkOptions(port=free_port()),
    )  # fmt: skip
    (summary,) = fly_all(config, threading.Event())
    record = summary.as_dict()
    assert record["error"]["reason"] == "no_mission_start"
    assert "MISSION_START" in record["error"]["message"]
    assert (tmp_path / "lander-c2-00.tlog").stat().st_size > 0  # the announcements it sent
    assert (tmp_path / "lander-c2-00.json").exists()


@pytest.mark.timeout(120)
def test_service_law_comes_from_its_config(service_factory: Any, tmp_path: Path) -> None:
    cfg = tmp_path / "service.toml"
    cfg.write_text('[service]\ndefault_law = "zemzev"\n')
    svc = service_factory(config_path=cfg)
    config = VehicleRunConfig(
        case_id=2, ics=(0,), out_dir=tmp_path, link=LinkOptions(port=svc.port)
    )
    (summary,) = fly_all(config, threading.Event())
    record = summary.as_dict()
    zemzev = run_cases(SimulateConfig(law="zemzev", cases=(2,)), load_scenario())
    assert record["fuel_kg"] == zemzev[0].records[0]["fuel_kg"]
    svc.stop()
