"""Recorded descents of every law: the reference the vectorised laws are held to, bit for bit.

``data/golden_descents.npz`` was first written by :func:`record` with the laws as they were
before they were vectorised (``service/guidance`` at commit 3e27507: one scalar ``step`` per
vehicle), and rewritten by it when the laws' gains became derived from each vehicle's
announcement (the braking gate's burn fraction, the cone filter's vertical share, convex's
scaled penalties and measured headroom), from the laws of that change flown one vehicle at a
time. Each descent is a closed loop in process (``sim_vehicle.lander.Lander``, the default
scenario, disturbance on, seed 0), flown to tf or ground contact, for every law of ``LAWS``
with its defaults and a few :data:`VARIANTS` with other parameters; every observation the law
saw and everything it returned (command, weights, residual, d_hat, the diagnostics in
``extra``) is stored exactly (float64). The tests replay them alone, in shuffled batches and
with other vehicles beside them: each row must reproduce its descent bit for bit.
"""

from __future__ import annotations

import dataclasses
import importlib.util
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from service.guidance import LAWS, make_law
from service.guidance.problem import GuidanceProblem, Observation
from sim_vehicle.closed_loop import guidance_problem, ic_rng, observation_of
from sim_vehicle.lander import Lander
from sim_vehicle.scenario import InitialState, Mission, Vehicle, load_scenario

PATH = Path(__file__).parent / "data" / "golden_descents.npz"

DESCENTS: tuple[tuple[str, int, int], ...] = (
    ("default", 1, 19),  # rides the cone: the filter projects
    ("default", 2, 0),
    ("default", 3, 5),
    ("other", 1, 7),  # another vehicle and mission: the laws see another problem
)
"""(vehicle, case, IC) of each descent, flown with seed 0."""

CONVEX_STEPS = 25
"""convex re-plans an SOCP every second: its descents are cut short after this many steps."""

VARIANTS: dict[str, tuple[str, dict[str, Any], tuple[int, ...]]] = {
    "critic~scheduled": (
        "critic",
        {"braking_gate": None, "gain_schedule": (4.0, 10.0, 25.0)},
        (0, 3),
    ),
    "critic-cone~scheduled": (
        "critic-cone",
        {"inner": {"braking_gate": None, "gain_schedule": (4.0, 10.0, 25.0)}},
        (0, 3),
    ),
    "critic~explicit": ("critic", {"integrator": "explicit-euler", "w_source": "gravity"}, (1,)),
    "paper-critic~explicit": (
        "paper-critic",
        {"integrator": "explicit-euler", "w_source": "gravity"},
        (2,),
    ),
    "zemzev-cone~tight": ("zemzev-cone", {"cone": {"slack_m": 0.0, "alpha_per_s": 2.0}}, (0,)),
}
"""Laws with other parameters (the code paths the defaults leave unused), under a label
``name~variant``: (law, parameters, the DESCENTS flown)."""


def law_of(label: str, make: Callable[..., Any] = make_law) -> Any:
    """The law recorded under ``label`` (a name of LAWS or of :data:`VARIANTS`)."""
    if label in VARIANTS:
        name, params, _ = VARIANTS[label]
        return make(name, **params)
    return make(label)


EXTRA_KEYS = ("cone_margin_m", "filter_active", "filter_feasible", "mode", "replanned", "status")
"""StepInfo.extra entries recorded (convex's solve_s is wall time, not a law output)."""


def other_vehicle() -> tuple[Vehicle, Mission]:
    """A lighter lander with less thrust and another Isp, aiming 40 m downrange of the origin
    on a 55 degree glide slope."""
    scenario = load_scenario()
    vehicle = dataclasses.replace(
        scenario.vehicle,
        wet_mass_kg=48000.0,
        propellant_kg=14000.0,
        isp_s=330.0,
        fx_max_n=1.6e6,
        fz_max_n=4.4e5,
    )
    mission = dataclasses.replace(scenario.mission, glide_slope_deg=55.0, target_x_m=40.0)
    return vehicle, mission


@dataclass(frozen=True)
class Descent:
    """One recorded descent: the problem, each observation and what the law returned."""

    problem: GuidanceProblem
    observations: list[Observation]
    force_n: np.ndarray
    weights: np.ndarray | None
    residual: np.ndarray  # NaN where the law returned None
    disturbance_m_s2: np.ndarray | None
    extra: dict[str, np.ndarray]


def fly(law: Any, which: str, case_id: int, ic: int, steps: int | None = None) -> Descent:
    scenario = load_scenario()
    vehicle, mission = (
        (scenario.vehicle, scenario.mission) if which == "default" else other_vehicle()
    )
    initial: InitialState = scenario.case(case_id).initial_states[ic]
    problem = guidance_problem(vehicle, mission)
    lander = Lander(vehicle, mission, scenario.disturbance, initial, ic_rng(0, case_id, ic))
    obs = observation_of(lander.report())
    state = law.reset(problem, obs)
    seen: list[Observation] = []
    rows: list[Any] = []
    while not lander.done and (steps is None or len(seen) < steps):
        state, force, info = law.step(state, obs, problem)
        seen.append(obs)
        rows.append((np.array(force, dtype=float), info))
        lander.step(force, info.weights)
        obs = observation_of(lander.report())
    infos = [info for _, info in rows]
    return Descent(
        problem,
        seen,
        np.array([f for f, _ in rows]),
        None if infos[0].weights is None else np.array([i.weights for i in infos]),
        np.array([np.nan if i.residual is None else i.residual for i in infos]),
        None
        if infos[0].disturbance_estimate_m_s2 is None
        else np.array([i.disturbance_estimate_m_s2 for i in infos]),
        {k: np.array([i.extra[k] for i in infos]) for k in EXTRA_KEYS if k in infos[0].extra},
    )


def _flatten(law: str, j: int, d: Descent) -> dict[str, np.ndarray]:
    p = f"{law}|{j}|"
    out = {
        p + "problem": np.array(dataclasses.astuple(d.problem), dtype=float),
        p + "t_s": np.array([o.t_s for o in d.observations]),
        p + "r_m": np.array([o.r_m for o in d.observations]),
        p + "v_m_s": np.array([o.v_m_s for o in d.observations]),
        p + "mass_kg": np.array([o.mass_kg for o in d.observations]),
        p + "force_n": d.force_n,
        p + "residual": d.residual,
    }
    if d.weights is not None:
        out[p + "weights"] = d.weights
    if d.disturbance_m_s2 is not None:
        out[p + "d_hat"] = d.disturbance_m_s2
    out.update({p + "extra." + k: v for k, v in d.extra.items()})
    return out


def record(path: Path = PATH, make: Callable[..., Any] = make_law) -> None:
    """Fly :data:`DESCENTS` with every law of ``LAWS`` (convex only with its extra installed,
    two descents cut short) and the :data:`VARIANTS`, built by ``make`` (``make_law``), and
    write them to ``path``."""
    flights: list[tuple[str, tuple[int, ...]]] = [(name, (0, 1, 2, 3)) for name in LAWS]
    flights += [(label, v[2]) for label, v in VARIANTS.items()]
    arrays: dict[str, np.ndarray] = {}
    for label, indexes in flights:
        if label == "convex":
            if importlib.util.find_spec("cvxpy") is None:
                continue
            indexes = (0, 1)
        steps = CONVEX_STEPS if label == "convex" else None
        for j in indexes:
            which, case_id, ic = DESCENTS[j]
            descent = fly(law_of(label, make), which, case_id, ic, steps)
            arrays.update(_flatten(label, j, descent))
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)


def load(path: Path = PATH) -> dict[str, list[Descent]]:
    """The recorded descents by label (a law's name, or ``name~variant``), in the order of
    :data:`DESCENTS`."""
    out: dict[str, list[Descent]] = {}
    with np.load(path) as data:
        keys = list(data.keys())
        laws = sorted({k.split("|")[0] for k in keys})
        for law in laws:
            indexes = sorted({int(k.split("|")[1]) for k in keys if k.startswith(law + "|")})
            for j in indexes:
                p = f"{law}|{j}|"

                def get(name: str, p: str = p) -> np.ndarray | None:
                    return data[p + name] if p + name in keys else None

                t, r, v, m = (data[p + n] for n in ("t_s", "r_m", "v_m_s", "mass_kg"))
                extra = {k[len(p) + 6 :]: data[k] for k in keys if k.startswith(p + "extra.")}
                out.setdefault(law, []).append(
                    Descent(
                        GuidanceProblem(*data[p + "problem"].tolist()),
                        [Observation(float(t[k]), r[k], v[k], float(m[k])) for k in range(len(t))],
                        data[p + "force_n"],
                        get("weights"),
                        data[p + "residual"],
                        get("d_hat"),
                        extra,
                    )
                )
    return out
