"""``pdg lab bench``: every section runs and reports positive finite figures. No timing thresholds:
how fast things are is what the bench measures, never what a test asserts."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lab.bench import tlog_descent_wall_s
from protocol.codec import Codec
from protocol.messages import Setpoint, VehicleState
from protocol.signing import Signing
from sim_vehicle.tlog import TlogWriter
from tests.pdg_command import pdg, pdg_in_group

MEASURED = ("guidance", "roundtrip", "lockstep", "campaign")


def _numbers(value: Any) -> list[float]:
    if isinstance(value, dict):
        return [n for v in value.values() for n in _numbers(v)]
    if isinstance(value, int | float) and not isinstance(value, bool):
        return [float(value)]
    return []


@pytest.mark.timeout(300)
def test_quick_bench_writes_every_section(tmp_path: Path) -> None:
    sweep = tmp_path / "sweep.json"
    cell = {"label": "loss 0.3", "n": 4, "landed": 3, "landed_rate": 0.75, "max_miss_m": 2.0}
    sweep.write_text(json.dumps({"cells": {"grid": [cell, {**cell, "max_miss_m": None}]}}))
    json_path = tmp_path / "bench.json"
    done = pdg_in_group(
        "lab",
        "bench",
        "--quick",
        "--fault-sweep",
        str(sweep),
        "--json",
        str(json_path),
        "--out",
        str(tmp_path),
        timeout=280,
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(json_path.read_text())
    assert set(result["machine"]) == {"cpus", "python", "platform", "zenoh"}
    sections = result["sections"]
    for name in MEASURED:
        numbers = _numbers(sections[name])
        assert numbers, name
        assert all(math.isfinite(n) and n > 0 for n in numbers), (name, sections[name])
    assert set(sections["guidance"]["us_per_step"]) >= {"zemzev", "convex"}
    assert set(sections["roundtrip"]["ratio_to_echo"]) == {"zenoh", "udp"}
    assert sections["lockstep"]["fleet"]["landed"] == sections["lockstep"]["fleet"]["vehicles"]
    capacity = sections["capacity"]
    assert [r["n"] for r in capacity["tried"]][:1] == [5]
    assert capacity["capacity"] in {0, *(r["n"] for r in capacity["tried"] if r["ok"])}
    udp = capacity["udp"]
    assert [r["n"] for r in udp["tried"]][:1] == [5]
    assert {r["transport"] for r in udp["tried"]} == {"udp"}
    for transport in ("zenoh", "udp"):
        (echo,) = capacity["floor"][transport]
        assert echo["n"] == 5
        assert echo["answered_fraction"] > 0.9, echo
        at = capacity if transport == "zenoh" else udp
        floor = at["capacity_floor"]  # the bare echo at the capacity N, in the same run
        assert floor["n"] == (at["capacity"] or 5)
        assert floor["transport"] == transport
        assert floor["unanswered_fraction"] < 0.1, floor
    large = sections["lockstep"]["large_fleet"]
    assert large["vehicles"] == 4
    assert sections["faults"]["summary"] == {
        "grid": {
            "cells": 2,
            "landers": 8,
            "landed": 6,
            "worst_landed_rate": 0.75,
            "max_miss_m": 2.0,
            "min_cone_margin_m": None,
        }
    }
    report = (tmp_path / "bench.md").read_text()
    for name in sections:
        assert f"## {name}" in report
    assert result["machine"]["zenoh"] in report


@pytest.mark.timeout(60)
def test_unknown_section_is_refused(tmp_path: Path) -> None:
    done = pdg("lab", "bench", "--sections", "guidance,nope", "--json", str(tmp_path / "b.json"))
    assert done.returncode == 2
    assert "nope" in done.stderr


@pytest.mark.timeout(10)
def test_tlog_descent_wall_spans_first_state_to_last_frame(tmp_path: Path) -> None:
    codec = Codec(1, 1, Signing(bytes(range(32)), 1))  # signed frames are 13 bytes longer
    state = VehicleState(0.0, np.array([1.0, 2.0]), np.array([0.0, -1.0]), 1900.0, 400.0)
    path = tmp_path / "v.tlog"
    with TlogWriter(path) as tlog:
        tlog.write(codec.encode(Setpoint(0.0, np.array([0.0, 1.0])))[0], 99.0)  # before any state
        for frame in codec.encode(state):
            tlog.write(frame, 100.0)
        tlog.write(codec.encode(Setpoint(0.0, np.array([0.0, 1.0])))[0], 100.5)
    assert tlog_descent_wall_s(path) == pytest.approx((100.0, 100.5))


@pytest.mark.timeout(60)
def test_a_fault_sweep_that_is_not_one_is_refused(tmp_path: Path) -> None:
    sweep = tmp_path / "sweep.json"
    sweep.write_text(json.dumps({"runs": 3}))
    done = pdg("lab", "bench", "--sections", "faults", "--fault-sweep", str(sweep), "--json", "-")
    assert done.returncode == 2
    assert "not a pdg faults JSON" in done.stderr
