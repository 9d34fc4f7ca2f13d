"""``pdg lab bench``: the project's benchmarks in one run, written as JSON and a markdown report.

Sections (``--sections`` picks some; each is a function returning a :class:`Section`):

* ``guidance``: microseconds per guidance step for each law (the same recorded descent, case 1
  middle IC, replayed observation by observation; median over repeats of the mean step) with
  its ratio to ``zemzev``, and milliseconds per re-plan of ``convex`` with its node count.
* ``roundtrip``: wall microseconds from a vehicle sending a state (real MAVLink 2 frames,
  signed) to receiving the setpoint answering it from a real guidance service, over zenoh and
  over UDP, as ratios to a raw zenoh echo of a payload of the same size measured in the same
  run. The service and the echo each run in a subprocess, so neither shares the bench's GIL.
* ``lockstep``: the multiple of realtime of lockstep descents over zenoh (one vehicle, then
  the whole of case 1 against one service), timed from the vehicles' tlogs.
* ``campaign``: wall seconds of the Monte Carlo campaign (1000 draws, fuel-optimal reference
  included) on every CPU.
* ``capacity``: the fleet capacity N of ``pdg lab capacity`` over zenoh and over UDP (the most
  vehicles one service answers at 10 Hz with p99 latency under 20 ms and no failsafe
  trigger), every N tried; and each transport's floor, a bare echo on the service endpoint.
* ``faults``: the link-fault sweep of ``pdg faults``, flown into ``faults/`` beside the report,
  or read from ``--fault-sweep FILE``.

Every link is signed with a key generated for the run. Ratios measured in one run are what
to compare across machines.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import itertools
import json
import math
import os
import platform
import statistics
import struct
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Generator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from lab.scripted_vehicle import recorded_descent, start_mission
from lab.transport_floor import ECHO_CODE
from pdg_errors import ConfigError, PdgError
from protocol.codec import time_ms
from protocol.errors import TransportTimeout
from protocol.fleet_link import Transport
from protocol.keyfile import write_key
from protocol.link import MavlinkLink
from protocol.links import LinkOptions, vehicle_codec, vehicle_transport
from protocol.messages import (
    Setpoint,
)
from protocol.zenoh_transport import (
    ZenohConfig,
    ZenohVehicleTransport,
    open_session,
)
from service.guidance import LAWS, make_law
from service.guidance.problem import GuidanceProblem, Observation
from service.launcher import ServiceProcess, free_port, helper_process
from sim_vehicle.scenario import load_scenario
from sim_vehicle.terminal_output import table_stream, write_json

ROUND_TRIP_LAW = "zemzev"
"""The service's law in ``roundtrip``: the cheapest, so the figure is mostly the link's."""
REPLY_TIMEOUT_S = 2.0
START_TIMEOUT_S = 30.0
LOCKSTEP_CASE = 1
_STATE_MSGID = 32  # LOCAL_POSITION_NED: the first frame of each state
Trips = Generator[float, None, None]
"""Round-trip seconds, one per ``next``; closing it closes its endpoints."""


@dataclass(frozen=True)
class Section:
    """One section's figures (JSON-able) and its part of the markdown report."""

    data: dict[str, Any]
    markdown: list[str]


@dataclass(frozen=True)
class BenchConfig:
    sections: tuple[str, ...] = ()
    """Which sections to run, in report order; empty: all of :data:`SECTIONS`."""
    quick: bool = False
    """Small sample counts, for tests: the same code paths, figures too noisy to quote."""
    steps: int | None = None
    """Guidance steps per law (default 2000, quick 100)."""
    out_dir: Path = Path("out/bench")
    """Where ``bench.json``, ``bench.md`` and the fault sweep's outputs go."""
    json_path: str | None = None
    """Also (or, with ``-``, instead on stdout) the JSON here; None: ``out_dir/bench.json``."""
    fault_sweep: Path | None = None
    """A fault sweep's JSON (``pdg faults``) to summarise; ``None``: not run."""

    def __post_init__(self) -> None:
        unknown = sorted(set(self.sections) - set(SECTIONS))
        if unknown:
            raise ConfigError(
                "--sections", f"unknown section(s) {unknown}; choose from {[*SECTIONS]}"
            )
        if self.steps is not None and self.steps < 1:
            raise ConfigError("--steps", f"must be >= 1, got {self.steps}")


@dataclass(frozen=True)
class Context:
    """What the sections of one run share: the configuration and a signing key file."""

    config: BenchConfig
    key_file: Path
    work_dir: Path

    def pick(self, full: int, quick: int) -> int:
        return quick if self.config.quick else full


# --- helpers ------------------------------------------------------------------------------


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def _spread_us(samples_s: list[float]) -> dict[str, float]:
    us = np.asarray(samples_s) * 1e6
    return {
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "samples": len(us),
    }


def _observations() -> tuple[list[Observation], GuidanceProblem]:
    descent = recorded_descent()
    return list(descent.observations[:-1]), descent.problem


# --- guidance -------------------------------------------------------------------------------


def guidance_step_us(steps: int, repeats: int) -> dict[str, float]:
    observations, problem = _observations()
    out = {}
    for name in sorted(LAWS):
        law = make_law(name)
        samples = []
        for _ in range(repeats):
            done = 0
            start = time.perf_counter()
            while done < steps:
                state = law.reset(problem, observations[0])
                for obs in observations[: steps - done]:
                    state, _, _ = law.step(state, obs, problem)
                    done += 1
            samples.append((time.perf_counter() - start) / done * 1e6)
        out[name] = statistics.median(samples)
    return out


def convex_replan_ms(repeats: int) -> dict[str, float]:
    """Wall milliseconds of the ``convex`` steps that re-plan (one descent per repeat)."""
    observations, problem = _observations()
    law = make_law("convex")
    replans: list[float] = []
    nodes = 0
    for _ in range(repeats):
        state = law.reset(problem, observations[0])
        for obs in observations:
            start = time.perf_counter()
            state, _, info = law.step(state, obs, problem)
            elapsed = time.perf_counter() - start
            if info.extra.get("replanned"):
                replans.append(elapsed * 1e3)
        nodes = int(getattr(law, "nodes", 0))
    replans.sort()
    return {
        "median_ms": statistics.median(replans),
        "p95_ms": replans[int(0.95 * (len(replans) - 1))],
        "max_ms": replans[-1],
        "replans": len(replans),
        "nodes": nodes,
    }


def guidance_section(ctx: Context) -> Section:
    steps = ctx.config.steps or ctx.pick(2000, 100)
    repeats = ctx.pick(5, 2)
    us = guidance_step_us(steps, repeats)
    base = us["zemzev"]
    replan = convex_replan_ms(max(1, repeats // 2))
    data = {
        "us_per_step": us,
        "ratio_to_zemzev": {k: v / base for k, v in us.items()},
        "convex_replan": replan,
        "steps": steps,
        "repeats": repeats,
    }
    rows = [[name, f"{value:.1f}", f"{value / base:.2f}"] for name, value in us.items()]
    lines = [
        f"Median of {repeats} repeats of the mean over {steps} steps.",
        "",
        *_table(["law", "us/step", "x zemzev"], rows),
        "",
        f"`convex` re-plan: median {replan['median_ms']:.1f} ms, p95 {replan['p95_ms']:.1f} ms, "
        f"max {replan['max_ms']:.1f} ms over {replan['replans']} re-plans at "
        f"{replan['nodes']} nodes (goal: <= 20 ms).",
    ]
    return Section(data, lines)


# --- roundtrip ------------------------------------------------------------------------------


def _echo_trips(port: int, payload: bytes) -> Trips:
    """Round trips of ``payload`` through the echo process, one per ``next``, on the same
    zenoh endpoints and session configuration the vehicles and the service use."""
    with ZenohVehicleTransport(ZenohConfig.embedded_vehicle(port), "bench-echo") as transport:
        transport.wait_matched(START_TIMEOUT_S)
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:  # the echo's reply publisher is declared on the first frame it hears
            transport.send(payload)
            with contextlib.suppress(TransportTimeout):
                transport.recv(0.2)
                break
            if time.monotonic() > deadline:
                raise TransportTimeout("the echo process does not answer")
        while True:
            start = time.perf_counter()
            transport.send(payload)
            transport.recv(REPLY_TIMEOUT_S)
            yield time.perf_counter() - start


def _await_setpoint(link: MavlinkLink, stamp_ms: int) -> None:
    """Receive until the setpoint answering the state stamped ``stamp_ms`` (others pass)."""
    deadline = time.monotonic() + REPLY_TIMEOUT_S
    while True:
        msg = link.recv(max(deadline - time.monotonic(), 0.0)).message
        if isinstance(msg, Setpoint) and time_ms(msg.time_s) == stamp_ms:
            return


def _mavlink_trips(link_options: LinkOptions) -> Trips:
    """State-to-setpoint round trips against a running service, one per ``next``: one
    recorded descent after another, each as a new vehicle (its own name, system id and
    endpoint) so the service's state gate sees every state fresh."""
    recording = recorded_descent()
    with contextlib.ExitStack() as stack:
        session = None
        if link_options.transport == "zenoh":
            session = open_session(link_options.zenoh("vehicle"))
            stack.callback(session.close)
        for descent in itertools.count(1):
            with vehicle_transport(link_options, f"bench-rt-{descent}", session) as transport:
                link = MavlinkLink(transport, vehicle_codec(link_options, descent))
                start_mission(link, recording.announcement, START_TIMEOUT_S)
                for state in recording.states:
                    start = time.perf_counter()
                    link.send(state)
                    _await_setpoint(link, time_ms(state.time_s))
                    yield time.perf_counter() - start


def roundtrip_section(ctx: Context) -> Section:
    count, warmup, rounds = ctx.pick(2000, 100), ctx.pick(200, 20), ctx.pick(20, 4)
    signed = LinkOptions(key_file=ctx.key_file)
    payload = b"".join(vehicle_codec(signed, 1).encode(recorded_descent().states[0]))
    with contextlib.ExitStack() as stack:
        echo_port = free_port()
        echo = [sys.executable, "-c", ECHO_CODE, "zenoh", str(echo_port)]
        stack.enter_context(helper_process(echo, ctx.work_dir / "echo.log"))
        trips: dict[str, Trips] = {"zenoh_echo": _echo_trips(echo_port, payload)}
        for transport in ("zenoh", "udp"):
            port = free_port()
            link = replace(signed, transport=transport, port=port, udp_service=("127.0.0.1", port))
            stack.enter_context(
                ServiceProcess(
                    ctx.work_dir,
                    port,
                    law=ROUND_TRIP_LAW,
                    key_file=ctx.key_file,
                    transport=transport,
                    name=f"service-{transport}",
                )
            )
            trips[transport] = _mavlink_trips(link)
        for trip in trips.values():  # closed (their endpoints first) before the processes
            stack.enter_context(contextlib.closing(trip))
            for _ in range(warmup):
                next(trip)
        # interleaved, in a rotating order, so a change of the machine's load hits every path
        samples: dict[str, list[float]] = {key: [] for key in trips}
        keys = list(trips)
        for r in range(rounds):
            for key in keys[r % len(keys) :] + keys[: r % len(keys)]:
                samples[key] += [next(trips[key]) for _ in range(count // rounds)]
    results = {key: _spread_us(values) for key, values in samples.items()}
    echo_us = results["zenoh_echo"]
    data: dict[str, Any] = {
        **results,
        "ratio_to_echo": {
            t: {k: results[t][k] / echo_us[k] for k in ("median_us", "p99_us")}
            for t in ("zenoh", "udp")
        },
        "payload_bytes": len(payload),
        "law": ROUND_TRIP_LAW,
        "signed": True,
        "service": "subprocess",
    }
    labels = {
        "zenoh_echo": "raw zenoh echo",
        "zenoh": "state to setpoint, zenoh",
        "udp": "state to setpoint, UDP",
    }
    rows = [
        [
            label,
            f"{results[key]['median_us']:.0f}",
            f"{results[key]['p99_us']:.0f}",
            f"{results[key]['median_us'] / echo_us['median_us']:.2f}",
            f"{results[key]['p99_us'] / echo_us['p99_us']:.2f}",
        ]
        for key, label in labels.items()
    ]
    lines = [
        f"{count // rounds * rounds} sequential round trips per path after {warmup} warm-up "
        f"ones, interleaved in {rounds} rounds; signed MAVLink 2, {len(payload)}-byte state "
        f"payload; the service (law `{ROUND_TRIP_LAW}`, one process per transport) and the "
        "echo each in their own process, on loopback.",
        "",
        *_table(["path", "median us", "p99 us", "median x echo", "p99 x echo"], rows),
    ]
    return Section(data, lines)


# --- lockstep -------------------------------------------------------------------------------


def tlog_descent_wall_s(path: Path) -> tuple[float, float]:
    """(first state sent, last frame) wall stamps of a vehicle's tlog, in seconds."""
    blob = path.read_bytes()
    first, last, offset = math.inf, -math.inf, 0
    while offset + 8 + 12 <= len(blob):
        (stamp_us,) = struct.unpack_from(">Q", blob, offset)
        frame = offset + 8
        length, signed = blob[frame + 1], blob[frame + 2] & 1
        msgid = int.from_bytes(blob[frame + 7 : frame + 10], "little")
        if msgid == _STATE_MSGID:
            first = min(first, stamp_us * 1e-6)
        last = stamp_us * 1e-6
        offset = frame + 12 + length + (13 if signed else 0)
    return first, last


def _fly_lockstep(
    ctx: Context, link: LinkOptions, ics: tuple[int, ...], tag: str
) -> dict[str, Any]:
    from sim_vehicle.app import VehicleRunConfig, fly_all, vehicle_name

    out = ctx.work_dir / tag
    config = VehicleRunConfig(
        case_id=LOCKSTEP_CASE,
        ics=ics,
        name_prefix=tag,
        out_dir=out,
        link=link,
    )
    summaries = fly_all(config, threading.Event())
    failed = [s.error for s in summaries if s.error is not None]
    if failed:
        raise PdgError(f"lockstep {tag}: {failed[0]}")
    stamps = [
        tlog_descent_wall_s(out / f"{vehicle_name(tag, LOCKSTEP_CASE, ic)}.tlog") for ic in ics
    ]
    wall = max(s[1] for s in stamps) - min(s[0] for s in stamps)
    sim = max(s.vehicle.outcome.t_end_s for s in summaries if s.vehicle.outcome is not None)
    return {
        "vehicles": len(ics),
        "sim_s": sim,
        "wall_s": wall,
        "x_realtime": sim / wall,
        "vehicle_x_realtime": len(ics) * sim / wall,
        "landed": sum(s.landed for s in summaries),
    }


def lockstep_section(ctx: Context) -> Section:
    port = free_port()
    link = LinkOptions(port=port, key_file=ctx.key_file)
    n = len(load_scenario().case(LOCKSTEP_CASE).initial_states)
    fleet = tuple(range(ctx.pick(n, 2)))
    with ServiceProcess(ctx.work_dir, port, key_file=ctx.key_file, name="service-lockstep"):
        runs = {
            "one": _fly_lockstep(ctx, link, (n // 2,), "lockstep-one"),
            "fleet": _fly_lockstep(ctx, link, fleet, "lockstep-fleet"),
        }
    rows = [
        [
            str(r["vehicles"]),
            f"{r['sim_s']:.1f}",
            f"{r['wall_s']:.2f}",
            f"{r['x_realtime']:.1f}",
            f"{r['vehicle_x_realtime']:.1f}",
            f"{r['landed']}/{r['vehicles']}",
        ]
        for r in runs.values()
    ]
    lines = [
        f"Lockstep descents of case {LOCKSTEP_CASE} over zenoh (signed), one service process "
        "(default law); wall time from the first state sent to the last frame, from the tlogs.",
        "",
        *_table(["vehicles", "sim s", "wall s", "x realtime", "vehicle-s per s", "landed"], rows),
    ]
    return Section({**runs, "case": LOCKSTEP_CASE, "transport": "zenoh"}, lines)


# --- campaign -------------------------------------------------------------------------------


def campaign_section(ctx: Context) -> Section:
    from sim_vehicle.campaign import CampaignConfig, run_campaign

    draws = ctx.pick(1000, 8)
    workers = os.cpu_count() or 1
    config = CampaignConfig(draws=draws, workers=workers, quiet=True)
    start = time.perf_counter()
    records = run_campaign(config, load_scenario())
    wall = time.perf_counter() - start
    data = {
        "draws": len(records),
        "workers": workers,
        "law": config.law,
        "reference": config.reference,
        "wall_s": wall,
        "s_per_draw": wall / len(records),
    }
    lines = _table(
        ["draws", "workers", "law", "fuel-optimal reference", "wall s", "s per draw"],
        [
            [
                str(len(records)),
                str(workers),
                config.law,
                "yes" if config.reference else "no",
                f"{wall:.1f}",
                f"{wall / draws:.3f}",
            ]
        ],
    )
    return Section(data, lines)


# --- fleet capacity and faults ---------------------------------------------------------------

TRANSPORTS: tuple[Transport, ...] = ("zenoh", "udp")


def capacity_section(ctx: Context) -> Section:
    """The fleet capacity (``pdg lab capacity``) over zenoh and over UDP: the most replayed vehicles
    one service answers at 10 Hz with p99 state-to-setpoint latency under 20 ms and no failsafe
    trigger; and each transport's floor (``pdg lab floor``), an echo on the service
    endpoint at 250, 500 and 1000 vehicles (quick: N = 5 and 10, and an echo of 5, for 2 s each;
    figures meaningless). The zenoh figures keep their top-level keys; UDP's are under
    ``udp``."""
    from lab.capacity import CapacityConfig, measure_capacity
    from lab.transport_floor import FloorConfig, measure_floor

    config, floor = CapacityConfig(), FloorConfig()
    if ctx.config.quick:
        config = CapacityConfig(start_n=5, max_n=10, window_s=2.0, warmup_s=1.0, tolerance=0.5)
        floor = FloorConfig(ns=(5,), window_s=2.0, warmup_s=0.5)
    results = {t: measure_capacity(replace(config, transport=t), sys.stderr) for t in TRANSPORTS}
    floors = {t: measure_floor(t, floor, sys.stderr) for t in TRANSPORTS}
    lines = [
        f"Capacity N = **{results['zenoh']['capacity']}** over zenoh, "
        f"**{results['udp']['capacity']}** over UDP (p99 < {config.p99_limit_ms:g} ms, no "
        "failsafe trigger; the load generator shares the machine, its CPU is shown).",
    ]
    for transport in TRANSPORTS:
        rows = [
            [
                str(r["n"]),
                _fmt(r["p50_ms"], ".2f"),
                _fmt(r["p99_ms"], ".2f"),
                str(r["failsafe_triggers"]),
                _fmt(r["service_cpu"], ".2f"),
                _fmt(r["generator_cpu"], ".2f"),
                "yes" if r["ok"] else "no",
            ]
            for r in results[transport]["tried"]
        ]
        header = ["N", "p50 ms", "p99 ms", "failsafe", "service CPU", "generator CPU", "ok"]
        lines += ["", f"Over {transport}:", "", *_table(header, rows)]
    lines += [
        "",
        "Transport floor: an echo holding the service's endpoint sends every state straight "
        "back; its CPU per state answered is what the transport alone costs a service.",
        "",
    ]
    rows = [
        [
            r["transport"],
            str(r["n"]),
            _fmt(r["answered_fraction"], ".3f"),
            _fmt(r["echo_cpu"], ".2f"),
            _fmt(r["generator_cpu"], ".2f"),
            _fmt(r["us_per_state"], ".0f"),
        ]
        for t in TRANSPORTS
        for r in floors[t]
    ]
    lines += _table(["transport", "N", "answered", "echo CPU", "generator CPU", "us/state"], rows)
    zenoh = results["zenoh"]
    data = {
        "capacity": zenoh["capacity"],
        "at_capacity": zenoh["at_capacity"],
        "tried": zenoh["tried"],
        "udp": {k: results["udp"][k] for k in ("capacity", "at_capacity", "tried")},
        "floor": floors,
    }
    return Section(data, lines)


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def _run_fault_sweep(ctx: Context) -> Path:
    """Fly ``pdg faults`` into ``faults/`` beside the report (quick: one grid cell, the 5 s
    outages, the restart, one lander each, at speed 4) and return its JSON."""
    from sim_vehicle.fault_sweep import SweepConfig
    from sim_vehicle.fault_sweep import run as run_faults

    out = ctx.config.out_dir / "faults"
    sweep = SweepConfig(out_dir=out, plots_dir=out / "plots")
    if ctx.config.quick:
        sweep = replace(
            sweep,
            ics=(19,),
            speed=4.0,
            losses=(0.2,),
            latencies_ms=(20.0,),
            outage_durations_s=(5.0,),
            fuel_ratio=False,
        )
    if run_faults(sweep) != 0:
        raise RuntimeError(f"the fault sweep did not complete; see {out}")
    return out / "sweep.json"


def faults_section(ctx: Context) -> Section:
    """The fault sweep (``pdg faults``): flown now, or read from ``--fault-sweep FILE``."""
    path = ctx.config.fault_sweep or _run_fault_sweep(ctx)
    try:
        document = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ConfigError("--fault-sweep", f"cannot read: {err}", str(path)) from None
    cells = document.get("cells") if isinstance(document, dict) else None
    if not isinstance(cells, dict):
        raise ConfigError("--fault-sweep", "no 'cells' object: not a pdg faults JSON", str(path))
    summary, rows = {}, []
    for section, section_cells in cells.items():
        misses = [c["max_miss_m"] for c in section_cells if c.get("max_miss_m") is not None]
        summary[section] = {
            "cells": len(section_cells),
            "landers": sum(c["n"] for c in section_cells),
            "landed": sum(c["landed"] for c in section_cells),
            "worst_landed_rate": min((c["landed_rate"] for c in section_cells), default=None),
            "max_miss_m": max(misses, default=None),
            "min_cone_margin_m": min(
                (
                    c["min_cone_margin_m"]
                    for c in section_cells
                    if c.get("min_cone_margin_m") is not None
                ),
                default=None,
            ),
        }
        restarts = [
            c["samples_to_guided_max"] for c in section_cells if "samples_to_guided_max" in c
        ]
        if restarts:
            summary[section]["samples_to_guided_max"] = None if None in restarts else max(restarts)
        rows += [
            [
                section,
                c["label"],
                f"{c['landed']}/{c['n']}",
                _fmt(c.get("max_miss_m"), ".2f"),
                _fmt(c.get("min_cone_margin_m"), ".2f"),
            ]
            for c in section_cells
        ]
    lines = [
        f"From `{path}`.",
        "",
        *_table(["section", "cell", "landed", "max miss m", "min cone margin m"], rows),
    ]
    return Section({"status": "read", "file": str(path), "summary": summary}, lines)


SECTIONS: dict[str, Callable[[Context], Section]] = {
    "guidance": guidance_section,
    "roundtrip": roundtrip_section,
    "lockstep": lockstep_section,
    "campaign": campaign_section,
    "capacity": capacity_section,
    "faults": faults_section,
}


# --- the run --------------------------------------------------------------------------------


def machine_info() -> dict[str, Any]:
    return {
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "zenoh": importlib.metadata.version("eclipse-zenoh"),
    }


def markdown_report(result: dict[str, Any], sections: dict[str, Section]) -> str:
    m = result["machine"]
    quick = " Quick mode: figures too noisy to quote." if result["quick"] else ""
    lines = [
        "# pdg lab bench",
        "",
        f"{result['date']}; {m['cpus']} CPUs, Python {m['python']}, {m['platform']}, "
        f"zenoh {m['zenoh']}.{quick}",
    ]
    for name, section in sections.items():
        lines += ["", f"## {name}", "", *section.markdown]
    return "\n".join(lines) + "\n"


def run(config: BenchConfig) -> int:
    names = config.sections or tuple(SECTIONS)
    sections: dict[str, Section] = {}
    with tempfile.TemporaryDirectory(prefix="pdg-bench-") as tmp:
        work = Path(tmp)
        key_file = work / "mavlink.key"
        write_key(key_file)
        ctx = Context(config, key_file, work)
        for name in names:
            print(f"pdg lab bench: {name} ...", file=sys.stderr)
            sections[name] = SECTIONS[name](ctx)
    result = {
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": machine_info(),
        "quick": config.quick,
        "sections": {name: s.data for name, s in sections.items()},
    }
    report = markdown_report(result, sections)
    config.out_dir.mkdir(parents=True, exist_ok=True)
    (config.out_dir / "bench.md").write_text(report)
    write_json(result, config.json_path or str(config.out_dir / "bench.json"))
    print(report, file=table_stream(config.json_path))
    print(f"wrote {config.out_dir}/bench.md and the JSON", file=sys.stderr)
    return 0
