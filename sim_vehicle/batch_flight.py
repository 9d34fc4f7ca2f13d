"""The in-process closed loop over N descents at once: ``step_many`` against ``propagate_many``.

:func:`fly_many` flies N descents (each its own vehicle, disturbance, initial state and noise
stream; one shared mission) in lock step, one control sample at a time for all of them: one
``law.step_many`` over every descent still flying, then one ``propagate_many``. Row i is, bit
for bit, what :func:`sim_vehicle.closed_loop.fly` gives for descent i alone: the same noise
table drawn from its generator, the same reports (stamps in whole milliseconds, float32 values:
:mod:`sim_vehicle.telemetry`), the same float32 commands, the same integrator and the same
scoring. That holds because the law's ``step_many`` and ``propagate_many`` are each
bit-identical per row to their scalar forms at any N, and everything else here is elementwise
(IEEE rounding of float64 to float32) or a copy.

A descent that touches the ground (rz <= 0) before tf stops there, as the scalar lander does;
the others go on without it. A ``truth`` (the scenario's ``[truth]``) is every descent's plant
on top of its vehicle, as the scalar lander flies it; the law sees the vehicles as given.

No clock, no I/O and no logging: the caller times the batch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from service.guidance.batch import ObservationBatch, ProblemBatch, take
from sim_vehicle.closed_loop import guidance_problem
from sim_vehicle.disturbance import noise_table
from sim_vehicle.dynamics import Array, Plant, propagate_many
from sim_vehicle.outcome import Outcome, Trajectory, evaluate
from sim_vehicle.scenario import Disturbance, InitialState, Mission, Truth, Vehicle
from sim_vehicle.telemetry import float32, received_command, time_ms


@dataclass(frozen=True)
class Flown:
    """One descent of a batch: its flown trajectory and its score."""

    trajectory: Trajectory
    outcome: Outcome


def supports_batches(law: Any) -> bool:
    """Whether ``law`` has the batch interface (``reset_many``, ``step_many``)."""
    return callable(getattr(law, "reset_many", None)) and callable(getattr(law, "step_many", None))


def _observe(step: int, mission: Mission, x: Array) -> ObservationBatch:
    """What each vehicle reports of state ``x`` (rows [rx, rz, vx, vz, m]) at sample ``step``,
    at wire resolution as :func:`sim_vehicle.telemetry.report` makes it: the stamp in whole
    milliseconds and float32 values (the same rounding, element by element)."""
    t_s = time_ms(step * mission.dt_s) / 1000.0
    n = len(x)
    return ObservationBatch(
        np.full(n, t_s), float32(x[:, 0:2]), float32(x[:, 2:4]), float32(x[:, 4])
    )


def fly_many(
    law: Any,
    vehicles: Sequence[Vehicle],
    mission: Mission,
    disturbances: Sequence[Disturbance],
    initials: Sequence[InitialState],
    rngs: Sequence[np.random.Generator],
    truth: Truth | None = None,
) -> list[Flown]:
    """Fly descent i from ``initials[i]`` with ``vehicles[i]`` (as announced; ``truth`` the
    plant on top of each), ``disturbances[i]`` and the noise of ``rngs[i]`` for every i at
    once, to tf or ground contact; score each."""
    n = len(vehicles)
    if not (len(disturbances) == len(initials) == len(rngs) == n):
        raise ValueError("need one vehicle, disturbance, initial state and rng per descent")
    if n == 0:
        return []
    steps = mission.steps
    noise = np.stack(
        [noise_table(d, rng, steps) for d, rng in zip(disturbances, rngs, strict=True)]
    )
    problems = ProblemBatch.of([guidance_problem(v, mission) for v in vehicles])
    plant = Plant.of(list(vehicles), list(disturbances), truth=truth)
    wet = [v.wet_mass_kg if truth is None else truth.plant_vehicle(v).wet_mass_kg for v in vehicles]
    x = np.array(
        [
            [ic.rx_m, ic.rz_m, ic.vx_m_s, ic.vz_m_s, m0]
            for ic, m0 in zip(initials, wet, strict=True)
        ],
        dtype=np.float64,
    )
    if plant.lagged:  # the engine's delivered thrust: none before the first command
        x = np.hstack([x, np.full((n, 2), np.nan)])
    states = np.empty((steps + 1, n, 5))
    states[0] = x[:, :5]
    forces = np.empty((steps, n, 2))
    weights: Array | None = None  # (steps, n, k) once the law reports weights
    weighted = np.zeros(steps, dtype=bool)  # the samples whose step reported them
    flown = np.zeros(n, dtype=np.int64)  # samples flown per descent
    rows = np.arange(n)  # the descents still flying
    obs = _observe(0, mission, x)
    law_state = law.reset_many(problems, obs)
    for k in range(steps):
        law_state, force, info = law.step_many(law_state, obs, problems)
        command = received_command(force)  # float32, as the lander receives it
        forces[k, rows] = command
        if info.weights is not None:
            w = np.asarray(info.weights, dtype=float)
            if weights is None:
                weights = np.full((steps, n, w.shape[1]), np.nan)
            weights[k, rows] = w
            weighted[k] = True
        t_s = np.full(len(rows), k * mission.dt_s)
        x = propagate_many(t_s, x, command, plant, mission, noise[rows, k])
        states[k + 1, rows] = x[:, :5]
        flown[rows] = k + 1
        if k + 1 >= steps:
            break
        down = x[:, 1] <= 0.0  # ground contact ends a descent
        if down.any():
            keep = np.flatnonzero(~down)
            rows, x = rows[keep], x[keep]
            if not len(rows):
                break
            law_state = take(law_state, keep)
            problems = take(problems, keep)
            plant = plant.take(keep)
        obs = _observe(k + 1, mission, x)
    return [
        _score(i, int(flown[i]), states, forces, weights, weighted, vehicles[i], mission)
        for i in range(n)
    ]


def _score(
    i: int,
    samples: int,
    states: Array,
    forces: Array,
    weights: Array | None,
    weighted: np.ndarray,
    vehicle: Vehicle,
    mission: Mission,
) -> Flown:
    """Descent ``i``'s trajectory, laid out as the scalar lander's (contiguous copies), and its
    outcome."""
    row_weights = None
    if weights is not None and weighted[:samples].any():
        row_weights = np.ascontiguousarray(weights[:samples][weighted[:samples], i])
    trajectory = Trajectory(
        t_s=np.array([k * mission.dt_s for k in range(samples + 1)]),
        r_m=np.ascontiguousarray(states[: samples + 1, i, 0:2]),
        v_m_s=np.ascontiguousarray(states[: samples + 1, i, 2:4]),
        mass_kg=np.ascontiguousarray(states[: samples + 1, i, 4]),
        force_n=np.ascontiguousarray(forces[:samples, i]).reshape(-1, 2),
        weights=row_weights,
    )
    return Flown(trajectory, evaluate(trajectory, vehicle, mission))
