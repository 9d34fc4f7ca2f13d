"""``pdg demo``: the guidance service and one SITL vehicle per IC of a case, over the protocol.

With no set-up: zenoh in peer mode on loopback (the service listens, the vehicles connect),
multicast scouting off, no router, no Docker; MAVLink 2 signed with $PDG_MAVLINK_KEY or, when
that is unset, a fresh key written to ``OUT/mavlink.key`` (mode 0600). The service runs as its
own process; the vehicles fly as threads of this one. Prints the ``pdg simulate`` table and
writes tlogs, JSON and plots into the output folder. Exits 0 only if every vehicle landed.
"""

from __future__ import annotations

import contextlib
import json
import sys
import threading
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pdg.keygen import run_key_file
from pdg.links import LinkOptions
from pdg.records import format_case_table
from pdg.service_process import ServiceProcess, free_port
from pdg.vehicle_cmd import VehicleRunConfig, fly_all, vehicle_name
from protocol.faults import LinkFaults
from service.guidance import DEFAULT_LAW
from sim_vehicle.outcome import Trajectory
from sim_vehicle.scenario import load_scenario


@dataclass(frozen=True)
class DemoConfig:
    case_id: int = 1
    law: str = DEFAULT_LAW
    seed: int = 0
    mode: Literal["lockstep", "realtime"] = "lockstep"
    speed: float = 1.0
    transport: Literal["zenoh", "udp"] = "zenoh"
    scenario_path: Path | None = None
    out_dir: Path = Path("out/demo")
    plots: bool = True
    vehicle: VehicleRunConfig = field(default_factory=VehicleRunConfig)
    uplink_faults: LinkFaults | None = None
    """Injected into what each vehicle receives; ``None``: none (see protocol.faults)."""
    downlink_faults: LinkFaults | None = None
    """Injected into what each vehicle sends."""


def fault_totals(summaries: list[dict[str, Any]]) -> dict[str, dict[str, int]]:
    """The vehicles' injected-fault counters summed per direction (empty: none injected)."""
    totals: dict[str, Counter[str]] = {}
    for summary in summaries:
        for direction, counts in summary.get("link_faults", {}).items():
            totals.setdefault(direction, Counter()).update(counts)
    return {direction: dict(counts) for direction, counts in totals.items()}


def run(config: DemoConfig) -> int:
    out = config.out_dir
    out.mkdir(parents=True, exist_ok=True)
    port = free_port()
    key_file = run_key_file(out)
    link = LinkOptions(
        transport=config.transport,
        port=port,
        udp_service=("127.0.0.1", port),
        key_file=key_file,
        uplink_faults=config.uplink_faults,
        downlink_faults=config.downlink_faults,
    )
    vehicles = replace(
        config.vehicle,
        scenario_path=config.scenario_path,
        case_id=config.case_id,
        seed=config.seed,
        mode=config.mode,
        speed=config.speed,
        law_label=config.law,
        out_dir=out,
        link=link,
    )
    with ServiceProcess(
        out, port, law=config.law, key_file=key_file, transport=config.transport
    ) as service:
        summaries = fly_all(vehicles, threading.Event())
    scenario = load_scenario(config.scenario_path)
    case = scenario.case(config.case_id)
    records = [s for s in summaries if "landed" in s]
    errors = [s for s in summaries if s.get("error")]
    if records:
        print(format_case_table(config.case_id, case.name, records))
    for s in errors:
        print(f"vehicle {s.get('vehicle', s.get('ic'))}: {s['error']}", file=sys.stderr)
    faults = fault_totals(summaries)
    if faults:
        print("injected link faults: " + json.dumps(faults))
    (out / "records.json").write_text(json.dumps(summaries, indent=1) + "\n")
    if config.plots and records:
        from pdg.plots import write_case_figures

        trajectories = []
        for s in records:
            with np.load(
                out / f"{vehicle_name(vehicles.name_prefix, config.case_id, s['ic'])}.npz"
            ) as z:
                trajectories.append(
                    Trajectory(z["t_s"], z["r_m"], z["v_m_s"], z["mass_kg"], z["force_n"])
                )
        with contextlib.suppress(SystemExit):
            write_case_figures(
                config.case_id, case.name, config.law, trajectories, scenario, out / "plots"
            )
    print(f"outputs in {out} (service log: {service.log_path})", file=sys.stderr)
    landed = len(records) == len(summaries) and all(s["landed"] for s in records)
    return 0 if landed else 1
