"""The SITL lander as a steppable core: truth state, reports, and the flown trajectory.

The in-process closed loop (``pdg simulate``) and the networked vehicle (``pdg vehicle``) both
drive this object, so they fly the same physics sample for sample. :func:`step_many` flies
several landers' samples at once (one :func:`~sim_vehicle.dynamics.propagate_many` per
mission), exactly as each lander's own :meth:`Lander.step` would.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sim_vehicle.disturbance import DisturbanceSample, noise_table
from sim_vehicle.dynamics import Plant, TruthState, propagate, propagate_many
from sim_vehicle.outcome import Outcome, Trajectory, evaluate
from sim_vehicle.scenario import Disturbance, InitialState, Mission, Vehicle
from sim_vehicle.telemetry import NavSample, received_command, report, time_ms

BATCH_FROM = 3
""":func:`step_many` flies a group of this many landers or more as arrays, fewer one by one
(measured: one lander alone costs half what a batch of one does, three in a batch less than
three alone)."""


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
        self._noise_rows: list[list[float]] | None = None  # the same as lists, for step_many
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
        self._report: NavSample | None = None  # of self.state, when step_many made it
        self._row: list[float] | None = None  # self.state as [rx, rz, vx, vz, m], likewise
        self.plant_row = (
            vehicle.fx_max_n,
            vehicle.fz_max_n,
            vehicle.exhaust_velocity_m_s,
            vehicle.dry_mass_kg,
            disturbance.amplitude_m_s2,
            disturbance.frequency_rad_s,
        )
        """This lander's row of a :class:`~sim_vehicle.dynamics.Plant`."""

    @property
    def done(self) -> bool:
        """tf reached, or ground contact."""
        return self.step_index >= self.mission.steps or self.state.r_m[1] <= 0.0

    def report(self) -> NavSample:
        if self._report is not None:
            return self._report
        return report(self.state, self.vehicle.dry_mass_kg)

    def step(self, force_n: np.ndarray, weights: np.ndarray | None = None) -> None:
        """Apply ``force_n`` (as received over the wire) for one control sample.

        ``force_n`` may hold one row per sub-step (a setpoint arriving mid-sample); the flown
        history then records the sample's mean force.
        """
        force = self._record(force_n, weights)
        sample = DisturbanceSample(self.disturbance, self._noise[self.step_index])
        nxt = propagate(self.state, force, self.vehicle, self.mission, sample)
        self._stepped(nxt.r_m, nxt.v_m_s, nxt.mass_kg, None, None)

    def _record(self, force_n: np.ndarray, weights: np.ndarray | None) -> np.ndarray:
        """The force as received, recorded in the flown history."""
        force = received_command(force_n)
        self._forces.append(force if force.ndim == 1 else force.mean(axis=0))
        if weights is not None:
            self._weights.append(np.asarray(weights, dtype=float))
        return force

    def _stepped(
        self,
        r_m: np.ndarray,
        v_m_s: np.ndarray,
        mass_kg: float,
        sample: NavSample | None,
        row: list[float] | None,
    ) -> None:
        self.step_index += 1
        self.state = TruthState(self.step_index * self.mission.dt_s, r_m, v_m_s, mass_kg)
        self._states.append(self.state)
        self._report, self._row = sample, row

    def _state_row(self) -> list[float]:
        if self._row is None:
            s = self.state
            self._row = [*s.r_m.tolist(), *s.v_m_s.tolist(), float(s.mass_kg)]
        return self._row

    def _noise_row(self) -> list[float]:
        if self._noise_rows is None:
            self._noise_rows = self._noise.tolist()
        return self._noise_rows[self.step_index]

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


def step_many(landers: Sequence[Lander], forces: Sequence[np.ndarray]) -> None:
    """``lander.step(force)`` for each pair, flown as one ``propagate_many`` per mission and
    force shape: every lander ends in the state, history and report its own ``step`` gives,
    bit for bit. Each lander appears at most once."""
    groups: dict[tuple[Mission, tuple[int, ...]], list[int]] = {}
    for k, (lander, force_n) in enumerate(zip(landers, forces, strict=True)):
        groups.setdefault((lander.mission, np.shape(force_n)), []).append(k)
    for (mission, shape), rows in groups.items():
        if len(rows) < BATCH_FROM:  # too few to pay for the arrays: each alone, the same bits
            for k in rows:
                landers[k].step(forces[k])
            continue
        group = [landers[k] for k in rows]
        # as received (float32), for all rows at once: the same cast, element by element
        received = received_command(np.array([forces[k] for k in rows], dtype=float))
        for k, lander in enumerate(group):
            lander._forces.append(received[k] if len(shape) == 1 else received[k].mean(axis=0))
        x = np.array([lander._state_row() for lander in group])
        t = np.array([lander.state.t_s for lander in group])
        noise = np.array([lander._noise_row() for lander in group])
        plant = Plant(*np.array([lander.plant_row for lander in group]).T)
        nxt = propagate_many(t, x, received, plant, mission, noise)
        _step_all(group, nxt, plant.dry_mass_kg, mission)


def _step_all(group: list[Lander], nxt: np.ndarray, dry: np.ndarray, mission: Mission) -> None:
    """Take each lander to its row of ``nxt``, with its report made for all rows at once (the
    float32 rounding of :func:`~sim_vehicle.telemetry.report`, element by element)."""
    nxt.flags.writeable = False  # the rows are the landers' states: views, never changed
    wire = nxt.astype(np.float32).astype(np.float64)
    wire.flags.writeable = False
    propellant = (nxt[:, 4] - dry).astype(np.float32).astype(np.float64).tolist()
    rows = nxt.tolist()
    wire_masses = wire[:, 4].tolist()
    dt = mission.dt_s
    for k, lander in enumerate(group):
        t_ms = time_ms((lander.step_index + 1) * dt)
        sample = NavSample(t_ms, wire[k, 0:2], wire[k, 2:4], wire_masses[k], propellant[k])
        row = rows[k]
        lander._stepped(nxt[k, 0:2], nxt[k, 2:4], row[4], sample, row)
