"""The closed loop in-process: truth dynamics stepped against a guidance law, no network."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from service.guidance import GuidanceLaw
from service.guidance.problem import GuidanceProblem, Observation
from sim_vehicle.disturbance import draw
from sim_vehicle.dynamics import TruthState, propagate
from sim_vehicle.outcome import Outcome, Trajectory, evaluate
from sim_vehicle.scenario import Disturbance, InitialState, Mission, Scenario, Vehicle


def guidance_problem(vehicle: Vehicle, mission: Mission) -> GuidanceProblem:
    """What the vehicle announces to its guidance: limits and mission."""
    return GuidanceProblem(
        fx_max_n=vehicle.fx_max_n,
        fz_max_n=vehicle.fz_max_n,
        exhaust_velocity_m_s=vehicle.exhaust_velocity_m_s,
        dry_mass_kg=vehicle.dry_mass_kg,
        gravity_m_s2=mission.gravity_m_s2,
        tf_s=mission.tf_s,
        zf_m=mission.zf_m,
        glide_slope_rad=mission.glide_slope_rad,
        target_x_m=mission.target_x_m,
    )


def ic_rng(seed: int, case_id: int, ic_index: int) -> np.random.Generator:
    """One independent, reproducible stream per (seed, case, IC)."""
    return np.random.default_rng([seed, case_id, ic_index])


@dataclass(frozen=True)
class EpisodeResult:
    trajectory: Trajectory
    outcome: Outcome
    wall_s: float


def fly(
    law: GuidanceLaw,
    vehicle: Vehicle,
    mission: Mission,
    disturbance: Disturbance,
    initial: InitialState,
    rng: np.random.Generator,
) -> EpisodeResult:
    """Fly one descent from ``initial`` to tf (or ground contact) and score it."""
    problem = guidance_problem(vehicle, mission)
    state = TruthState(
        0.0,
        np.array([initial.rx_m, initial.rz_m]),
        np.array([initial.vx_m_s, initial.vz_m_s]),
        vehicle.wet_mass_kg,
    )
    rows = [state]
    forces: list[np.ndarray] = []
    weights: list[np.ndarray] = []
    start = time.perf_counter()
    law_state = None
    for k in range(mission.steps):
        obs = Observation(state.t_s, state.r_m.copy(), state.v_m_s.copy(), state.mass_kg)
        if law_state is None:
            law_state = law.reset(problem, obs)
        law_state, force, info = law.step(law_state, obs, problem)
        forces.append(np.asarray(force, dtype=float))
        if info.weights is not None:
            weights.append(info.weights)
        state = propagate(state, force, vehicle, mission, draw(disturbance, rng))
        state = TruthState((k + 1) * mission.dt_s, state.r_m, state.v_m_s, state.mass_kg)
        rows.append(state)
        if state.r_m[1] <= 0.0:
            break
    wall = time.perf_counter() - start
    trajectory = Trajectory(
        t_s=np.array([s.t_s for s in rows]),
        r_m=np.array([s.r_m for s in rows]),
        v_m_s=np.array([s.v_m_s for s in rows]),
        mass_kg=np.array([s.mass_kg for s in rows]),
        force_n=np.array(forces).reshape(-1, 2),
        weights=np.array(weights) if weights else None,
    )
    return EpisodeResult(trajectory, evaluate(trajectory, vehicle, mission), wall)


def fly_case(law: GuidanceLaw, scenario: Scenario, case_id: int, seed: int) -> list[EpisodeResult]:
    case = scenario.case(case_id)
    return [
        fly(
            law,
            scenario.vehicle,
            scenario.mission,
            scenario.disturbance,
            ic,
            ic_rng(seed, case_id, i),
        )
        for i, ic in enumerate(case.initial_states)
    ]
