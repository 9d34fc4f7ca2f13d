"""``pdg campaign``: a Monte Carlo campaign of one law over dispersed descents, in parallel.

Draw ``i`` of seed ``s`` takes its dispersion (:mod:`sim_vehicle.dispersion`) from
``default_rng([s, i])`` and its flight's disturbance noise from ``default_rng([s, i, 1])``, so
a draw's record does not depend on the worker count or the chunking. Draws are flown in chunks
across a :class:`~concurrent.futures.ProcessPoolExecutor` (spawned workers; each builds the law
by name once per chunk and compiles each fuel-optimal SOCP size once per process).

Unless disabled, each draw's fuel-optimal reference (:mod:`sim_vehicle.reference`, disturbance
off) is solved for its dispersed vehicle, coarse first and finely only where needed (see
:func:`solve_draw_reference`). A draw whose reference is not solved (status outside
``fuel_optimal.SOLVED``, almost always ``infeasible``: no admissible descent exists) is recorded
with ``feasible: false`` and left out of the law's statistics; it is not a failure of the law.
Without the reference ``feasible`` is null and every draw counts.

The reference's verdict and fuel are those of a discretised problem (see
:data:`REFERENCE_NODES`): accurate to ~0.05 % for the bulk of draws, but near the edge of
feasibility even the 500-node solve can sit a few percent above the continuous optimum.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from pdg_errors import ConfigError
from service.guidance import DEFAULT_LAW, LAWS, GuidanceLaw, make_law
from service.guidance.fuel_optimal import FuelOptimalResult, FuelOptimalSocp
from sim_vehicle.closed_loop import fly
from sim_vehicle.dispersion import Dispersion, dispersion_rng, draw, flight_rng
from sim_vehicle.records import Record
from sim_vehicle.reference import fuel_ratio, solve_reference
from sim_vehicle.scenario import InitialState, Scenario, load_scenario
from sim_vehicle.terminal_output import progress_bar, table_stream, write_json

REFERENCE_NODES = 50
"""SOCP intervals (1 s each) of the first reference solve; it is checked at twice as many.

Away from the edge of feasibility the discretised optimum converges fast: on 33 such dispersed
draws the fuel at 50 nodes was within 0.05 % of 500 nodes (100 nodes: 0.017 %), ~0.03 s per
solve against ~0.3 s. Near the edge (the optimum rides the glide-slope cone, ~2 % of default
draws) it converges only like 1/N: 50 nodes was up to 25 % high and 100 nodes 10 %, and some
draws infeasible at 50-250 nodes are feasible at 500.
"""
REFINE_NODES = 500
"""Where the coarse solves disagree or fail, the reference is solved again at this many."""
REFINE_TOLERANCE = 1e-3
"""Relative fuel change from N to 2N nodes above which the reference is refined."""

MAX_CHUNK = 25
"""Draws per task at most; smaller when there are few draws per worker."""

TAIL_STATS = ("miss_m", "touchdown_speed_m_s", "fuel_ratio")
"""Reported as p50, p95, p99 and max."""


@dataclass(frozen=True)
class CampaignConfig:
    law: str = DEFAULT_LAW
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
    dispersion: Dispersion = field(default_factory=Dispersion)
    quiet: bool = False

    def __post_init__(self) -> None:
        if self.law not in LAWS:
            raise ConfigError("law", f"unknown law {self.law!r}; choose one of {sorted(LAWS)}")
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


@dataclass(frozen=True)
class Chunk:
    """One task for a worker: everything it needs, picklable."""

    law: str
    seed: int
    indices: tuple[int, ...]
    scenario: Scenario
    dispersion: Dispersion
    reference_nodes: int | None
    """None: no reference."""
    refine_nodes: int


_SOCPS: dict[int, FuelOptimalSocp] = {}


def _socp(nodes: int) -> FuelOptimalSocp:
    """This process's compiled SOCP for ``nodes`` (a memo: compiling costs ~1 s, solving none)."""
    socp = _SOCPS.get(nodes)
    if socp is None:
        socp = _SOCPS[nodes] = FuelOptimalSocp(nodes)
    return socp


def solve_draw_reference(
    scenario: Scenario, initial: InitialState, nodes: int, refine_nodes: int
) -> FuelOptimalResult:
    """The fuel-optimal reference of one draw, fine only where a coarse grid is not enough.

    Solve at ``nodes`` and ``2 nodes``; when both are solved and agree on the fuel to
    :data:`REFINE_TOLERANCE`, return the finer. Otherwise (either unsolved, or they disagree:
    a draw near the edge of feasibility) solve at ``refine_nodes`` and return that, so an
    infeasible verdict always comes from the fine grid.
    """

    def solve(n: int) -> FuelOptimalResult:
        return solve_reference(scenario, initial, nodes=n, socp=_socp(n))

    coarse = solve(nodes)
    if coarse.solved:
        check = solve(2 * nodes)
        if check.solved and abs(coarse.fuel_kg - check.fuel_kg) <= REFINE_TOLERANCE * abs(
            check.fuel_kg
        ):
            return check
    return solve(refine_nodes)


def fly_draw(
    law_name: str,
    law: GuidanceLaw,
    scenario: Scenario,
    spec: Dispersion,
    seed: int,
    index: int,
    reference_nodes: int | None,
    refine_nodes: int = REFINE_NODES,
) -> Record:
    """Draw ``index``, fly it, and (unless ``reference_nodes`` is None) solve its reference."""
    d = draw(spec, scenario, dispersion_rng(seed, index))
    result = fly(
        law, d.vehicle, scenario.mission, d.disturbance, d.initial, flight_rng(seed, index)
    )
    record: Record = {
        "draw": index,
        "law": law_name,
        "seed": seed,
        **d.parameters(),
        **result.outcome.as_dict(),
        "wall_s": result.wall_s,
        "feasible": None,
        "reference_status": None,
        "reference_fuel_kg": None,
        "fuel_ratio": None,
        "reference_nodes": None,
        "reference_refined": None,
        "reference_wall_s": None,
    }
    if reference_nodes is not None:
        start = time.perf_counter()
        ref = solve_draw_reference(
            replace(scenario, vehicle=d.vehicle), d.initial, reference_nodes, refine_nodes
        )
        record["reference_wall_s"] = time.perf_counter() - start
        record["reference_nodes"] = ref.nodes
        record["reference_refined"] = ref.nodes == refine_nodes
        record["reference_status"] = ref.status
        record["feasible"] = ref.solved
        ratio = fuel_ratio(result.outcome.fuel_kg, ref.fuel_kg if ref.solved else None)
        if ratio is not None:
            record["reference_fuel_kg"] = float(ref.fuel_kg)
            record["fuel_ratio"] = ratio
    return record


def fly_chunk(chunk: Chunk) -> list[Record]:
    """Worker entry point: build the law once, fly the chunk's draws."""
    law = make_law(chunk.law)
    return [
        fly_draw(
            chunk.law,
            law,
            chunk.scenario,
            chunk.dispersion,
            chunk.seed,
            i,
            chunk.reference_nodes,
            chunk.refine_nodes,
        )
        for i in chunk.indices
    ]


def chunks_of(config: CampaignConfig, scenario: Scenario, workers: int) -> list[Chunk]:
    """Split the draws into contiguous chunks, about four per worker, at most MAX_CHUNK each."""
    size = max(1, min(MAX_CHUNK, math.ceil(config.draws / (4 * workers))))
    nodes = config.reference_nodes if config.reference else None
    return [
        Chunk(
            config.law,
            config.seed,
            tuple(range(start, min(start + size, config.draws))),
            scenario,
            config.dispersion,
            nodes,
            config.refine_nodes,
        )
        for start in range(0, config.draws, size)
    ]


def run_campaign(
    config: CampaignConfig, scenario: Scenario, progress: TextIO | None = None
) -> list[Record]:
    """Fly every draw; returns the records sorted by draw index."""
    workers = config.workers or os.cpu_count() or 1
    chunks = chunks_of(config, scenario, workers)
    records: list[Record] = []
    with progress_bar(progress, config.draws, f"{config.law} seed {config.seed}", "draw") as bar:
        if workers == 1:
            for chunk in chunks:
                done = fly_chunk(chunk)
                records += done
                bar.update(len(done))
        else:
            # spawn, not fork: the parent may hold threads (zenoh, BLAS) that fork would not copy
            context = get_context("spawn")
            with ProcessPoolExecutor(min(workers, len(chunks)), mp_context=context) as ex:
                futures = [ex.submit(fly_chunk, chunk) for chunk in chunks]
                for future in as_completed(futures):
                    done = future.result()
                    records += done
                    bar.update(len(done))
    return sorted(records, key=lambda r: r["draw"])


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


def summarise(records: Sequence[Record]) -> dict[str, Any]:
    """Campaign statistics over the feasible draws (``feasible`` not false).

    Draws with ``feasible: false`` are counted apart (with how many the law still landed or
    crashed) and enter no rate or percentile. ``fuel_ratio`` percentiles use the draws that have
    one.
    """
    population = [r for r in records if r["feasible"] is not False]
    excluded = [r for r in records if r["feasible"] is False]
    n = len(population)
    landed = sum(bool(r["landed"]) for r in population)
    ci = wilson_interval(landed, n)
    summary: dict[str, Any] = {
        "law": records[0]["law"] if records else None,
        "seed": records[0]["seed"] if records else None,
        "draws": len(records),
        "reference": any(r["reference_status"] is not None for r in records),
        "feasible": n,
        "infeasible": len(excluded),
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
        "infeasible_landed": sum(bool(r["landed"]) for r in excluded),
        "infeasible_crashed": sum(bool(r["crashed"]) for r in excluded),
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
        f"{s['feasible']}/{s['draws']} feasible ({s['infeasible']} infeasible excluded; "
        f"the law landed {s['infeasible_landed']} and crashed {s['infeasible_crashed']} of them)"
        if s["reference"]
        else f"{s['draws']} draws (no reference: feasibility not checked, every draw counts)"
    )
    lines = [
        f"campaign: law {s['law']}, seed {s['seed']}, {feasible}",
        f"landed {s['landed']}/{s['feasible']} = {rate_text}; precise {s['precise']}, "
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

    def save(fig: Any, name: str, title: str) -> None:
        fig.suptitle(f"{title}: law {law}, {len(population)} feasible draws")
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
        ("infeasible", "0.6", "x", [r for r in records if r["feasible"] is False]),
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


def _json_safe(value: Any) -> Any:
    """NaN and infinities become null, so the output is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def run(config: CampaignConfig) -> int:
    """Run the campaign, print the summary, write JSON and plots. Returns the exit code."""
    scenario = load_scenario(config.scenario_path)
    table_out = table_stream(config.json_path)
    start = time.perf_counter()
    records = run_campaign(config, scenario, None if config.quiet else sys.stderr)
    wall = time.perf_counter() - start
    summary = summarise(records)
    workers = config.workers or os.cpu_count() or 1
    summary.update(
        wall_s=wall,
        workers=workers,
        reference_nodes=config.reference_nodes if config.reference else None,
        refine_nodes=config.refine_nodes if config.reference else None,
    )
    print(format_summary(summary), file=table_out)
    print(
        f"wall {wall:.1f} s on {workers} workers ({wall / len(records):.3f} s per draw)",
        file=table_out,
    )
    if config.json_path is not None:
        document = {
            "summary": summary,
            "dispersion": asdict(config.dispersion),
            "records": records,
        }
        write_json(_json_safe(document), config.json_path)
    if config.plots_dir is not None:
        write_campaign_figures(records, config.plots_dir, config.law)
    return 0
