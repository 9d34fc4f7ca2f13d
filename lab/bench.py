"""``pdg lab bench``: the project's benchmarks in one run, written as JSON and a markdown report.

Sections (``--sections`` picks some; each is a function returning a :class:`Section`):

* ``guidance``: microseconds per guidance step for each law (the same recorded descent, case 1
  middle IC, replayed observation by observation; median over repeats of the mean step) with
  its ratio to ``zemzev``, and milliseconds per re-plan of ``convex`` with its node count.
* ``roundtrip``: wall microseconds from a vehicle sending a state (real MAVLink 2 frames,
  signed) to receiving the setpoint answering it from a real guidance service, over zenoh and
  over UDP, as ratios to a raw zenoh echo of a payload of the same size measured in the same
  run. The service and the echo each run in a subprocess, so neither shares the bench's GIL.
* ``lockstep``: the multiple of realtime of lockstep descents over zenoh (one vehicle, the
  whole of case 1, then a fleet of 200 against one service), and the vehicle-seconds flown
  per second, timed from the vehicles' tlogs.
* ``campaign``: wall seconds of the Monte Carlo campaign (1000 draws, fuel-optimal reference
  included) on every CPU, with a fresh reference cache and again on the cache it filled.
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
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from lab import raw_baselines
from lab.scripted_vehicle import recorded_descent, start_mission
from pdg_errors import ConfigError, PdgError
from protocol.codec import time_ms
from protocol.fleet_link import Transport
from protocol.keyfile import write_key
from protocol.link import MavlinkLink
from protocol.links import LinkOptions, vehicle_codec, vehicle_transport
from protocol.messages import (
    Setpoint,
)
from protocol.zenoh_transport import (
    open_session,
)
from service.guidance import LAWS, make_law
from service.guidance.batch import ObservationBatch, ProblemBatch, put, take
from service.guidance.problem import GuidanceProblem, Observation
from service.launcher import ServiceProcess, free_port, helper_process, wait_for_line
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
    """Microseconds per ``step`` (one vehicle) of each law on the recorded descent."""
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


def guidance_fleet_us(vehicles: int, ticks: int, repeats: int) -> dict[str, float]:
    """Microseconds per vehicle of ``step_many`` on ``vehicles`` copies of the recorded
    descent, each at its own phase (spread evenly over the descent, so the batch mixes every
    phase), over ``ticks`` steps; median over repeats. ``convex`` (one SOCP per vehicle) is
    left out."""
    observations, problem = _observations()
    phases = np.arange(vehicles) * (len(observations) - ticks) // vehicles
    problems = ProblemBatch.of([problem] * vehicles)
    out = {}
    for name in sorted(set(LAWS) - {"convex"}):
        law = make_law(name)
        state = law.reset_many(problems, ObservationBatch.of([observations[0]] * vehicles))
        last = int(phases.max())
        for tick in range(last):  # vehicle i starts last - phase_i ticks late
            local = tick - (last - phases)
            idx = np.flatnonzero(local >= 0)
            obs = ObservationBatch.of([observations[k] for k in local[idx]])
            stepped, _, _ = law.step_many(take(state, idx), obs, take(problems, idx))
            state = put(state, idx, stepped)
        batches = [ObservationBatch.of([observations[p + k] for p in phases]) for k in range(ticks)]
        samples = []
        for _ in range(repeats):
            flown = state
            start = time.perf_counter()
            for obs in batches:
                flown, _, _ = law.step_many(flown, obs, problems)
            samples.append((time.perf_counter() - start) / (ticks * vehicles) * 1e6)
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
    vehicles, ticks = ctx.pick(1000, 20), ctx.pick(20, 5)
    us = guidance_step_us(steps, repeats)
    fleet = guidance_fleet_us(vehicles, ticks, repeats)
    base = us["zemzev"]
    replan = convex_replan_ms(max(1, repeats // 2))
    data = {
        "us_per_step": us,
        "ratio_to_zemzev": {k: v / base for k, v in us.items()},
        "us_per_vehicle_many": fleet,
        "vehicles": vehicles,
        "convex_replan": replan,
        "steps": steps,
        "repeats": repeats,
    }
    rows = [
        [
            name,
            f"{value:.1f}",
            f"{value / base:.2f}",
            f"{fleet[name]:.2f}" if name in fleet else "-",
        ]
        for name, value in us.items()
    ]
    lines = [
        f"Median of {repeats} repeats of the mean over {steps} steps; `step_many` over "
        f"{vehicles} vehicles, each at its own phase of the descent, over {ticks} steps.",
        "",
        *_table(["law", "us/step", "x zemzev", f"us/vehicle at N={vehicles}"], rows),
        "",
        f"`convex` re-plan: median {replan['median_ms']:.1f} ms, p95 {replan['p95_ms']:.1f} ms, "
        f"max {replan['max_ms']:.1f} ms over {replan['replans']} re-plans at "
        f"{replan['nodes']} nodes (goal: <= 20 ms).",
    ]
    return Section(data, lines)


# --- roundtrip ------------------------------------------------------------------------------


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
        trips: dict[str, Trips] = {}
        for kind, pinger in (
            ("zenoh", raw_baselines.zenoh_trips),
            ("udp", raw_baselines.udp_trips),
        ):
            echo_port = free_port()
            log_path = ctx.work_dir / f"raw-echo-{kind}.log"
            command = [sys.executable, "-c", raw_baselines.ECHO_CODE, kind, str(echo_port)]
            echo = stack.enter_context(helper_process(command, log_path))
            wait_for_line(echo, log_path, raw_baselines.UP_LINE, START_TIMEOUT_S, f"{kind} echo")
            trips[f"{kind}_echo"] = pinger(echo_port, payload)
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
    data: dict[str, Any] = {
        **results,
        "ratio_to_echo": {
            t: {k: results[t][k] / results[f"{t}_echo"][k] for k in ("median_us", "p99_us")}
            for t in ("zenoh", "udp")
        },
        "payload_bytes": len(payload),
        "law": ROUND_TRIP_LAW,
        "signed": True,
        "service": "subprocess",
    }
    labels = {
        "zenoh_echo": ("raw zenoh callback echo", "zenoh_echo"),
        "zenoh": ("state to setpoint, zenoh", "zenoh_echo"),
        "udp_echo": ("raw UDP echo", "udp_echo"),
        "udp": ("state to setpoint, UDP", "udp_echo"),
    }
    rows = [
        [
            label,
            f"{results[key]['median_us']:.0f}",
            f"{results[key]['p99_us']:.0f}",
            f"{results[key]['median_us'] / results[base]['median_us']:.2f}",
            f"{results[key]['p99_us'] / results[base]['p99_us']:.2f}",
        ]
        for key, (label, base) in labels.items()
    ]
    lines = [
        f"{count // rounds * rounds} sequential round trips per path after {warmup} warm-up "
        f"ones, interleaved in {rounds} rounds; signed MAVLink 2, {len(payload)}-byte state "
        f"payload; the service (law `{ROUND_TRIP_LAW}`, one process per transport) and each "
        "echo in their own process, on loopback. The echoes are third-party baselines "
        "(`lab/raw_baselines.py`: zenoh-python's API and plain sockets only); each path's "
        "ratio is to the echo on its own transport.",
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


LARGE_FLEET_GRID = {"rx_m": (-1800.0, 2000.0, 200.0), "vx_m_s": (60.0, 150.0, 10.0)}
"""The large lockstep fleet: case 1's 20 downrange positions times 10 downrange speeds."""


def _large_fleet_scenario(path: Path, quick: bool) -> Path:
    """The paper's scenario with one case of 200 initial states (quick: 4): the large
    lockstep fleet."""
    text = resources.files("sim_vehicle").joinpath("scenarios/paper.toml").read_text()
    start = text.index("[[cases]]")
    (x0, x1, dx), (v0, v1, dv) = LARGE_FLEET_GRID["rx_m"], LARGE_FLEET_GRID["vx_m_s"]
    if quick:  # 2 x 2 in the middle of the grid
        x0, v0 = 0.0, 100.0
        x1, v1 = x0 + dx, v0 + dv
    grid = (
        f"rx_m = {{ start = {x0}, stop = {x1}, step = {dx} }}, rz_m = 1500.0, "
        f"vx_m_s = {{ start = {v0}, stop = {v1}, step = {dv} }}, vz_m_s = -75.0"
    )
    path.write_text(
        text[:start]
        + f'[[cases]]\nid = {LOCKSTEP_CASE}\nname = "large lockstep fleet"\ngrid = {{ {grid} }}\n'
    )
    return path


def _fly_lockstep(
    ctx: Context,
    link: LinkOptions,
    ics: tuple[int, ...] | None,
    tag: str,
    scenario: Path | None = None,
) -> dict[str, Any]:
    from sim_vehicle.app import VehicleRunConfig, fly_all, vehicle_name

    out = ctx.work_dir / tag
    config = VehicleRunConfig(
        scenario_path=scenario,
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
        tlog_descent_wall_s(out / f"{vehicle_name(tag, LOCKSTEP_CASE, s.vehicle.ic)}.tlog")
        for s in summaries
    ]
    wall = max(s[1] for s in stamps) - min(s[0] for s in stamps)
    sim = max(s.vehicle.outcome.t_end_s for s in summaries if s.vehicle.outcome is not None)
    flown = sum(s.vehicle.outcome.t_end_s for s in summaries if s.vehicle.outcome is not None)
    return {
        "vehicles": len(summaries),
        "sim_s": sim,
        "wall_s": wall,
        "x_realtime": sim / wall,
        "vehicle_x_realtime": flown / wall,
        "landed": sum(s.landed for s in summaries),
    }


def lockstep_section(ctx: Context) -> Section:
    """One vehicle, case 1's 20, and a fleet of 200 (quick: 2 and 4), each flown to its end
    against one service process; "vehicle-s per s" counts the sim seconds every vehicle flew."""
    port = free_port()
    link = LinkOptions(port=port, key_file=ctx.key_file)
    n = len(load_scenario().case(LOCKSTEP_CASE).initial_states)
    fleet = tuple(range(ctx.pick(n, 2)))
    large = _large_fleet_scenario(ctx.work_dir / "large-fleet.toml", ctx.config.quick)
    with ServiceProcess(ctx.work_dir, port, key_file=ctx.key_file, name="service-lockstep"):
        runs = {
            "one": _fly_lockstep(ctx, link, (n // 2,), "lockstep-one"),
            "fleet": _fly_lockstep(ctx, link, fleet, "lockstep-fleet"),
            "large_fleet": _fly_lockstep(ctx, link, None, "lockstep-large", large),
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
        f"Lockstep descents over zenoh (signed), one service process (default law): one "
        f"vehicle and all of case {LOCKSTEP_CASE}, then a fleet over a grid of case "
        f"{LOCKSTEP_CASE}'s positions and downrange speeds. Wall time from the first state sent "
        "to the last frame, from the tlogs; vehicle-s per s = the sim seconds all vehicles flew "
        "/ that wall time.",
        "",
        *_table(["vehicles", "sim s", "wall s", "x realtime", "vehicle-s per s", "landed"], rows),
    ]
    return Section({**runs, "case": LOCKSTEP_CASE, "transport": "zenoh"}, lines)


# --- campaign -------------------------------------------------------------------------------


def campaign_section(ctx: Context) -> Section:
    """The in-process campaign (``pdg campaign``) twice on every CPU: with a fresh reference
    cache (every reference solved) and again on the cache it filled (none solved). The SITL
    campaign (``pdg campaign --sitl``) takes minutes per thousand draws and is not run here."""
    from sim_vehicle.campaign import CampaignConfig, fly_campaign

    draws = ctx.pick(1000, 8)
    workers = os.cpu_count() or 1
    cache_dir = ctx.work_dir / "reference-cache"
    config = CampaignConfig(draws=draws, workers=workers, quiet=True, cache_dir=cache_dir)
    runs: dict[str, dict[str, Any]] = {}
    for name in ("cold", "warm"):
        start = time.perf_counter()
        done = fly_campaign(config, load_scenario())
        wall = time.perf_counter() - start
        assert done.cache is not None
        runs[name] = {
            "wall_s": wall,
            "s_per_draw": wall / len(done.records),
            "flights_done_s": done.flight_wall_s,
            # the cold run solves every reference, the warm one reads every one
            "references_solved" if name == "cold" else "references_cached": (
                done.cache["misses"] if name == "cold" else done.cache["hits"]
            ),
        }
    data = {
        "draws": draws,
        "workers": workers,
        "law": config.law,
        "reference": config.reference,
        "flights": "batched",
        **runs["cold"],
        "warm": runs["warm"],
    }
    rows = [
        [
            f"{name} ({'fresh cache' if name == 'cold' else 'the cache it filled'})",
            str(draws),
            str(workers),
            config.law,
            f"{run.get('references_solved', 0)} solved, {run.get('references_cached', 0)} cached",
            f"{run['flights_done_s']:.1f}",
            f"{run['wall_s']:.1f}",
            f"{run['s_per_draw']:.3f}",
        ]
        for name, run in runs.items()
    ]
    lines = [
        "Draws flown in batches (`step_many` against `propagate_many`) and fuel-optimal "
        "references solved in parallel on spawned workers; the second run reads every "
        "reference from the cache the first one filled (the records are the same).",
        "",
        *_table(
            [
                "run",
                "draws",
                "workers",
                "law",
                "fuel-optimal references",
                "flights done s",
                "wall s",
                "s per draw",
            ],
            rows,
        ),
        "",
        "Through the real SITL (a `pdg service` process and a lockstep fleet over signed zenoh, "
        "each draw checked against its in-process flight): `pdg campaign --sitl --draws 1000`.",
    ]
    return Section(data, lines)


# --- fleet capacity and faults ---------------------------------------------------------------

TRANSPORTS: tuple[Transport, ...] = ("zenoh", "udp")


def capacity_section(ctx: Context) -> Section:
    """The fleet capacity (``pdg lab capacity``) over zenoh and over UDP: the most replayed vehicles
    one service answers at 10 Hz with p99 state-to-setpoint latency under 20 ms and no failsafe
    trigger, with the load generator's own CPU per state; beside it, in the same run, the floor
    at the capacity N (the same generator against a bare echo on zenoh's API or plain sockets,
    :mod:`lab.raw_baselines`); and each transport's service-endpoint floor (``pdg lab floor``),
    an echo on the service's own endpoint at 250, 500 and 1000 vehicles (quick: N = 5 and 10,
    and echoes of 5, for 2 s each; figures meaningless). The zenoh figures keep their top-level
    keys; UDP's are under ``udp``."""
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
        "failsafe trigger; the load generator shares the machine, its CPU is shown). The last "
        "row of each table is the floor at the capacity N: the same generator against a bare "
        "echo (zenoh: a subscriber on every vehicle's key answering with `session.put`; UDP: a "
        "socket sending each datagram back), which returns every state as it came.",
    ]
    header = [
        "N",
        "p50 ms",
        "p99 ms",
        "failsafe",
        "service CPU",
        "generator CPU",
        "generator us/state",
        "ok",
    ]
    for transport in TRANSPORTS:
        result = results[transport]
        rows = [_capacity_row(r, "yes" if r["ok"] else "no") for r in result["tried"]]
        if result.get("floor") is not None:
            rows.append(_capacity_row(result["floor"], f"floor ({result['floor']['echo']} echo)"))
        lines += ["", f"Over {transport}:", "", *_table(header, rows)]
    lines += [
        "",
        "Service-endpoint floor: an echo holding the service's own endpoint sends every state "
        "straight back; its CPU per state answered is what the transport alone costs a service.",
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
        "capacity_floor": zenoh.get("floor"),
        "udp": {
            **{k: results["udp"][k] for k in ("capacity", "at_capacity", "tried")},
            "capacity_floor": results["udp"].get("floor"),
        },
        "floor": floors,
    }
    return Section(data, lines)


def _capacity_row(r: dict[str, Any], verdict: str) -> list[str]:
    """One N of the capacity search, or the floor (its echo's CPU where a service's is)."""
    far = r["echo_cpu"] if "echo" in r else r["service_cpu"]
    return [
        str(r["n"]),
        _fmt(r["p50_ms"], ".2f"),
        _fmt(r["p99_ms"], ".2f"),
        str(r["failsafe_triggers"]),
        _fmt(far, ".2f"),
        _fmt(r["generator_cpu"], ".2f"),
        _fmt(r.get("generator_us_per_state"), ".0f"),
        verdict,
    ]


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def _run_fault_sweep(ctx: Context) -> Path:
    """Fly ``pdg faults`` into ``faults/`` beside the report (quick: one grid cell, the 5 s
    outages, the restart over zenoh, one lander each, at speed 4) and return its JSON."""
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
            restart_transports=("zenoh",),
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
