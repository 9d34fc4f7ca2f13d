"""``pdg demo``: the guidance service and one SITL vehicle per IC of a case, over the protocol.

With no set-up: zenoh in peer mode on loopback (the service listens, the vehicles connect),
scouting and gossip off, no router, no Docker. Closed by default: every vehicle has its own
identity, made fresh for the run in ``OUT/credentials`` (``pdg credentials``): its own MAVLink 2
signing key and system id, and its own zenoh login; the service holds the keystore, admits only
those logins to its listener and lets each vehicle put only its own state and hear only its own
setpoints. The service runs as its own process; the vehicles fly as threads of this one.
Prints the ``pdg simulate`` table and writes tlogs, JSON and plots into the output folder.
Exits 0 only if every vehicle landed.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import sys
import threading
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from protocol.credentials import write_fleet_credentials
from protocol.faults import LinkFaults
from protocol.links import LinkOptions
from service.guidance import DEFAULT_LAW
from service.launcher import ServiceProcess, free_port
from sim_vehicle.app import FlightSummary, VehicleRunConfig, fly_runs, per_case, vehicle_name
from sim_vehicle.outcome import Trajectory
from sim_vehicle.records import format_case_table
from sim_vehicle.scenario import Scenario, load_scenario


@dataclass(frozen=True)
class DemoConfig:
    cases: tuple[int, ...] | None = (1,)
    """Case ids to fly; None: every case of the scenario."""
    law: str = DEFAULT_LAW
    seed: int = 0
    mode: Literal["lockstep", "realtime"] = "lockstep"
    speed: float = 1.0
    transport: Literal["zenoh", "udp"] = "zenoh"
    scenario_path: Path | None = None
    out_dir: Path = Path("out/demo")
    plots_dir: Path | None = None
    """Where the figure set goes; None: no plots."""
    vehicle: VehicleRunConfig = field(default_factory=VehicleRunConfig)
    uplink_faults: LinkFaults | None = None
    """Injected into what each vehicle receives; ``None``: none (see protocol.faults)."""
    downlink_faults: LinkFaults | None = None
    """Injected into what each vehicle sends."""


def fault_totals(summaries: list[FlightSummary]) -> dict[str, dict[str, int]]:
    """The vehicles' injected-fault counters summed per direction (empty: none injected)."""
    totals: dict[str, Counter[str]] = {}
    for summary in summaries:
        for direction, counts in (summary.link_faults or {}).items():
            totals.setdefault(direction, Counter()).update(counts)
    return {direction: dict(counts) for direction, counts in totals.items()}


def run(config: DemoConfig) -> int:
    out = config.out_dir
    out.mkdir(parents=True, exist_ok=True)
    port = free_port()
    credentials = out / "credentials"
    link = LinkOptions(
        transport=config.transport,
        port=port,
        udp_service=("127.0.0.1", port),
        credentials=credentials / "vehicles",
        uplink_faults=config.uplink_faults,
        downlink_faults=config.downlink_faults,
    )
    vehicles = replace(
        config.vehicle,
        scenario_path=config.scenario_path,
        seed=config.seed,
        mode=config.mode,
        speed=config.speed,
        law_label=config.law,
        out_dir=out,
        link=link,
    )
    runs = per_case(vehicles, config.cases)
    shutil.rmtree(credentials, ignore_errors=True)  # the last run's identities
    names = [vehicle_name(r.name_prefix, r.case_id, ic) for r in runs for ic in r.ics or ()]
    write_fleet_credentials(credentials, names)
    with ServiceProcess(
        out, port, law=config.law, keystore=credentials / "guidance", transport=config.transport
    ) as service:
        per_run = fly_runs(runs, threading.Event())
    scenario = load_scenario(config.scenario_path)
    summaries = [s for run in per_run for s in run]
    for run_config, run_summaries in zip(runs, per_run, strict=True):
        _report_case(config, scenario, run_config, run_summaries)
    faults = fault_totals(summaries)
    if faults:
        print("injected link faults: " + json.dumps(faults))
    records = [s.as_dict() for s in summaries]
    (out / "records.json").write_text(json.dumps(records, indent=1) + "\n")
    print(f"outputs in {out} (service log: {service.log_path})", file=sys.stderr)
    return 0 if all(s.landed for s in summaries) else 1


def _report_case(
    config: DemoConfig,
    scenario: Scenario,
    run: VehicleRunConfig,
    summaries: list[FlightSummary],
) -> None:
    """Print one case's table and errors, and write its figures."""
    case = scenario.case(run.case_id)
    records = [s.as_dict() for s in summaries if s.vehicle.outcome is not None]
    if records:
        print(format_case_table(run.case_id, case.name, records))
    for s in summaries:
        if s.error is not None:
            print(f"vehicle {s.vehicle.vehicle}: {s.error}", file=sys.stderr)
    if config.plots_dir is None or not records:
        return
    from sim_vehicle.plots import write_case_figures

    trajectories = []
    for record in records:
        name = vehicle_name(run.name_prefix, run.case_id, record["ic"])
        with np.load(run.out_dir / f"{name}.npz") as z:
            trajectories.append(
                Trajectory(z["t_s"], z["r_m"], z["v_m_s"], z["mass_kg"], z["force_n"])
            )
    with contextlib.suppress(SystemExit):
        write_case_figures(
            run.case_id, case.name, config.law, trajectories, scenario, config.plots_dir
        )
