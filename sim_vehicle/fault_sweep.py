"""``pdg faults``: what flight-link faults do to a descent, swept over a grid.

Three sections, each one realtime run of one ``pdg service`` process and a fleet of SITL
landers over zenoh (the ``pdg demo`` embedding), every cell flying its own landers:

- ``grid``: Bernoulli loss x one-way latency (uniform jitter of +-``jitter_fraction`` of it),
  both directions;
- ``outages``: a total link outage (both directions) of each duration, at the two worst
  moments: the early saturated phase (from ``EARLY_OUTAGE_START_S``) and the final approach
  (ending at tf). Outage windows are on the descent's sim clock;
- ``restart``: the service is killed (SIGKILL) mid-descent and started again; the figure is
  how many control samples pass from the first state the new process receives to the vehicle
  flying its setpoints again.

Writes ``sweep.json`` (every cell's summary and every vehicle's record), ``sweep.md`` (tables)
and ``plots/grid.png`` (heat maps of landed rate, worst miss and mean fuel ratio).
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

from pdg_errors import ConfigError
from protocol.faults import LinkFaults
from protocol.keyfile import run_key_file
from protocol.links import LinkOptions
from service.guidance import DEFAULT_LAW
from service.launcher import ServiceProcess, free_port
from sim_vehicle.app import VehicleRunConfig, fly_runs
from sim_vehicle.reference import add_fuel_ratios, reference_fuels
from sim_vehicle.runtime import VehicleRuntime
from sim_vehicle.scenario import Scenario, load_scenario
from sim_vehicle.terminal_output import table_stream, write_json

EARLY_OUTAGE_START_S = 1.0
"""Early outages start here: the guidance has begun and a hard descent is still at the box
(case 1 IC 19 under ``critic-cone`` flies both axes saturated from 0 to 3.2 s)."""
SECTIONS = ("grid", "outages", "restart")
MAX_LANDERS = 249
"""Landers in one section's run: MAVLink system ids 1..249 (250 is the service)."""
HOLD_EVENT = "setpoints stale: holding the last setpoint"
FALLBACK_EVENT = "setpoint loss: onboard fallback law engaged"
RESTORED_EVENT = "guidance setpoints restored"
_RESPONSE_KEYS = {
    HOLD_EVENT: "hold_s",
    FALLBACK_EVENT: "fallback_s",
    RESTORED_EVENT: "guided_again_s",
}


@dataclass(frozen=True)
class Cell:
    """One fault condition, flown by ``len(ics)`` landers."""

    section: str
    label: str
    loss: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    outage: tuple[float, float] | None = None
    moment: str | None = None

    def link_faults(self) -> LinkFaults | None:
        if self.section == "restart":
            return None
        return LinkFaults(
            bernoulli_loss=self.loss,
            delay_s=self.latency_ms * 1e-3,
            jitter_s=self.jitter_ms * 1e-3,
            outages=() if self.outage is None else (self.outage,),
        )

    def describe(self) -> dict[str, Any]:
        return {
            "section": self.section,
            "label": self.label,
            "loss": self.loss,
            "latency_ms": self.latency_ms,
            "jitter_ms": self.jitter_ms,
            "outage_s": None if self.outage is None else list(self.outage),
            "moment": self.moment,
        }


@dataclass(frozen=True)
class SweepConfig:
    cases: tuple[int, ...] | None = (1,)
    """Case ids, each swept on its own (into ``out_dir/case<N>`` when there are several);
    None: every case of the scenario."""
    ics: tuple[int, ...] = (0, 5, 10, 15, 19)
    seed: int = 0
    law: str = DEFAULT_LAW
    speed: float = 1.0
    losses: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.5)
    latencies_ms: tuple[float, ...] = (0.0, 50.0, 100.0, 200.0)
    jitter_fraction: float = 0.5
    outage_durations_s: tuple[float, ...] = (0.5, 1.0, 2.0, 5.0)
    restart_at_s: float = 25.0
    sections: tuple[str, ...] = SECTIONS
    scenario_path: Path | None = None
    out_dir: Path = Path("out/faults")
    plots_dir: Path | None = None
    """Where the heat maps go; None: no plots."""
    fuel_ratio: bool = True
    vehicle: VehicleRunConfig = field(default_factory=VehicleRunConfig)

    @property
    def case_id(self) -> int:
        """The case of a one-case sweep (what :func:`run` hands each case)."""
        if self.cases is None or len(self.cases) != 1:
            raise ValueError("a sweep of one case was expected")
        return self.cases[0]


def cells(config: SweepConfig, tf_s: float) -> dict[str, list[Cell]]:
    """The cells of each section of ``config``."""
    out: dict[str, list[Cell]] = {}
    if "grid" in config.sections:
        out["grid"] = [
            Cell(
                "grid",
                f"loss{round(loss * 100):02d}-lat{round(lat):03d}",
                loss=loss,
                latency_ms=lat,
                jitter_ms=lat * config.jitter_fraction,
            )
            for loss in config.losses
            for lat in config.latencies_ms
        ]
    if "outages" in config.sections:
        out["outages"] = [
            Cell("outages", f"{moment}-{d:g}s".replace(".", "p"), outage=window, moment=moment)
            for d in config.outage_durations_s
            for moment, window in (
                ("early", (EARLY_OUTAGE_START_S, EARLY_OUTAGE_START_S + d)),
                ("final", (tf_s - d, tf_s)),
            )
        ]
    if "restart" in config.sections:
        out["restart"] = [Cell("restart", f"restart-{config.restart_at_s:g}s".replace(".", "p"))]
    return out


# -- the service processes -------------------------------------------------------------------
class RestartableService:
    """The section's ``pdg service``; :meth:`restart` kills it (SIGKILL) and starts the next
    generation on the same port. Generation n writes ``service-<n>.log`` and its stats to
    ``service-<n>.json``."""

    def __init__(self, out: Path, port: int, law: str, key_file: Path | None) -> None:
        self._out, self._port, self._law, self._key_file = out, port, law, key_file
        self.generations: list[ServiceProcess] = []
        self._start()

    def _start(self) -> None:
        self.generations.append(
            ServiceProcess(
                self._out,
                self._port,
                law=self._law,
                key_file=self._key_file,
                name=f"service-{len(self.generations) + 1}",
            )
        )

    def restart(self) -> None:
        self.generations[-1].kill()
        self._start()

    def stop(self) -> None:
        self.generations[-1].stop()

    def stats(self, generation: int) -> dict[str, Any]:
        return self.generations[generation - 1].stats()


def restart_when(
    services: RestartableService, at_s: float, stop: threading.Event
) -> Callable[[list[VehicleRuntime]], None]:
    """A fleet watcher that restarts the service once every lander has flown ``at_s``."""

    def watch(runtimes: list[VehicleRuntime]) -> None:
        while not stop.is_set():
            times = [r.descent_time_s for r in runtimes if not r.finished]
            if not times:
                return
            if all(t is not None and t >= at_s for t in times):
                services.restart()
                return
            time.sleep(0.01)

    return watch


# -- one section -----------------------------------------------------------------------------
def fly_section(
    config: SweepConfig, section: str, section_cells: Sequence[Cell], dt_s: float
) -> list[list[dict[str, Any]]]:
    """Fly every cell of ``section`` in one realtime run (control sample ``dt_s``); the vehicle
    summaries' JSON records per cell, with the section's own fields added."""
    out = config.out_dir / section
    out.mkdir(parents=True, exist_ok=True)
    port = free_port()
    key_file = run_key_file(out)
    runs = []
    for k, cell in enumerate(section_cells):
        faults = cell.link_faults()
        link = LinkOptions(
            port=port, key_file=key_file, uplink_faults=faults, downlink_faults=faults
        )
        runs.append(
            replace(
                config.vehicle,
                scenario_path=config.scenario_path,
                case_id=config.case_id,
                ics=config.ics,
                seed=config.seed,
                mode="realtime",
                speed=config.speed,
                name_prefix=cell.label,
                system_ids=tuple(1 + k * len(config.ics) + j for j in range(len(config.ics))),
                law_label=config.law,
                out_dir=out / cell.label,
                link=link,
            )
        )
    stop = threading.Event()
    services = RestartableService(out, port, config.law, key_file)
    try:
        watch = restart_when(services, config.restart_at_s, stop) if section == "restart" else None
        summaries = [[s.as_dict() for s in run] for run in fly_runs(runs, stop, watch)]
    finally:
        stop.set()
        services.stop()
    if section == "restart":
        for summary in summaries[0]:
            summary["restart"] = restart_record(summary, services.stats(2), dt_s)
    for cell, cell_summaries in zip(section_cells, summaries, strict=True):
        if cell.outage is not None:
            for summary in cell_summaries:
                summary["failsafe_response"] = failsafe_response(summary, cell.outage[0])
    return summaries


def failsafe_response(summary: dict[str, Any], since_s: float) -> dict[str, float | None]:
    """Sim times of the vehicle's first HOLD, FALLBACK and return to its guidance at or after
    ``since_s`` (``None``: it did not happen)."""
    found: dict[str, float | None] = {"hold_s": None, "fallback_s": None, "guided_again_s": None}
    for e in summary.get("events", []):
        key = _RESPONSE_KEYS.get(e["event"])
        if key is None or e["t_s"] < since_s - 1e-9 or found[key] is not None:
            continue
        left_guidance = found["hold_s"] is not None or found["fallback_s"] is not None
        if key != "guided_again_s" or left_guidance:
            found[key] = e["t_s"]
    return found


def restart_record(summary: dict[str, Any], stats: dict[str, Any], dt_s: float) -> dict[str, Any]:
    """When the restarted service first heard the vehicle, first answered it, and how many
    control samples (of ``dt_s``) later the vehicle flew its setpoints again."""
    name = summary["vehicle"]
    first_state = stats.get("first_state_s", {}).get(name)
    first_setpoint = stats.get("first_setpoint_s", {}).get(name)
    restored = None
    if first_state is not None:
        restored = next(
            (
                e["t_s"]
                for e in summary["events"]
                if e["event"] == RESTORED_EVENT and e["t_s"] >= first_state - 1e-9
            ),
            None,
        )
    samples = None if restored is None else round((restored - first_state) / dt_s)
    return {
        "first_state_s": first_state,
        "first_setpoint_s": first_setpoint,
        "guided_again_s": restored,
        "samples_to_guided": samples,
    }


# -- figures of a cell -------------------------------------------------------------------------
def cell_summary(cell: Cell, records: list[dict[str, Any]]) -> dict[str, Any]:
    """Landed rate, worst miss, speed and cone margin, fuel ratio and failsafe use of a cell."""
    flown = [r for r in records if "landed" in r]
    modes: dict[str, int] = {}
    for r in records:
        for mode, count in r.get("failsafe_samples", {}).items():
            modes[mode] = modes.get(mode, 0) + count
    samples = sum(modes.values()) or 1
    ratios = [r["fuel_ratio"] for r in flown if math.isfinite(r.get("fuel_ratio", math.nan))]
    restarts = [r["restart"]["samples_to_guided"] for r in records if "restart" in r]

    def worst(key: str, pick: Callable[[list[float]], float]) -> float | None:
        values = [float(r[key]) for r in flown]
        return pick(values) if values else None

    summary = {
        **cell.describe(),
        "n": len(records),
        "landed": sum(bool(r["landed"]) for r in flown),
        "crashed": sum(bool(r["crashed"]) for r in flown),
        "errors": sum(bool(r.get("error")) for r in records),
        "landed_rate": sum(bool(r["landed"]) for r in flown) / max(len(records), 1),
        "max_miss_m": worst("miss_m", max),
        "max_touchdown_speed_m_s": worst("touchdown_speed_m_s", max),
        "min_cone_margin_m": worst("min_glide_slope_margin_m", min),
        "fuel_ratio_mean": sum(ratios) / len(ratios) if ratios else None,
        "fuel_ratio_max": max(ratios) if ratios else None,
        "samples": {mode: count / samples for mode, count in sorted(modes.items())},
        "failsafe_events": sorted(
            {e["event"] for r in records for e in r.get("events", []) if "setpoint" in e["event"]}
        ),
    }
    responses = [
        {"ic": r["ic"], **r["failsafe_response"]} for r in records if "failsafe_response" in r
    ]
    if responses:
        summary["responses"] = responses
    if restarts:
        summary["samples_to_guided_max"] = (
            None if None in restarts else max(x for x in restarts if x is not None)
        )
    return summary


# -- the report --------------------------------------------------------------------------------
def _fmt(value: object, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def markdown(config: SweepConfig, results: dict[str, list[dict[str, Any]]]) -> str:
    lines = [
        "# Link-fault sweep",
        "",
        f"Generated by `pdg faults`: case {config.case_id}, ICs {list(config.ics)}, law "
        f"`{config.law}`, seed {config.seed}, realtime at speed {config.speed:g}, one service "
        "process, zenoh peer mode on loopback. Faults in both directions. *landed* is the full "
        "definition (cone margin >= -0.5 m at every sample, thrust box, miss <= 1 m, "
        "|v_f| <= 1 m/s). Samples: share of control samples flown GUIDED / HOLD / FALLBACK.",
        "",
        "| section | cell | landed | crashed | max miss [m] | max speed [m/s] "
        "| min cone margin [m] | fuel ratio mean | max | guided | hold | fallback |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for section, rows in results.items():
        for s in rows:
            share = s["samples"]
            lines.append(
                f"| {section} | {s['label']} | {s['landed']}/{s['n']} | {s['crashed']} "
                f"| {_fmt(s['max_miss_m'], '.3f')} | {_fmt(s['max_touchdown_speed_m_s'], '.3f')} "
                f"| {_fmt(s['min_cone_margin_m'], '.2f')} | {_fmt(s['fuel_ratio_mean'], '.3f')} "
                f"| {_fmt(s['fuel_ratio_max'], '.3f')} | {share.get('guided', 0):.0%} "
                f"| {share.get('hold', 0):.0%} | {share.get('fallback', 0):.0%} |"
            )
    for s in results.get("outages", []):
        lines.append("")
        lines.append(
            f"Outage {s['label']} ({s['outage_s'][0]:g}-{s['outage_s'][1]:g} s), the failsafe: "
            + _response_text(s["responses"])
            + "."
        )
    for s in results.get("restart", []):
        lines += [
            "",
            f"Restart at {config.restart_at_s:g} s: the new service process guided every "
            f"lander again within {_fmt(s.get('samples_to_guided_max'), 'd')} control samples "
            "of the first state it received.",
        ]
    return "\n".join(lines) + "\n"


def _response_text(responses: list[dict[str, Any]]) -> str:
    """What the failsafe did, per IC, with ICs that did the same thing merged."""
    by_text: dict[str, list[int]] = {}
    for r in responses:
        steps = [
            f"{what} at {r[key]:.1f} s"
            for key, what in (
                ("hold_s", "held"),
                ("fallback_s", "fallback"),
                ("guided_again_s", "guided again"),
            )
            if r[key] is not None
        ]
        by_text.setdefault(", ".join(steps) or "nothing", []).append(r["ic"])
    return "; ".join(f"IC {', '.join(map(str, ics))}: {text}" for text, ics in by_text.items())


def write_heat_maps(config: SweepConfig, grid: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    losses, lats = list(config.losses), list(config.latencies_ms)
    panels = (
        ("landed_rate", "landed rate", ".0%", (0.0, 1.0)),
        ("max_miss_m", "worst miss [m]", ".2f", None),
        ("fuel_ratio_mean", "mean fuel ratio", ".3f", None),
        ("fallback_share", "samples flown by the onboard fallback", ".0%", (0.0, 1.0)),
    )
    fig, axes = plt.subplots(2, 2, figsize=(10.5, 7.5), squeeze=False)
    for ax, (key, title, spec, limits) in zip(axes.flat, panels, strict=True):
        values = np.full((len(losses), len(lats)), np.nan)
        for s in grid:
            value = s["samples"].get("fallback", 0.0) if key == "fallback_share" else s[key]
            if value is not None:
                values[losses.index(s["loss"]), lats.index(s["latency_ms"])] = value
        vmin, vmax = limits if limits is not None else (None, None)
        image = ax.imshow(
            values, origin="lower", aspect="auto", cmap="viridis", vmin=vmin, vmax=vmax
        )
        for i in range(len(losses)):
            for j in range(len(lats)):
                if np.isfinite(values[i, j]):
                    text = format(values[i, j], spec)
                    shade = "k" if image.norm(values[i, j]) > 0.6 else "w"
                    ax.text(j, i, text, ha="center", va="center", color=shade, fontsize=8)
        ax.set_xticks(range(len(lats)), [f"{x:g}" for x in lats])
        ax.set_yticks(range(len(losses)), [f"{x:.0%}" for x in losses])
        ax.set_xlabel(f"one-way latency [ms], +-{config.jitter_fraction:.0%} jitter")
        ax.set_ylabel("loss, each direction")
        ax.set_title(title)
        fig.colorbar(image, ax=ax)
    fig.suptitle(f"pdg faults: case {config.case_id}, {len(config.ics)} landers per cell")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(config: SweepConfig, json_path: str | None = None) -> int:
    """Sweep every case; exit 0 when every run completed (a lander lost to a fault is a
    result of the sweep, not a failure of the command)."""
    scenario = load_scenario(config.scenario_path)
    ids = [c.id for c in scenario.cases] if config.cases is None else list(config.cases)
    reports, failed = [], False
    for case_id in ids:
        one = replace(config, cases=(case_id,))
        if len(ids) > 1:
            one = replace(
                one,
                out_dir=config.out_dir / f"case{case_id}",
                plots_dir=None if config.plots_dir is None else config.plots_dir / f"case{case_id}",
            )
        report = sweep_case(one, scenario, table_stream(json_path))
        reports.append(report)
        failed = failed or any(r.get("error") for r in report["records"])
    write_json(reports[0] if len(reports) == 1 else {"cases": reports}, json_path)
    return 1 if failed else 0


def sweep_case(config: SweepConfig, scenario: Scenario, out: TextIO) -> dict[str, Any]:
    """Fly every section of one case's sweep; write its JSON, table and heat maps into
    ``config.out_dir`` and print the table to ``out``. Returns the report."""
    config.out_dir.mkdir(parents=True, exist_ok=True)
    results: dict[str, list[dict[str, Any]]] = {}
    records: list[dict[str, Any]] = []
    sweep = cells(config, scenario.mission.tf_s)
    for section, section_cells in sweep.items():
        if len(section_cells) * len(config.ics) > MAX_LANDERS:
            raise ConfigError(
                "ics",
                f"{section}: {len(section_cells)} cells x {len(config.ics)} landers exceeds the "
                f"{MAX_LANDERS} MAVLink system ids one run has; use fewer ICs or cells",
            )
    for section, section_cells in sweep.items():
        print(
            f"{section}: {len(section_cells)} cells x {len(config.ics)} landers ...",
            file=sys.stderr,
        )
        per_cell = fly_section(config, section, section_cells, scenario.mission.dt_s)
        results[section] = []
        for cell, cell_records in zip(section_cells, per_cell, strict=True):
            if config.fuel_ratio:
                pairs = [(config.case_id, r["ic"]) for r in cell_records]
                add_fuel_ratios(cell_records, reference_fuels(scenario, pairs))
            results[section].append(cell_summary(cell, cell_records))
            records.extend({"cell": cell.label, **r} for r in cell_records)
    report = {"config": _config_record(config), "cells": results, "records": records}
    text = json.dumps(report, indent=1) + "\n"
    (config.out_dir / "sweep.json").write_text(text)
    table = markdown(config, results)
    (config.out_dir / "sweep.md").write_text(table)
    print(table, file=out)
    if config.plots_dir is not None and "grid" in results:
        write_heat_maps(config, results["grid"], config.plots_dir / "grid.png")
    for r in records:
        if r.get("error"):
            print(f"{r['cell']} {r['vehicle']}: {r['error']}", file=sys.stderr)
    print(f"outputs in {config.out_dir}", file=sys.stderr)
    return report


def _config_record(config: SweepConfig) -> dict[str, Any]:
    return {
        "case": config.case_id,
        "ics": list(config.ics),
        "seed": config.seed,
        "law": config.law,
        "speed": config.speed,
        "losses": list(config.losses),
        "latencies_ms": list(config.latencies_ms),
        "jitter_fraction": config.jitter_fraction,
        "outage_durations_s": list(config.outage_durations_s),
        "early_outage_start_s": EARLY_OUTAGE_START_S,
        "restart_at_s": config.restart_at_s,
        "sections": list(config.sections),
    }
