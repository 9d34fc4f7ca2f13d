"""``pdg faults``: what flight-link faults do to a descent, swept over a grid.

Three sections, each a realtime run of one ``pdg service`` process and a fleet of SITL
landers over zenoh (the ``pdg demo`` embedding; the restart also a run over UDP), every cell
flying its own landers:

- ``grid``: Bernoulli loss x one-way latency (uniform jitter of +-``jitter_fraction`` of it),
  both directions;
- ``outages``: a total link outage (both directions) of each duration, at the two worst
  moments: the early saturated phase (from ``EARLY_OUTAGE_START_S``) and the final approach
  (ending at tf). Outage windows are on the descent's sim clock;
- ``restart``: the service is killed (SIGKILL) mid-descent and started again, once over each
  of :data:`RESTART_TRANSPORTS`; the figures are the time from the new
  process being up (its loop running) to every lander guided again, the samples flown on hold
  or fallback in that gap, and the control samples from the first state the new process
  receives to the vehicle flying its setpoints again.

Writes ``sweep.json`` (every cell's summary and every vehicle's record), ``sweep.md`` (tables)
and ``plots/grid.png`` (heat maps of landed rate, worst miss and mean fuel ratio).
"""

from __future__ import annotations

import json
import logging
import math
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, TextIO

from pdg_errors import ConfigError
from protocol.faults import LinkFaults
from protocol.keyfile import run_key_file
from protocol.links import LinkOptions
from protocol.udp_transport import format_peer
from service.guidance import DEFAULT_LAW
from service.launcher import ServiceProcess, free_port
from sim_vehicle.app import VehicleRunConfig, fly_runs
from sim_vehicle.failsafe import Mode, select_mode
from sim_vehicle.reference import add_fuel_ratios, reference_fuels
from sim_vehicle.runtime import VehicleRuntime
from sim_vehicle.scenario import Scenario, load_scenario
from sim_vehicle.terminal_output import table_stream, write_json

log = logging.getLogger(__name__)

EARLY_OUTAGE_START_S = 1.0
"""Early outages start here: the guidance has begun and a hard descent is still at the box
(case 1 IC 19 under ``critic-cone`` flies both axes saturated from 0 to 3.2 s)."""
SECTIONS = ("grid", "outages", "restart")
Transport = Literal["zenoh", "udp"]
RESTART_TRANSPORTS: tuple[Transport, ...] = ("zenoh", "udp")
"""The restart section flies once over each, the zenoh run first."""
RECOVERY_POLL_S = 0.002
"""How often the restart watcher looks for the new service's up line, then for each lander
flying its setpoints [wall s]."""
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
    transport: Transport = "zenoh"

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
            "transport": self.transport,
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
    restart_transports: tuple[Transport, ...] = RESTART_TRANSPORTS
    """The restart section's runs, one per transport, in this order."""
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
        at = f"{config.restart_at_s:g}".replace(".", "p")
        out["restart"] = [
            Cell("restart", f"restart-{at}s-{transport}", transport=transport)
            for transport in config.restart_transports
        ]
    return out


# -- the service processes -------------------------------------------------------------------
class RestartableService:
    """A run's ``pdg service`` over ``transport``; :meth:`restart` kills it (SIGKILL) and starts
    the next generation on the same port. Generation n writes ``<name>-<n>.log`` and its stats
    to ``<name>-<n>.json``."""

    def __init__(
        self,
        out: Path,
        port: int,
        law: str,
        key_file: Path | None,
        transport: Transport = "zenoh",
        name: str = "service",
    ) -> None:
        self._out, self._port, self._law, self._key_file = out, port, law, key_file
        self._transport, self._name = transport, name
        self.generations: list[ServiceProcess] = []
        self._start()

    def _start(self) -> None:
        self.generations.append(
            ServiceProcess(
                self._out,
                self._port,
                law=self._law,
                key_file=self._key_file,
                transport=self._transport,
                name=f"{self._name}-{len(self.generations) + 1}",
            )
        )

    def restart(self) -> None:
        self.generations[-1].kill()
        self._start()

    def wait_up(self) -> float:
        """Wait for the newest generation's loop to run; the monotonic time it was seen up."""
        self.generations[-1].wait_up(poll_s=RECOVERY_POLL_S)
        return time.monotonic()

    def stop(self) -> None:
        self.generations[-1].stop()

    def stats(self, generation: int) -> dict[str, Any]:
        """Generation ``generation``'s stats (empty if it never ran)."""
        if generation > len(self.generations):
            return {}
        return self.generations[generation - 1].stats()


@dataclass
class Recovery:
    """What the restart watcher saw: when the new service's loop was up and when each lander
    flew its setpoints again (monotonic seconds), each lander's descent time at the first (sim
    seconds), and the name the service knows each lander by (:func:`service_peer`)."""

    up_s: float | None = None
    descent_at_up_s: dict[str, float | None] = field(default_factory=dict)
    guided_s: dict[str, float] = field(default_factory=dict)
    service_peers: dict[str, str] = field(default_factory=dict)


def restart_when(
    services: RestartableService, at_s: float, stop: threading.Event, recovery: Recovery
) -> Callable[[list[VehicleRuntime]], None]:
    """A fleet watcher that restarts the service once every lander has flown ``at_s``, then
    times the recovery into ``recovery`` (:func:`watch_recovery`)."""

    def watch(runtimes: list[VehicleRuntime]) -> None:
        while not stop.is_set():
            times = [r.descent_time_s for r in runtimes if not r.finished]
            if not times:
                return
            if all(t is not None and t >= at_s for t in times):
                services.restart()
                watch_recovery(services, runtimes, stop, recovery)
                return
            time.sleep(0.01)

    return watch


def watch_recovery(
    services: RestartableService,
    runtimes: list[VehicleRuntime],
    stop: threading.Event,
    recovery: Recovery,
) -> None:
    """Fill ``recovery``: wait for the restarted service to be up, then look at every lander
    each :data:`RECOVERY_POLL_S` until it flies its setpoints again (the failsafe's GUIDED),
    finishes, or ``stop`` is set."""
    try:
        recovery.up_s = services.wait_up()
    except RuntimeError as err:
        log.warning("the restarted service: %s", err)
        return
    recovery.descent_at_up_s = {r.config.name: r.descent_time_s for r in runtimes}
    recovery.service_peers = {r.config.name: service_peer(r) for r in runtimes}
    waiting = list(runtimes)
    while waiting and not stop.is_set():
        now = time.monotonic()
        for runtime in list(waiting):
            if flies_guided(runtime):
                recovery.guided_s[runtime.config.name] = now
            elif not runtime.finished:
                continue
            waiting.remove(runtime)
        time.sleep(RECOVERY_POLL_S)


def service_peer(runtime: VehicleRuntime) -> str:
    """The name the service knows ``runtime`` by: over UDP its source address, else its
    vehicle name."""
    address = getattr(runtime.link.transport, "local_address", None)
    return runtime.config.name if address is None else format_peer(address)


def flies_guided(runtime: VehicleRuntime) -> bool:
    """Whether ``runtime`` flies its guidance's setpoints now (the failsafe's GUIDED)."""
    t_s, latest = runtime.descent_time_s, runtime.latest_setpoint
    if t_s is None or latest is None:
        return False
    mission = runtime.scenario.mission
    mode = select_mode(
        t_s, latest.time_s, runtime.config.failsafe, mission.dt_s, mission.tf_s - t_s
    )
    return mode is Mode.GUIDED


# -- one section -----------------------------------------------------------------------------
def fly_section(
    config: SweepConfig, section: str, section_cells: Sequence[Cell], dt_s: float
) -> list[list[dict[str, Any]]]:
    """Fly every cell of ``section`` realtime (control sample ``dt_s``), the cells of each
    transport in one run; the vehicle summaries' JSON records per cell, with the section's own
    fields added. The runs' services are ``service-<n>`` in ``OUT/<section>``, or
    ``service-<transport>-<n>`` when the section flies over several transports."""
    out = config.out_dir / section
    out.mkdir(parents=True, exist_ok=True)
    key_file = run_key_file(out)
    transports = list(dict.fromkeys(cell.transport for cell in section_cells))
    flown: dict[str, list[dict[str, Any]]] = {}
    for transport in transports:
        run_cells = [cell for cell in section_cells if cell.transport == transport]
        name = "service" if len(transports) == 1 else f"service-{transport}"
        for cell, summaries in zip(
            run_cells, fly_run(config, run_cells, dt_s, out, key_file, name), strict=True
        ):
            flown[cell.label] = summaries
    return [flown[cell.label] for cell in section_cells]


def fly_run(
    config: SweepConfig,
    run_cells: Sequence[Cell],
    dt_s: float,
    out: Path,
    key_file: Path | None,
    service_name: str,
) -> list[list[dict[str, Any]]]:
    """Fly ``run_cells`` (all over one transport) in one realtime run against one service
    (``service_name``, in ``out``); the summaries per cell, with the restart's and the outages'
    figures added."""
    transport = run_cells[0].transport
    port = free_port(socket.SOCK_DGRAM if transport == "udp" else socket.SOCK_STREAM)
    runs = []
    for k, cell in enumerate(run_cells):
        faults = cell.link_faults()
        link = LinkOptions(
            transport=transport,
            port=port,
            udp_service=("127.0.0.1", port),
            key_file=key_file,
            uplink_faults=faults,
            downlink_faults=faults,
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
    recovery = Recovery()
    services = RestartableService(out, port, config.law, key_file, transport, service_name)
    try:
        watch = None
        if any(cell.section == "restart" for cell in run_cells):
            watch = restart_when(services, config.restart_at_s, stop, recovery)
        summaries = [[s.as_dict() for s in run] for run in fly_runs(runs, stop, watch)]
    finally:
        stop.set()
        services.stop()
    for cell, cell_summaries in zip(run_cells, summaries, strict=True):
        for summary in cell_summaries:
            if cell.section == "restart":
                summary["restart"] = restart_record(
                    summary, services.stats(2), dt_s, recovery, config.speed
                )
            if cell.outage is not None:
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


def restart_record(
    summary: dict[str, Any],
    stats: dict[str, Any],
    dt_s: float,
    recovery: Recovery,
    speed: float,
) -> dict[str, Any]:
    """When (sim time) the restarted service was up, first heard the vehicle and first
    answered it, and when the vehicle flew its setpoints again; how long that took from the
    service being up (the watcher's wall seconds times ``speed``), the control samples (of
    ``dt_s``) flown on hold or fallback from the sample in flight then, and the samples from
    the first state the service received."""
    name = summary["vehicle"]
    peer = recovery.service_peers.get(name, name)
    up = recovery.descent_at_up_s.get(name)
    guided_wall = recovery.guided_s.get(name)
    first_state = stats.get("first_state_s", {}).get(peer)
    first_setpoint = stats.get("first_setpoint_s", {}).get(peer)
    since = up if up is not None else first_state
    restored = None
    if since is not None:
        restored = next(
            (
                e["t_s"]
                for e in summary["events"]
                if e["event"] == RESTORED_EVENT and e["t_s"] >= since - 1e-9
            ),
            None,
        )
    up_to_guided = None
    if recovery.up_s is not None and guided_wall is not None:
        up_to_guided = (guided_wall - recovery.up_s) * speed
    return {
        "up_s": up,
        "first_state_s": first_state,
        "first_setpoint_s": first_setpoint,
        "guided_again_s": restored,
        "up_to_guided_s": up_to_guided,
        "failsafe_samples_after_up": _samples_between(up, restored, dt_s),
        "samples_to_guided": _samples_between(first_state, restored, dt_s),
    }


def _samples_between(since_s: float | None, until_s: float | None, dt_s: float) -> int | None:
    return None if since_s is None or until_s is None else round((until_s - since_s) / dt_s)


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
    for key in ("up_to_guided_s", "failsafe_samples_after_up", "samples_to_guided"):
        values = [r["restart"][key] for r in records if "restart" in r]
        if values:  # the worst lander's; None when one never recovered
            summary[f"{key}_max"] = None if None in values else max(values)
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
        "process per run over zenoh peer mode on loopback (the restart's second run over UDP). "
        "Faults in both directions. *landed* is the full "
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
            f"Restart at {config.restart_at_s:g} s over {s['transport']}: every lander flew its "
            f"guidance again {_fmt(s.get('up_to_guided_s_max'), '.2f')} s after the new service "
            "process was up (the worst lander; control samples on hold or fallback from then: "
            f"{_fmt(s.get('failsafe_samples_after_up_max'), 'd')}; from the first state it "
            f"received: {_fmt(s.get('samples_to_guided_max'), 'd')}).",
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
