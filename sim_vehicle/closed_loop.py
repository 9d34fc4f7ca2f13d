"""The closed loop in-process: truth dynamics stepped against a guidance law, no network."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from service.announcement import problem_of
from service.guidance import GuidanceLaw
from service.guidance.problem import GuidanceProblem, Observation
from sim_vehicle.announcement import announcement_of
from sim_vehicle.lander import Lander
from sim_vehicle.outcome import Outcome, Trajectory
from sim_vehicle.scenario import Disturbance, InitialState, Mission, Truth, Vehicle
from sim_vehicle.telemetry import NavSample


def guidance_problem(vehicle: Vehicle, mission: Mission) -> GuidanceProblem:
    """What the guidance derives from the vehicle's announcement, as over the wire."""
    return problem_of(announcement_of(vehicle, mission))


def ic_rng(seed: int, case_id: int, ic_index: int) -> np.random.Generator:
    """One independent, reproducible stream per (seed, case, IC)."""
    return np.random.default_rng([seed, case_id, ic_index])


@dataclass(frozen=True)
class EpisodeResult:
    trajectory: Trajectory
    outcome: Outcome
    wall_s: float


def observation_of(sample: NavSample) -> Observation:
    """The guidance's view of a reported state."""
    return Observation(sample.time_s, sample.r_m, sample.v_m_s, sample.mass_kg)


def fly(
    law: GuidanceLaw,
    vehicle: Vehicle,
    mission: Mission,
    disturbance: Disturbance,
    initial: InitialState,
    rng: np.random.Generator,
    truth: Truth | None = None,
) -> EpisodeResult:
    """Fly one descent from ``initial`` to tf (or ground contact) and score it. The law is
    told ``vehicle``; the lander flies ``truth`` on top of it (None: ``vehicle`` itself)."""
    problem = guidance_problem(vehicle, mission)
    lander = Lander(vehicle, mission, disturbance, initial, rng, truth)
    start = time.perf_counter()
    obs = observation_of(lander.report())
    law_state = law.reset(problem, obs)
    while not lander.done:
        law_state, force, info = law.step(law_state, obs, problem)
        lander.step(force, info.weights)
        obs = observation_of(lander.report())
    wall = time.perf_counter() - start
    return EpisodeResult(lander.trajectory(), lander.outcome(), wall)
