"""The SITL lander as a steppable core: truth state, reports, and the flown trajectory.

The in-process closed loop (``pdg simulate``) and the networked vehicle (``pdg vehicle``) both
drive this object, so they fly the same physics sample for sample.
"""

from __future__ import annotations

import numpy as np

from sim_vehicle.disturbance import DisturbanceSample, noise_table
from sim_vehicle.dynamics import TruthState, propagate
from sim_vehicle.outcome import Outcome, Trajectory, evaluate
from sim_vehicle.scenario import Disturbance, InitialState, Mission, Vehicle
from sim_vehicle.telemetry import NavSample, received_command, report


class Lander:
    """Truth dynamics over one descent. ``rng`` supplies the disturbance noise.

    Deterministic given its inputs; the only state is the flown history.
    """

    def __init__(
        self,
        vehicle: Vehicle,
        mission: Mission,
        disturbance: Disturbance,
        initial: InitialState,
        rng: np.random.Generator,
    ) -> None:
        self.vehicle, self.mission, self.disturbance = vehicle, mission, disturbance
        self._noise = noise_table(disturbance, rng, mission.steps)
        self.state = TruthState(
            0.0,
            np.array([initial.rx_m, initial.rz_m]),
            np.array([initial.vx_m_s, initial.vz_m_s]),
            vehicle.wet_mass_kg,
        )
        self.step_index = 0
        self._states = [self.state]
        self._forces: list[np.ndarray] = []
        self._weights: list[np.ndarray] = []

    @property
    def done(self) -> bool:
        """tf reached, or ground contact."""
        return self.step_index >= self.mission.steps or self.state.r_m[1] <= 0.0

    def report(self) -> NavSample:
        return report(self.state, self.vehicle.dry_mass_kg)

    def step(self, force_n: np.ndarray, weights: np.ndarray | None = None) -> None:
        """Apply ``force_n`` (as received over the wire) for one control sample.

        ``force_n`` may hold one row per sub-step (a setpoint arriving mid-sample); the flown
        history then records the sample's mean force.
        """
        force = received_command(force_n)
        self._forces.append(force if force.ndim == 1 else force.mean(axis=0))
        if weights is not None:
            self._weights.append(np.asarray(weights, dtype=float))
        sample = DisturbanceSample(self.disturbance, self._noise[self.step_index])
        nxt = propagate(self.state, force, self.vehicle, self.mission, sample)
        self.step_index += 1
        self.state = TruthState(
            self.step_index * self.mission.dt_s, nxt.r_m, nxt.v_m_s, nxt.mass_kg
        )
        self._states.append(self.state)

    def trajectory(self) -> Trajectory:
        return Trajectory(
            t_s=np.array([s.t_s for s in self._states]),
            r_m=np.array([s.r_m for s in self._states]),
            v_m_s=np.array([s.v_m_s for s in self._states]),
            mass_kg=np.array([s.mass_kg for s in self._states]),
            force_n=np.array(self._forces).reshape(-1, 2),
            weights=np.array(self._weights) if self._weights else None,
        )

    def outcome(self) -> Outcome:
        return evaluate(self.trajectory(), self.vehicle, self.mission)
