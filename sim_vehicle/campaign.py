"""``pdg campaign``: a Monte Carlo campaign of one law over dispersed descents, in parallel.

Draw ``i`` of seed ``s`` takes its dispersion (:mod:`sim_vehicle.dispersion`) from
``default_rng([s, i])`` and its flight's disturbance noise from ``default_rng([s, i, 1])``, so
a draw's record does not depend on the worker count, the batching or the chunking. With the
disturbance off (``disturbance=False``, ``--no-disturbance``) every draw is the same draw with
its amplitude and noise sigma set to 0 (the same variates are taken, so the initial states and
vehicles do not change; a ``[truth]``'s bias stays: it is model mismatch). The draws
lie inside the scenario's family envelope (its ``[dispersion]``, else the bounding box of its
initial states: :func:`~sim_vehicle.dispersion.envelope`), and every flight, in-process or
SITL, flies the scenario's ``[truth]`` on top of its dispersed vehicle (the law and the
reference see the dispersed vehicle as announced).

Two kinds of work make a campaign, spread over a :class:`~concurrent.futures.ProcessPoolExecutor`
(spawned workers) or flown in this process with one worker:

* flights: the draws are flown in batches, every draw of a batch at once
  (:func:`sim_vehicle.batch_flight.fly_many`: the law's ``step_many`` against
  ``propagate_many``), each row bit for bit the scalar closed loop
  (:func:`sim_vehicle.closed_loop.fly`) of that draw alone. A law without the batch interface
  is flown draw by draw. A record's ``wall_s`` is its batch's wall time over its draw count.
  With ``sitl`` the flights go instead through a real ``pdg service`` process and a SITL fleet
  over signed zenoh (:mod:`sim_vehicle.sitl_campaign`), and the in-process batch is flown
  beside them to check that every draw's outcome is the same.
* references: unless disabled, each draw's fuel-optimal reference (:mod:`sim_vehicle.reference`,
  disturbance off) is solved for its dispersed vehicle, coarse first and finely only where
  needed (:func:`~sim_vehicle.reference.solve_draw_reference`), in chunks across the workers
  (each compiles each SOCP size once). With a cache folder, a reference already solved for the
  same vehicle, mission, initial state and solver is read from it instead
  (:mod:`sim_vehicle.reference_cache`); the records are the same either way, and a record's
  ``reference_wall_s`` is what its solve took when it was made.

A draw is ``feasible: true`` only when its reference is certified
(:mod:`sim_vehicle.certification`: the relaxation is lossless and the reference's thrust, flown
open loop, lands). A draw whose reference is not solved (almost always ``infeasible``: no
admissible descent exists) or not certified (``not_lossless``, ``not_landed``: the solution's
fuel is fictitious or its thrust does not land the vehicle) is recorded with
``feasible: false`` and left out of the law's statistics, counted apart as infeasible or
uncertified; it is not a failure of the law. Without the reference ``feasible`` is null and
every draw counts.

The reference's verdict and fuel are those of a discretised problem (see
:data:`~sim_vehicle.reference.REFERENCE_NODES`): accurate to ~0.05 % for the bulk of draws,
but near the edge of feasibility even the 500-node solve can sit a few percent above the
continuous optimum.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from concurrent.futures import wait as wait_futures
from dataclasses import asdict, dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from pdg_errors import ConfigError
from service import announcement as service_announcement
from service.guidance import DEFAULT_LAW, LAWS, make_law
from sim_vehicle import announcement as vehicle_announcement
from sim_vehicle import certification, dynamics
from sim_vehicle import outcome as scoring
from sim_vehicle import reference as reference_module
from sim_vehicle.batch_flight import fly_many, supports_batches
from sim_vehicle.certification import NOT_LANDED, NOT_LOSSLESS, UNCERTIFIED
from sim_vehicle.closed_loop import fly
from sim_vehicle.dispersion import Dispersion, Draw, dispersion_rng, draw, envelope, flight_rng
from sim_vehicle.records import Record
from sim_vehicle.reference import (
    REFERENCE_NODES,
    REFINE_NODES,
    REFINE_TOLERANCE,
    draw_reference_settings,
    fuel_ratio,
    solve_draw_reference,
)
from sim_vehicle.reference_cache import (
    CachedReference,
    ReferenceCache,
    reference_key,
    solver_fingerprint,
)
from sim_vehicle.scenario import Scenario, load_scenario
from sim_vehicle.terminal_output import progress_bar, table_stream, write_json

__all__ = [
    "REFERENCE_NODES",
    "REFINE_NODES",
    "REFINE_TOLERANCE",
    "CampaignConfig",
    "CampaignRun",
    "campaign_draw",
    "campaign_pool",
    "fly_campaign",
    "json_safe",
    "run",
    "run_campaign",
    "solve_draw_reference",
    "summarise",
    "wilson_interval",
]

MAX_FLIGHT_BATCH = 512
"""Draws flown together in one batch at most (a batch holds every state it flew: ~20 kB a
draw)."""
REFERENCE_CHUNK = 8
"""Draws per reference task: small, so that the few slow fine-grid solves spread evenly."""
SITL_WAVE = 200
"""Vehicles a SITL campaign flies at once by default (MAVLink system ids 1..249 are free)."""

TAIL_STATS = ("miss_m", "touchdown_speed_m_s", "fuel_ratio")
"""Reported as p50, p95, p99 and max."""

WALL_FIELDS = ("wall_s", "reference_wall_s")
"""The record fields that are wall times: they differ from run to run, nothing else does."""


@dataclass(frozen=True)
class CampaignConfig:
    law: str = DEFAULT_LAW
    law_params: Mapping[str, Any] = field(default_factory=dict)
    """The law's parameter overrides (:func:`service.guidance.make_law`); in-process only."""
    draws: int = 1000
    seed: int = 0
    workers: int | None = None
    """Worker processes; ``None`` is ``os.cpu_count()``; 1 flies in this process."""
    json_path: str | None = None
    plots_dir: Path | None = None
    reference: bool = True
    reference_nodes: int = REFERENCE_NODES
    refine_nodes: int = REFINE_NODES
    scenario_path: Path | None = None
    dispersion: Dispersion | None = None
    """The draws' envelope; None: the scenario's (:func:`~sim_vehicle.dispersion.envelope`)."""
    quiet: bool = False
    cache_dir: Path | None = None
    """Reference cache folder (:mod:`sim_vehicle.reference_cache`); None: no cache."""
    batched: bool = True
    """Fly the draws of a batch together (``step_many``); False: one by one (``fly``)."""
    sitl: bool = False
    """Fly the draws through a ``pdg service`` process and a SITL fleet over zenoh."""
    sitl_dir: Path | None = None
    """Where the SITL run's service config, log, stats and signing key go; None: a temporary
    folder, removed afterwards."""
    sitl_wave: int = SITL_WAVE
    """SITL vehicles flown at once."""
    disturbance: bool = True
    """False: every draw flies with its disturbance off (amplitude and sigma 0)."""

    def __post_init__(self) -> None:
        if self.law not in LAWS:
            raise ConfigError("law", f"unknown law {self.law!r}; choose one of {sorted(LAWS)}")
        make_law(self.law, **self.law_params)  # a bad parameter is a ConfigError law_params
        if self.sitl and self.law_params:
            raise ConfigError("law_params", "not supported with sitl (the service flies defaults)")
        if self.draws < 1:
            raise ConfigError("draws", f"must be >= 1, got {self.draws}")
        if self.seed < 0:
            raise ConfigError("seed", f"must be >= 0, got {self.seed}")
        if self.workers is not None and self.workers < 1:
            raise ConfigError("workers", f"must be >= 1, got {self.workers}")
        if self.reference_nodes < 2:
            raise ConfigError("reference_nodes", f"must be >= 2, got {self.reference_nodes}")
        if self.refine_nodes <= 2 * self.reference_nodes:
            raise ConfigError("refine_nodes", "must be more than twice reference_nodes")
        if not 1 <= self.sitl_wave <= 249:
            raise ConfigError("sitl_wave", f"must be in 1..249, got {self.sitl_wave}")


# --- the two kinds of task --------------------------------------------------------------------


@dataclass(frozen=True)
class FlightTask:
    """Fly the draws ``indices`` (picklable: a worker's whole input)."""

    law: str
    seed: int
    indices: tuple[int, ...]
    scenario: Scenario
    dispersion: Dispersion
    batched: bool = True
    law_params: Mapping[str, Any] = field(default_factory=dict)
    disturbance: bool = True


@dataclass(frozen=True)
class FlightPart:
    """What a record takes from a draw's flight."""

    index: int
    outcome: dict[str, Any]
    wall_s: float


@dataclass(frozen=True)
class ReferenceTask:
    """Solve the references of the draws ``indices``."""

    seed: int
    indices: tuple[int, ...]
    scenario: Scenario
    dispersion: Dispersion
    nodes: int
    refine_nodes: int


def campaign_draw(
    spec: Dispersion, scenario: Scenario, seed: int, index: int, disturbance: bool = True
) -> Draw:
    """Draw ``index`` of seed ``seed``; with ``disturbance`` false, the same draw with its
    disturbance off."""
    d = draw(spec, scenario, dispersion_rng(seed, index))
    return d if disturbance else replace(d, disturbance=d.disturbance.off)


def fly_task(task: FlightTask) -> list[FlightPart]:
    """Worker entry point: fly the task's draws, together when the law allows."""
    law = make_law(task.law, **task.law_params)
    draws = [
        campaign_draw(task.dispersion, task.scenario, task.seed, i, task.disturbance)
        for i in task.indices
    ]
    mission = task.scenario.mission
    if task.batched and supports_batches(law):
        start = time.perf_counter()
        flown = fly_many(
            law,
            [d.vehicle for d in draws],
            mission,
            [d.disturbance for d in draws],
            [d.initial for d in draws],
            [flight_rng(task.seed, i) for i in task.indices],
            task.scenario.truth,
        )
        wall = (time.perf_counter() - start) / len(draws)
        return [
            FlightPart(i, f.outcome.as_dict(), wall)
            for i, f in zip(task.indices, flown, strict=True)
        ]
    parts = []
    for i, d in zip(task.indices, draws, strict=True):
        rng = flight_rng(task.seed, i)
        result = fly(law, d.vehicle, mission, d.disturbance, d.initial, rng, task.scenario.truth)
        parts.append(FlightPart(i, result.outcome.as_dict(), result.wall_s))
    return parts


def solve_task(task: ReferenceTask) -> list[tuple[int, CachedReference]]:
    """Worker entry point: each draw's reference, as the record keeps it."""
    out = []
    for i in task.indices:
        d = campaign_draw(task.dispersion, task.scenario, task.seed, i)
        start = time.perf_counter()
        ref = solve_draw_reference(
            replace(task.scenario, vehicle=d.vehicle), d.initial, task.nodes, task.refine_nodes
        )
        wall = time.perf_counter() - start
        cert = ref.certificate
        entry = CachedReference(
            status=cert.status,
            fuel_kg=float(ref.result.fuel_kg),
            nodes=ref.nodes,
            wall_s=wall,
            solver_status=cert.solver_status,
            slack_max_m_s2=cert.slack_max_m_s2,
            open_loop_miss_m=cert.open_loop_miss_m,
            open_loop_speed_m_s=cert.open_loop_speed_m_s,
            open_loop_min_cone_margin_m=cert.open_loop_min_cone_margin_m,
        )
        out.append((i, entry))
    return out


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def make_record(
    law: str,
    seed: int,
    index: int,
    d: Draw,
    flight: FlightPart,
    reference: CachedReference | None,
    refine_nodes: int,
) -> Record:
    """Draw ``index``'s record: its dispersion, its flight's outcome and its reference.

    ``feasible`` is true only for a certified reference; the ``reference_*`` fields carry its
    certified and solver statuses, slack and open-loop flight, and the fuel and ``fuel_ratio``
    only when certified.
    """
    record: Record = {
        "draw": index,
        "law": law,
        "seed": seed,
        **d.parameters(),
        **flight.outcome,
        "wall_s": flight.wall_s,
        "feasible": None,
        "reference_status": None,
        "reference_solver_status": None,
        "reference_fuel_kg": None,
        "fuel_ratio": None,
        "reference_nodes": None,
        "reference_refined": None,
        "reference_slack_max_m_s2": None,
        "reference_open_loop_miss_m": None,
        "reference_open_loop_speed_m_s": None,
        "reference_open_loop_min_cone_margin_m": None,
        "reference_wall_s": None,
    }
    if reference is not None:
        certified = reference.certified
        record.update(
            feasible=certified,
            reference_status=reference.status,
            reference_solver_status=reference.solver_status,
            reference_nodes=reference.nodes,
            reference_refined=reference.nodes == refine_nodes,
            reference_slack_max_m_s2=_finite(reference.slack_max_m_s2),
            reference_open_loop_miss_m=_finite(reference.open_loop_miss_m),
            reference_open_loop_speed_m_s=_finite(reference.open_loop_speed_m_s),
            reference_open_loop_min_cone_margin_m=_finite(reference.open_loop_min_cone_margin_m),
            reference_wall_s=reference.wall_s,
        )
        ratio = fuel_ratio(flight.outcome["fuel_kg"], reference.fuel_kg if certified else None)
        if ratio is not None:
            record["reference_fuel_kg"] = float(reference.fuel_kg)
            record["fuel_ratio"] = ratio
    return record


# --- planning and running ---------------------------------------------------------------------


def dispersion_of(config: CampaignConfig, scenario: Scenario) -> Dispersion:
    """The campaign's envelope: the config's, else the scenario's family envelope."""
    return config.dispersion if config.dispersion is not None else envelope(scenario)


def flight_tasks(config: CampaignConfig, scenario: Scenario, workers: int) -> list[FlightTask]:
    """The draws in contiguous batches: at least one per worker, at most MAX_FLIGHT_BATCH each."""
    count = max(workers, math.ceil(config.draws / MAX_FLIGHT_BATCH))
    size = max(1, math.ceil(config.draws / count))
    return [
        FlightTask(
            config.law,
            config.seed,
            tuple(range(start, min(start + size, config.draws))),
            scenario,
            dispersion_of(config, scenario),
            config.batched,
            dict(config.law_params),
            config.disturbance,
        )
        for start in range(0, config.draws, size)
    ]


def reference_tasks(
    config: CampaignConfig, scenario: Scenario, indices: Sequence[int]
) -> list[ReferenceTask]:
    return [
        ReferenceTask(
            config.seed,
            tuple(indices[k : k + REFERENCE_CHUNK]),
            scenario,
            dispersion_of(config, scenario),
            config.reference_nodes,
            config.refine_nodes,
        )
        for k in range(0, len(indices), REFERENCE_CHUNK)
    ]


@dataclass
class CampaignRun:
    """A campaign's records, and how they were made."""

    records: list[Record]
    workers: int
    cache: dict[str, Any] | None = None
    """The reference cache's folder, hits and misses; None without a cache."""
    flight_wall_s: float = 0.0
    """Wall seconds from the start until the last flight ended."""
    sitl: dict[str, Any] | None = None
    """The SITL run's figures (:mod:`sim_vehicle.sitl_campaign`); None in-process."""


class _Progress:
    """One bar tick per draw once all its parts (flight, reference) are in; thread-safe."""

    def __init__(self, bar: Any, draws: int, parts: int) -> None:
        self._bar = bar
        self._left = [parts] * draws
        self._lock = threading.Lock()

    def done(self, indices: Sequence[int]) -> None:
        with self._lock:
            ticks = 0
            for i in indices:
                self._left[i] -= 1
                ticks += self._left[i] == 0
            if ticks:
                self._bar.update(ticks)


def campaign_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` spawned processes that several campaigns may share
    (:func:`fly_campaign`'s ``executor``: each worker compiles each SOCP size once)."""
    # spawn, not fork: the parent may hold threads (zenoh, BLAS) that fork would not copy
    return ProcessPoolExecutor(workers, mp_context=get_context("spawn"))


def fly_campaign(
    config: CampaignConfig,
    scenario: Scenario,
    progress: TextIO | None = None,
    *,
    label: str | None = None,
    executor: Executor | None = None,
) -> CampaignRun:
    """Fly every draw and solve its reference; the records sorted by draw index.

    ``label`` names the progress bar (default: the law and seed); ``executor`` runs the tasks
    (a :func:`campaign_pool`) instead of a pool of the config's workers made for this call.
    """
    start = time.perf_counter()
    workers = config.workers or os.cpu_count() or 1
    cache = ReferenceCache(config.cache_dir) if config.cache_dir and config.reference else None
    spec = dispersion_of(config, scenario)
    draws = [
        campaign_draw(spec, scenario, config.seed, i, config.disturbance)
        for i in range(config.draws)
    ]
    references: dict[int, CachedReference] = {}
    keys: dict[int, str] = {}
    if config.reference and cache is not None:
        settings = draw_reference_settings(config.reference_nodes, config.refine_nodes)
        fingerprint = solver_fingerprint(
            reference_module,
            certification,
            dynamics,
            scoring,
            vehicle_announcement,
            service_announcement,
        )
        for i, d in enumerate(draws):
            keys[i] = reference_key(d.vehicle, scenario.mission, d.initial, settings, fingerprint)
            hit = cache.get(keys[i])
            if hit is not None:
                references[i] = hit
    unsolved = [i for i in range(config.draws) if config.reference and i not in references]
    flights: dict[int, FlightPart] = {}
    flight_end = [start]
    sitl_result: dict[str, Any] | None = None
    if label is None:
        label = f"{config.law} seed {config.seed}" + (" sitl" if config.sitl else "")
    with progress_bar(progress, config.draws, label, "draw") as bar:
        tracker = _Progress(bar, config.draws, 2 if config.reference else 1)
        tracker.done(sorted(references))

        def took_flights(parts: list[FlightPart], counted: bool = False) -> None:
            for part in parts:
                flights[part.index] = part
            flight_end[0] = time.perf_counter()
            if not counted:  # else ticked one by one as they landed
                tracker.done([p.index for p in parts])

        def took_references(solved: list[tuple[int, CachedReference]]) -> None:
            for i, ref in solved:
                references[i] = ref
                if cache is not None:
                    cache.put(keys[i], ref)
            tracker.done([i for i, _ in solved])

        ftasks = flight_tasks(config, scenario, workers)
        rtasks = reference_tasks(config, scenario, unsolved)
        if config.sitl:
            sitl_result = _fly_sitl_campaign(
                config,
                scenario,
                draws,
                workers,
                ftasks,
                rtasks,
                took_flights,
                took_references,
                tracker.done,
            )
        elif workers == 1 and executor is None:
            for ftask in ftasks:
                took_flights(fly_task(ftask))
            for rtask in rtasks:
                took_references(solve_task(rtask))
        else:
            _in_pool(workers, ftasks, rtasks, took_flights, took_references, lambda: None, executor)
    records = [
        make_record(
            config.law,
            config.seed,
            i,
            d,
            flights[i],
            references.get(i),
            config.refine_nodes,
        )
        for i, d in enumerate(draws)
    ]
    return CampaignRun(
        records,
        workers,
        None if cache is None else cache.counts(),
        flight_end[0] - start,
        sitl_result,
    )


def _in_pool(
    workers: int,
    ftasks: Sequence[FlightTask],
    rtasks: Sequence[ReferenceTask],
    took_flights: Callable[[list[FlightPart]], None],
    took_references: Callable[[list[tuple[int, CachedReference]]], None],
    meanwhile: Callable[[], None],
    executor: Executor | None = None,
) -> None:
    """Run the tasks on ``executor``, or else on ``workers`` spawned processes, flights first
    (the big ones), while this thread runs ``meanwhile``; each result is taken in as it comes
    (on the pool's thread)."""
    if executor is not None:
        _run_tasks(executor, ftasks, rtasks, took_flights, took_references, meanwhile)
        return
    with campaign_pool(max(1, min(workers, len(ftasks) + len(rtasks)))) as ex:
        _run_tasks(ex, ftasks, rtasks, took_flights, took_references, meanwhile)


def _run_tasks(
    ex: Executor,
    ftasks: Sequence[FlightTask],
    rtasks: Sequence[ReferenceTask],
    took_flights: Callable[[list[FlightPart]], None],
    took_references: Callable[[list[tuple[int, CachedReference]]], None],
    meanwhile: Callable[[], None],
) -> None:
    futures: list[Future[Any]] = []
    lock = threading.Lock()

    def taking(take: Callable[[Any], None]) -> Callable[[Future[Any]], None]:
        def done(future: Future[Any]) -> None:
            if future.exception() is None:
                with lock:
                    take(future.result())

        return done

    for ftask in ftasks:
        future: Future[Any] = ex.submit(fly_task, ftask)
        future.add_done_callback(taking(took_flights))
        futures.append(future)
    for rtask in rtasks:
        future = ex.submit(solve_task, rtask)
        future.add_done_callback(taking(took_references))
        futures.append(future)
    try:
        meanwhile()
        for future in futures:
            future.result()  # raises a worker's exception here
    except BaseException:
        for future in futures:  # what has not started never will
            future.cancel()
        wait_futures(futures)
        raise


def _fly_sitl_campaign(
    config: CampaignConfig,
    scenario: Scenario,
    draws: Sequence[Draw],
    workers: int,
    ftasks: Sequence[FlightTask],
    rtasks: Sequence[ReferenceTask],
    took_flights: Callable[..., None],
    took_references: Callable[[list[tuple[int, CachedReference]]], None],
    tick: Callable[[list[int]], None],
) -> dict[str, Any]:
    """The SITL flights on this thread, while the pool solves the references and flies the
    in-process batches to compare with; ``tick`` counts a draw's flight done as it lands."""
    from sim_vehicle.sitl_campaign import SitlCampaign, SitlFlight, outcome_fields

    in_process: dict[int, FlightPart] = {}

    def keep_in_process(parts: list[FlightPart]) -> None:
        for part in parts:
            in_process[part.index] = part

    sitl = SitlCampaign(config.law, config.seed, scenario, config.sitl_wave)

    def took_sitl(flown: list[SitlFlight]) -> None:
        took_flights(
            [FlightPart(f.index, outcome_fields(f.summary.outcome), f.wall_s) for f in flown],
            counted=True,
        )

    def fly_sitl() -> None:
        with _sitl_dir(config.sitl_dir) as work_dir:
            sitl.fly(list(enumerate(draws)), work_dir, took_sitl, lambda i: tick([i]))

    if workers == 1:
        for ftask in ftasks:
            keep_in_process(fly_task(ftask))
        for rtask in rtasks:
            took_references(solve_task(rtask))
        fly_sitl()
    else:
        _in_pool(workers, ftasks, rtasks, keep_in_process, took_references, fly_sitl)
    return sitl.report(in_process)


@contextlib.contextmanager
def _sitl_dir(path: Path | None) -> Iterator[Path]:
    """``path`` (created), or a temporary folder removed on leaving."""
    if path is not None:
        path.mkdir(parents=True, exist_ok=True)
        yield path
        return
    with tempfile.TemporaryDirectory(prefix="pdg-campaign-sitl-") as tmp:
        yield Path(tmp)


def run_campaign(
    config: CampaignConfig, scenario: Scenario, progress: TextIO | None = None
) -> list[Record]:
    """Fly every draw; returns the records sorted by draw index."""
    return fly_campaign(config, scenario, progress).records


def _percentiles(values: Sequence[float], which: Sequence[str]) -> dict[str, float | None]:
    """Named percentiles ("p50", "max", "min") of ``values``; None for an empty population."""
    data = np.asarray(values, dtype=float)
    out: dict[str, float | None] = {}
    for name in which:
        if data.size == 0:
            out[name] = None
        elif name == "max":
            out[name] = float(data.max())
        elif name == "min":
            out[name] = float(data.min())
        else:
            out[name] = float(np.percentile(data, float(name[1:])))
    return out


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float] | None:
    """The Wilson score interval for a binomial rate (95 % for z = 1.96)."""
    if n == 0:
        return None
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def uncertified_draws(records: Sequence[Record]) -> list[Record]:
    """The draws whose reference was solved but not certified."""
    return [r for r in records if r["reference_status"] in UNCERTIFIED]


def infeasible_draws(records: Sequence[Record]) -> list[Record]:
    """The draws whose reference the solver did not solve (almost always infeasible)."""
    return [
        r for r in records if r["feasible"] is False and r["reference_status"] not in UNCERTIFIED
    ]


def summarise(records: Sequence[Record]) -> dict[str, Any]:
    """Campaign statistics over the certified-feasible draws (``feasible`` not false).

    The other draws are counted apart, with how many the law still landed or crashed:
    ``infeasible`` (the solver found no solution) and ``uncertified`` (a solution that
    certification rejected: ``not_lossless`` or ``not_landed``). They enter no rate or
    percentile. ``fuel_ratio`` percentiles use the draws that have one.
    """
    population = [r for r in records if r["feasible"] is not False]
    uncertified = uncertified_draws(records)
    infeasible = infeasible_draws(records)
    n = len(population)
    landed = sum(bool(r["landed"]) for r in population)
    ci = wilson_interval(landed, n)
    summary: dict[str, Any] = {
        "law": records[0]["law"] if records else None,
        "seed": records[0]["seed"] if records else None,
        "draws": len(records),
        "reference": any(r["reference_status"] is not None for r in records),
        "feasible": n,
        "infeasible": len(infeasible),
        "uncertified": len(uncertified),
        "not_lossless": sum(r["reference_status"] == NOT_LOSSLESS for r in uncertified),
        "not_landed": sum(r["reference_status"] == NOT_LANDED for r in uncertified),
        "reference_status": dict(
            Counter(r["reference_status"] for r in records if r["reference_status"] is not None)
        ),
        "landed": landed,
        "landed_rate": landed / n if n else None,
        "landed_rate_ci95": list(ci) if ci else None,
        "precise": sum(bool(r["precise"]) for r in population),
        "crashed": sum(bool(r["crashed"]) for r in population),
        "cone_violated": sum(bool(r["cone_violated"]) for r in population),
        "box_violated": sum(bool(r["box_violated"]) for r in population),
        "infeasible_landed": sum(bool(r["landed"]) for r in infeasible),
        "infeasible_crashed": sum(bool(r["crashed"]) for r in infeasible),
        "uncertified_landed": sum(bool(r["landed"]) for r in uncertified),
        "uncertified_crashed": sum(bool(r["crashed"]) for r in uncertified),
        "reference_refined": sum(bool(r["reference_refined"]) for r in records),
    }
    for name in TAIL_STATS:
        values = [r[name] for r in population if r[name] is not None]
        summary[name] = _percentiles(values, ("p50", "p95", "p99", "max"))
    summary["min_glide_slope_margin_m"] = _percentiles(
        [r["min_glide_slope_margin_m"] for r in population], ("min", "p1", "p5")
    )
    walls = [r["wall_s"] for r in records]
    summary["flight_wall_s_mean"] = float(np.mean(walls)) if walls else None
    refs = [r["reference_wall_s"] for r in records if r["reference_wall_s"] is not None]
    summary["reference_wall_s_mean"] = float(np.mean(refs)) if refs else None
    return summary


def _cell(value: float | None, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def format_summary(summary: dict[str, Any]) -> str:
    """The summary as a small text table."""
    s = summary
    rate = s["landed_rate"]
    ci = s["landed_rate_ci95"]
    rate_text = "-" if rate is None else f"{rate:.1%}"
    if ci is not None:
        rate_text += f" (95 % CI {ci[0]:.1%}-{ci[1]:.1%})"
    feasible = (
        f"{s['feasible']}/{s['draws']} certified feasible; excluded: {s['infeasible']} "
        f"infeasible (the law landed {s['infeasible_landed']} and crashed "
        f"{s['infeasible_crashed']} of them), {s['uncertified']} not certified "
        f"({s['not_lossless']} not lossless, {s['not_landed']} not landed open loop; the law "
        f"landed {s['uncertified_landed']} and crashed {s['uncertified_crashed']} of them)"
        if s["reference"]
        else f"{s['draws']} draws (no reference: feasibility not checked, every draw counts)"
    )
    params = s.get("law_params")
    law = s["law"] + (f" {json.dumps(params)}" if params else "")
    off = "" if s.get("disturbance", True) else ", disturbance off"
    lines = [
        f"campaign: law {law}, seed {s['seed']}{off}, {feasible}",
        f"landed {s['landed']}/{s['feasible']}{' certified feasible' if s['reference'] else ''}"
        f" = {rate_text}; precise {s['precise']}, "
        f"crashed {s['crashed']}, cone violated {s['cone_violated']}, "
        f"box violated {s['box_violated']}",
        f"{'':<26}{'p50':>10}{'p95':>10}{'p99':>10}{'max':>10}",
    ]
    for name, fmt in (
        ("miss_m", "10.4f"),
        ("touchdown_speed_m_s", "10.4f"),
        ("fuel_ratio", "10.4f"),
    ):
        p = s[name]
        lines.append(
            f"{name:<26}" + "".join(_cell(p[k], fmt) for k in ("p50", "p95", "p99", "max"))
        )
    m = s["min_glide_slope_margin_m"]
    lines.append(f"{'':<26}{'min':>10}{'p1':>10}{'p5':>10}")
    lines.append(
        f"{'min_glide_slope_margin_m':<26}"
        + "".join(_cell(m[k], "10.2f") for k in ("min", "p1", "p5"))
    )
    if s["reference"]:
        lines.append(
            f"reference status: {s['reference_status']}; re-solved finely: {s['reference_refined']}"
        )
    return "\n".join(lines)


def write_campaign_figures(records: Sequence[Record], out_dir: Path, law: str) -> list[Path]:
    """Histograms of miss, speed, fuel ratio and cone margin, and rx0/vx0 coloured by outcome."""
    from sim_vehicle.plots import pyplot

    plt = pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    population = [r for r in records if r["feasible"] is not False]
    paths: list[Path] = []
    certified = any(r["reference_status"] is not None for r in records)
    kind = "certified-feasible draws" if certified else "draws"

    def save(fig: Any, name: str, title: str) -> None:
        fig.suptitle(f"{title}: law {law}, {len(population)} {kind}")
        fig.tight_layout()
        path = out_dir / f"campaign_{law}_{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)

    def log_hist(name: str, xlabel: str, limit: float) -> None:
        values = np.array([r[name] for r in population], dtype=float)
        fig, ax = plt.subplots(figsize=(7, 4.5))
        floor = 1e-6
        clipped = np.maximum(values, floor)
        bins = np.logspace(
            math.log10(max(floor, clipped.min(initial=1.0))),
            math.log10(max(clipped.max(initial=1.0), limit * 10)),
            50,
        )
        ax.hist(clipped, bins=bins, color="tab:blue")
        ax.axvline(limit, color="r", ls="--", label=f"landed limit {limit:g}")
        ax.set(xscale="log", xlabel=xlabel, ylabel="draws")
        ax.legend()
        save(fig, name, xlabel)

    log_hist("miss_m", "miss ||r(tf) - r*|| [m]", 1.0)
    log_hist("touchdown_speed_m_s", "touchdown speed ||v(tf)|| [m/s]", 1.0)

    ratios = [r["fuel_ratio"] for r in population if r["fuel_ratio"] is not None]
    if ratios:
        fig, ax = plt.subplots(figsize=(7, 4.5))
        ax.hist(ratios, bins=50, color="tab:green")
        ax.axvline(1.0, color="k", ls="--", label="fuel-optimal")
        ax.set(xlabel="fuel / fuel-optimal reference", ylabel="draws")
        ax.legend()
        save(fig, "fuel_ratio", "fuel ratio")

    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.hist([r["min_glide_slope_margin_m"] for r in population], bins=50, color="tab:purple")
    ax.axvline(-0.5, color="r", ls="--", label="cone tolerance -0.5 m")
    ax.set(xlabel="min glide-slope margin [m]", ylabel="draws")
    ax.legend()
    save(fig, "cone_margin", "glide-slope margin")

    fig, ax = plt.subplots(figsize=(7, 5))
    groups = (
        ("landed", "tab:green", "o", [r for r in population if r["landed"]]),
        ("not landed", "tab:red", "o", [r for r in population if not r["landed"]]),
        ("infeasible", "0.6", "x", infeasible_draws(records)),
        ("not certified", "tab:orange", "+", uncertified_draws(records)),
    )
    for label, colour, marker, group in groups:
        if group:
            ax.scatter(
                [r["rx0_m"] for r in group],
                [r["vx0_m_s"] for r in group],
                s=10,
                c=colour,
                marker=marker,
                label=f"{label} ({len(group)})",
            )
    ax.set(xlabel="rx0 [m]", ylabel="vx0 [m/s]")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3)
    save(fig, "initial_rx_vx", "outcome by initial state")
    return paths


def json_safe(value: Any) -> Any:
    """NaN and infinities become null, so the output is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


def run(config: CampaignConfig) -> int:
    """Run the campaign, print the summary, write JSON and plots. Returns the exit code: 0, or
    with ``sitl`` 1 when a SITL flight failed or differs from the in-process one."""
    scenario = load_scenario(config.scenario_path)
    table_out = table_stream(config.json_path)
    start = time.perf_counter()
    done = fly_campaign(config, scenario, None if config.quiet else sys.stderr)
    wall = time.perf_counter() - start
    records = done.records
    summary = summarise(records)
    summary.update(
        law_params=dict(config.law_params),
        disturbance=config.disturbance,
        wall_s=wall,
        workers=done.workers,
        flights="sitl" if config.sitl else ("batched" if config.batched else "one by one"),
        flight_wall_s=done.flight_wall_s,
        reference_nodes=config.reference_nodes if config.reference else None,
        refine_nodes=config.refine_nodes if config.reference else None,
        reference_cache=done.cache,
        sitl=done.sitl,
    )
    print(format_summary(summary), file=table_out)
    print(format_run(summary, len(records)), file=table_out)
    if config.json_path is not None:
        document = {
            "summary": summary,
            "dispersion": asdict(dispersion_of(config, scenario)),
            "truth": None if scenario.truth is None else asdict(scenario.truth),
            "records": records,
        }
        write_json(json_safe(document), config.json_path)
    if config.plots_dir is not None:
        write_campaign_figures(records, config.plots_dir, config.law)
    sitl = done.sitl
    if sitl is not None and (sitl["differing"] or sitl["failed"]):
        return 1
    return 0


def format_run(summary: dict[str, Any], draws: int) -> str:
    """How the campaign ran: wall time, flights, the reference cache, the SITL check."""
    s = summary
    lines = [
        f"wall {s['wall_s']:.1f} s on {s['workers']} workers ({s['wall_s'] / draws:.3f} s per "
        f"draw); flights {s['flights']}, the last done at {s['flight_wall_s']:.1f} s"
    ]
    cache = s.get("reference_cache")
    if cache is not None:
        lines.append(
            f"references: {cache['hits']} from the cache, {cache['misses']} solved "
            f"(cache {cache['dir']})"
        )
    sitl = s.get("sitl")
    if sitl is not None:
        lines.append(
            f"sitl: {sitl['vehicles']} vehicles in {sitl['waves']} waves of up to "
            f"{sitl['wave']} against one pdg service (signed zenoh, lockstep) in "
            f"{sitl['wall_s']:.1f} s; identical to the in-process flight: "
            f"{sitl['identical']}/{sitl['compared']} draws"
            + (f", differing: {sitl['differing'][:20]}" if sitl["differing"] else "")
            + (f", failed: {sitl['failed'][:20]}" if sitl["failed"] else "")
        )
    return "\n".join(lines)
