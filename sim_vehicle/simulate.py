"""``pdg simulate``: the closed loop in-process over a scenario's cases, no network.

The law is told the scenario's ``[vehicle]``; the landers fly its ``[truth]`` when it has one
(``--no-disturbance`` turns off the disturbance, not the truth's bias).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

from service.guidance import DEFAULT_LAW, make_law
from sim_vehicle.closed_loop import EpisodeResult, fly, ic_rng
from sim_vehicle.records import Record, format_case_table, make_record
from sim_vehicle.scenario import Scenario, load_scenario
from sim_vehicle.terminal_output import progress_bar, table_stream, write_json


@dataclass(frozen=True)
class SimulateConfig:
    law: str = DEFAULT_LAW
    cases: tuple[int, ...] | None = None
    scenario_path: Path | None = None
    seed: int = 0
    disturbance: bool = True
    law_params: dict[str, Any] = field(default_factory=dict)
    json_path: str | None = None
    plots_dir: Path | None = None
    quiet: bool = False
    fuel_ratio: bool = False


@dataclass(frozen=True)
class CaseRun:
    case_id: int
    name: str
    records: list[Record]
    results: list[EpisodeResult]


def run_cases(
    config: SimulateConfig, scenario: Scenario, progress: TextIO | None = None
) -> list[CaseRun]:
    """Fly every IC of the selected cases and return records and trajectories."""
    if not config.disturbance:
        scenario = replace(scenario, disturbance=scenario.disturbance.off)
    law = make_law(config.law, **config.law_params)
    ids = config.cases or tuple(c.id for c in scenario.cases)
    total = sum(len(scenario.case(i).initial_states) for i in ids)
    runs = []
    bar = progress_bar(progress, total, f"{config.law} seed {config.seed}", "descent")
    for case_id in ids:
        case = scenario.case(case_id)
        records, results = [], []
        for i, ic in enumerate(case.initial_states):
            result = fly(
                law,
                scenario.vehicle,
                scenario.mission,
                scenario.disturbance,
                ic,
                ic_rng(config.seed, case_id, i),
                scenario.truth,
            )
            results.append(result)
            records.append(make_record(case_id, i, config.law, config.seed, ic, result))
            bar.update()
        runs.append(CaseRun(case_id, case.name, records, results))
    bar.close()
    return runs


def run(config: SimulateConfig) -> int:
    """Run, print one table per case, write JSON and plots. Returns the process exit code."""
    scenario = load_scenario(config.scenario_path)
    table_out = table_stream(config.json_path)
    runs = run_cases(config, scenario, None if config.quiet else sys.stderr)
    if config.fuel_ratio:
        from sim_vehicle.reference import add_fuel_ratios, reference_certificates

        records = [r for cr in runs for r in cr.records]
        refs = reference_certificates(scenario, [(r["case"], r["ic"]) for r in records])
        add_fuel_ratios(records, {key: ref.fuel_kg for key, ref in refs.items()})
        uncertified = sum(not ref.certified for ref in refs.values())
        print(
            f"fuel ratios over certified references only: {uncertified} of {len(refs)} "
            "initial conditions have none (infeasible, or the relaxation is not lossless or its "
            "thrust does not land open loop)",
            file=table_out,
        )
    for cr in runs:
        print(format_case_table(cr.case_id, cr.name, cr.records), file=table_out)
        print(file=table_out)
    records = [r for cr in runs for r in cr.records]
    write_json(records, config.json_path)
    if config.plots_dir is not None:
        from sim_vehicle.plots import write_case_figures

        for cr in runs:
            write_case_figures(
                cr.case_id,
                cr.name,
                cr.records[0]["law"],
                [r.trajectory for r in cr.results],
                scenario,
                config.plots_dir,
            )
    return 0
