"""``pdg bench``: microseconds per guidance step for each law, measured in one run.

Each law replays the same recorded descent (case 1, middle IC) observation by observation. The
figure is the median over repeats of the mean step time; ratios to ``zemzev`` measured in the
same run are what to compare across machines.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from pdg.closed_loop import fly, guidance_problem, ic_rng
from service.guidance import LAWS, make_law
from service.guidance.problem import GuidanceProblem, Observation
from sim_vehicle.scenario import load_scenario


@dataclass(frozen=True)
class BenchConfig:
    steps: int = 2000
    repeats: int = 5
    json_path: str | None = None


def _observations() -> tuple[list[Observation], GuidanceProblem]:
    scenario = load_scenario()
    case = scenario.case(1)
    index = len(case.initial_states) // 2
    result = fly(
        make_law("zemzev"),
        scenario.vehicle,
        scenario.mission,
        scenario.disturbance,
        case.initial_states[index],
        ic_rng(0, 1, index),
    )
    tr = result.trajectory
    obs = [
        Observation(float(tr.t_s[k]), tr.r_m[k], tr.v_m_s[k], float(tr.mass_kg[k]))
        for k in range(len(tr.force_n))
    ]
    return obs, guidance_problem(scenario.vehicle, scenario.mission)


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


def run(config: BenchConfig) -> int:
    us = guidance_step_us(config.steps, config.repeats)
    base = us["zemzev"]
    replan = convex_replan_ms(max(1, config.repeats // 2))
    result = {
        "convex_replan": replan,
        "guidance_us_per_step": us,
        "ratio_to_zemzev": {k: v / base for k, v in us.items()},
        "steps": config.steps,
        "repeats": config.repeats,
    }
    out = sys.stderr if config.json_path == "-" else sys.stdout
    print(f"{'law':<14} {'us/step':>9} {'x zemzev':>9}", file=out)
    for name, value in us.items():
        print(f"{name:<14} {value:>9.1f} {value / base:>9.2f}", file=out)
    print(
        f"convex re-plan: median {replan['median_ms']:.1f} ms, p95 {replan['p95_ms']:.1f} ms, "
        f"max {replan['max_ms']:.1f} ms over {replan['replans']} re-plans at "
        f"{replan['nodes']} nodes",
        file=out,
    )
    if config.json_path == "-":
        sys.stdout.write(json.dumps(result, indent=1) + "\n")
    elif config.json_path:
        Path(config.json_path).write_text(json.dumps(result, indent=1) + "\n")
    return 0
