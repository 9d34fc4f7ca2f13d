"""``pdg reference``: the fuel-optimal reference per initial condition, certified.

For each IC the convexified SOCP (:mod:`service.guidance.fuel_optimal`) is solved with the
disturbance off. Its thrust is then held per control sample and flown open loop through the
truth dynamics (RK4, disturbance off), and the solution is certified
(:mod:`sim_vehicle.certification`): it counts as optimal only if the relaxation is lossless and
that flight lands. An infeasible or uncertified IC is a record with its status, not an error,
and it has no reference fuel: fuel ratios use certified references only.

A campaign's draws take their reference from :func:`solve_draw_reference` (a coarse grid,
checked at twice as many nodes, refined only where needed), on compiled problems kept once per
process (:func:`shared_socp`).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from service.guidance.fuel_optimal import (
    DEFAULT_ITERATIONS,
    FuelOptimalResult,
    FuelOptimalSocp,
    solve_fuel_optimal,
)
from service.guidance.problem import Array
from sim_vehicle.certification import (
    LOSSLESS_TOLERANCE,
    NOT_LANDED,
    NOT_LOSSLESS,
    Certificate,
    certify,
)
from sim_vehicle.closed_loop import guidance_problem
from sim_vehicle.disturbance import DisturbanceSample
from sim_vehicle.dynamics import TruthState, propagate
from sim_vehicle.outcome import Outcome, Trajectory, evaluate
from sim_vehicle.records import Record
from sim_vehicle.scenario import InitialState, Scenario, load_scenario
from sim_vehicle.terminal_output import progress_bar, table_stream, write_json

REFERENCE_NODES = 50
"""SOCP intervals (1 s each) of a campaign draw's first reference solve; it is checked at twice
as many.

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

_SOCPS: dict[int, FuelOptimalSocp] = {}


def shared_socp(nodes: int) -> FuelOptimalSocp:
    """This process's compiled SOCP for ``nodes`` (a memo: compiling costs ~1 s, solving none)."""
    socp = _SOCPS.get(nodes)
    if socp is None:
        socp = _SOCPS[nodes] = FuelOptimalSocp(nodes)
    return socp


@dataclass(frozen=True)
class CertifiedReference:
    """A reference solve and its certificate."""

    result: FuelOptimalResult
    certificate: Certificate

    @property
    def status(self) -> str:
        return self.certificate.status

    @property
    def certified(self) -> bool:
        return self.certificate.certified

    @property
    def nodes(self) -> int:
        return self.result.nodes

    @property
    def fuel_kg(self) -> float:
        """The optimal fuel if certified, else NaN (an uncertified fuel is fictitious)."""
        return self.result.fuel_kg if self.certified else math.nan


def certify_reference(
    result: FuelOptimalResult, scenario: Scenario, initial: InitialState
) -> CertifiedReference:
    """Fly ``result`` open loop from ``initial`` (when solved) and certify it."""
    flight = resimulate(result, scenario, initial) if result.solved else None
    return CertifiedReference(result, certify(result, scenario.vehicle, flight))


def solve_draw_reference(
    scenario: Scenario, initial: InitialState, nodes: int, refine_nodes: int
) -> CertifiedReference:
    """The certified fuel-optimal reference of one draw, fine only where a coarse grid is not
    enough.

    Solve at ``nodes`` and ``2 nodes``; when both are solved and agree on the fuel to
    :data:`REFINE_TOLERANCE` and the finer is certified, return it. Otherwise (either unsolved,
    they disagree, or the finer is not certified: a draw near the edge of feasibility) solve at
    ``refine_nodes`` and return that, so an infeasible or uncertified verdict always comes from
    the fine grid.
    """

    def solve(n: int) -> FuelOptimalResult:
        return solve_reference(scenario, initial, nodes=n, socp=shared_socp(n))

    coarse = solve(nodes)
    if coarse.solved:
        check = solve(2 * nodes)
        if check.solved and abs(coarse.fuel_kg - check.fuel_kg) <= REFINE_TOLERANCE * abs(
            check.fuel_kg
        ):
            checked = certify_reference(check, scenario, initial)
            if checked.certified:
                return checked
    return certify_reference(solve(refine_nodes), scenario, initial)


def draw_reference_settings(nodes: int, refine_nodes: int) -> dict[str, Any]:
    """Every setting :func:`solve_draw_reference` solves and certifies under (a reference
    cache's key)."""
    return {
        "nodes": nodes,
        "check_nodes": 2 * nodes,
        "refine_nodes": refine_nodes,
        "refine_tolerance": REFINE_TOLERANCE,
        "iterations": DEFAULT_ITERATIONS,
        "lossless_tolerance": LOSSLESS_TOLERANCE,
    }


@dataclass(frozen=True)
class ReferenceConfig:
    cases: tuple[int, ...] | None = None
    scenario_path: Path | None = None
    json_path: str | None = None
    nodes: int | None = None
    """SOCP intervals; default one per control sample (tf / dt), which makes re-simulation exact."""
    iterations: int = DEFAULT_ITERATIONS
    lower_bound: bool = False
    quiet: bool = False


def solve_reference(
    scenario: Scenario,
    initial: InitialState,
    *,
    nodes: int | None = None,
    iterations: int = DEFAULT_ITERATIONS,
    lower_bound: bool = False,
    socp: FuelOptimalSocp | None = None,
) -> FuelOptimalResult:
    """The fuel-optimal descent from ``initial`` under ``scenario``'s vehicle and mission."""
    n = scenario.mission.steps if nodes is None else nodes
    return solve_fuel_optimal(
        guidance_problem(scenario.vehicle, scenario.mission),
        np.array([initial.rx_m, initial.rz_m]),
        np.array([initial.vx_m_s, initial.vz_m_s]),
        scenario.vehicle.wet_mass_kg,
        nodes=n,
        iterations=iterations,
        lower_bound=lower_bound,
        socp=socp,
    )


def reference_certificates(
    scenario: Scenario, pairs: Iterable[tuple[int, int]]
) -> dict[tuple[int, int], CertifiedReference]:
    """The certified reference (one node per control sample) per (case, ic) of ``pairs``."""
    out = {}
    for case_id, ic in pairs:
        if (case_id, ic) not in out:
            initial = scenario.case(case_id).initial_states[ic]
            out[(case_id, ic)] = certify_reference(
                solve_reference(scenario, initial), scenario, initial
            )
    return out


def reference_fuels(
    scenario: Scenario, pairs: Iterable[tuple[int, int]]
) -> dict[tuple[int, int], float]:
    """Certified fuel-optimal fuel per (case, ic) of ``pairs``; NaN where the reference finds
    none or is not certified."""
    return {key: ref.fuel_kg for key, ref in reference_certificates(scenario, pairs).items()}


def fuel_ratio(fuel_kg: float, reference_fuel_kg: float | None) -> float | None:
    """Fuel over the fuel-optimal fuel of the same descent; None without a usable optimum."""
    if reference_fuel_kg is None or not math.isfinite(reference_fuel_kg) or reference_fuel_kg <= 0:
        return None
    return fuel_kg / reference_fuel_kg


def add_fuel_ratios(records: Iterable[Record], fuels: dict[tuple[int, int], float]) -> None:
    """Set ``reference_fuel_kg`` and ``fuel_ratio`` (NaN without a certified optimum) on each
    record that has a ``fuel_kg``, from ``fuels`` keyed by (case, ic)."""
    for r in records:
        if "fuel_kg" not in r:
            continue
        ref = fuels[(r["case"], r["ic"])]
        r["reference_fuel_kg"] = ref
        ratio = fuel_ratio(r["fuel_kg"], ref)
        r["fuel_ratio"] = float("nan") if ratio is None else ratio


def thrust_per_sample(result: FuelOptimalResult, dt_s: float, steps: int) -> Array:
    """The node thrusts (piecewise constant) averaged over each control sample of ``dt_s``.

    With one node per sample this is the node thrust itself.
    """
    t_nodes = result.t_s - result.t_s[0]
    impulse = np.vstack([np.zeros(2), np.cumsum(result.thrust_n * np.diff(t_nodes)[:, None], 0)])
    t_samples = np.arange(steps + 1) * dt_s
    cumulative = np.column_stack([np.interp(t_samples, t_nodes, impulse[:, i]) for i in (0, 1)])
    return np.asarray(np.diff(cumulative, axis=0) / dt_s, dtype=float)


def resimulate(result: FuelOptimalResult, scenario: Scenario, initial: InitialState) -> Outcome:
    """Fly the open-loop thrust through the truth dynamics with the disturbance off; score it."""
    vehicle, mission = scenario.vehicle, scenario.mission
    forces = thrust_per_sample(result, mission.dt_s, mission.steps)
    calm = DisturbanceSample(scenario.disturbance.off, np.zeros(2))
    state = TruthState(
        0.0,
        np.array([initial.rx_m, initial.rz_m]),
        np.array([initial.vx_m_s, initial.vz_m_s]),
        vehicle.wet_mass_kg,
    )
    rows = [state]
    for k, force in enumerate(forces):
        state = propagate(state, force, vehicle, mission, calm)
        state = TruthState((k + 1) * mission.dt_s, state.r_m, state.v_m_s, state.mass_kg)
        rows.append(state)
    trajectory = Trajectory(
        t_s=np.array([s.t_s for s in rows]),
        r_m=np.array([s.r_m for s in rows]),
        v_m_s=np.array([s.v_m_s for s in rows]),
        mass_kg=np.array([s.mass_kg for s in rows]),
        force_n=forces,
    )
    return evaluate(trajectory, vehicle, mission)


def _finite(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def make_reference_record(
    case_id: int,
    ic_index: int,
    initial: InitialState,
    reference: CertifiedReference,
    wall_s: float,
) -> Record:
    """One JSON-safe record per IC (NaN becomes null). ``status`` is the certified status
    (:mod:`sim_vehicle.certification`) and ``fuel_kg`` the certified fuel; ``solver_status``
    and ``solver_fuel_kg`` are what the solver returned; ``resim_*`` score the open-loop
    flight of the reference's thrust."""
    result, cert = reference.result, reference.certificate
    return {
        "case": case_id,
        "ic": ic_index,
        "rx0_m": initial.rx_m,
        "rz0_m": initial.rz_m,
        "vx0_m_s": initial.vx_m_s,
        "vz0_m_s": initial.vz_m_s,
        "status": cert.status,
        "certified": cert.certified,
        "solver_status": cert.solver_status,
        "fuel_kg": _finite(reference.fuel_kg),
        "solver_fuel_kg": _finite(result.fuel_kg),
        "lower_bound_kg": _finite(result.lower_bound_kg),
        "solve_s": result.solve_s,
        "wall_s": wall_s,
        "nodes": result.nodes,
        "iterations": result.iterations,
        "fuel_history_kg": [float(f) for f in result.fuel_history_kg],
        "slack_max_m_s2": _finite(cert.slack_max_m_s2),
        "slack_tolerance_m_s2": cert.slack_tolerance_m_s2,
        "resim_landed": cert.open_loop_landed,
        "resim_miss_m": _finite(cert.open_loop_miss_m),
        "resim_speed_m_s": _finite(cert.open_loop_speed_m_s),
        "resim_min_cone_margin_m": _finite(cert.open_loop_min_cone_margin_m),
    }


def _cell(value: Any, fmt: str) -> str:
    """``value`` in ``fmt``; None as "-" right-aligned to the same width."""
    return format("-", f">{fmt.split('.')[0]}") if value is None else format(value, fmt)


def format_reference_table(case_id: int, name: str, records: Sequence[Record]) -> str:
    """One row per IC: certified status, fuel, lower bound, slack and the open-loop flight."""
    head = (
        f"{'ic':>3} {'rx0':>7} {'rz0':>7} {'vx0':>6} {'status':>12} {'fuel_kg':>9} "
        f"{'lb_kg':>9} {'solve_s':>8} {'slack':>9} {'resim_miss_m':>12} {'resim_|v|':>9} "
        f"{'cone_min_m':>10}"
    )
    lines = [f"case {case_id}: {name}  (fuel-optimal reference, {records[0]['nodes']} nodes)", head]
    for r in records:
        lines.append(
            f"{r['ic']:>3} {r['rx0_m']:>7.0f} {r['rz0_m']:>7.0f} {r['vx0_m_s']:>6.0f} "
            f"{r['status'][:12]:>12} {_cell(r['fuel_kg'], '9.1f')} "
            f"{_cell(r['lower_bound_kg'], '9.1f')} {r['solve_s']:>8.3f} "
            f"{_cell(r['slack_max_m_s2'], '9.1e')} "
            f"{_cell(r['resim_miss_m'], '12.4f')} {_cell(r['resim_speed_m_s'], '9.4f')} "
            f"{_cell(r['resim_min_cone_margin_m'], '10.2f')}"
        )
    solved = sum(r["solver_fuel_kg"] is not None for r in records)
    fuels = [r["fuel_kg"] for r in records if r["certified"]]
    span = f"{min(fuels):.1f}-{max(fuels):.1f} kg" if fuels else "-"
    not_lossless = sum(r["status"] == NOT_LOSSLESS for r in records)
    not_landed = sum(r["status"] == NOT_LANDED for r in records)
    misses = [r["resim_miss_m"] for r in records if r["certified"]]
    worst = f"{max(misses):.4f} m" if misses else "-"
    lines.append(
        f"solved {solved}/{len(records)}, certified {len(fuels)}/{len(records)} "
        f"({not_lossless} not lossless, {not_landed} not landed open loop; slack tolerance "
        f"{records[0]['slack_tolerance_m_s2']:.1e} m/s^2), certified fuel {span}, "
        f"max certified open-loop miss {worst}"
    )
    return "\n".join(lines)


def run_reference(
    config: ReferenceConfig, scenario: Scenario, progress: TextIO | None = None
) -> list[tuple[int, str, list[Record]]]:
    """Solve and certify every IC of the selected cases; returns (case id, case name, records)
    per case."""
    nodes = scenario.mission.steps if config.nodes is None else config.nodes
    socp = FuelOptimalSocp(nodes)
    ids = config.cases or tuple(c.id for c in scenario.cases)
    total = sum(len(scenario.case(i).initial_states) for i in ids)
    out = []
    bar = progress_bar(progress, total, "reference", "SOCP")
    for case_id in ids:
        case = scenario.case(case_id)
        records = []
        for i, ic in enumerate(case.initial_states):
            start = time.perf_counter()
            result = solve_reference(
                scenario,
                ic,
                nodes=nodes,
                iterations=config.iterations,
                lower_bound=config.lower_bound,
                socp=socp,
            )
            wall = time.perf_counter() - start
            reference = certify_reference(result, scenario, ic)
            records.append(make_reference_record(case_id, i, ic, reference, wall))
            bar.update()
        out.append((case_id, case.name, records))
    bar.close()
    return out


def run(config: ReferenceConfig) -> int:
    """Solve, print one table per case and write JSON. Returns the process exit code."""
    scenario = load_scenario(config.scenario_path)
    table_out = table_stream(config.json_path)
    runs = run_reference(config, scenario, None if config.quiet else sys.stderr)
    for case_id, name, records in runs:
        print(format_reference_table(case_id, name, records), file=table_out)
        print(file=table_out)
    write_json([r for _, _, records in runs for r in records], config.json_path)
    return 0
