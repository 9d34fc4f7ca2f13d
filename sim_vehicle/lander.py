"""The SITL lander as a steppable core: truth state, reports, and the flown trajectory.

The in-process closed loop (``pdg simulate``) and the networked vehicle (``pdg vehicle``) both
drive this object, so they fly the same physics sample for sample. :func:`step_many` flies
several landers' samples at once (one :func:`~sim_vehicle.dynamics.propagate_many` per
mission), exactly as each lander's own :meth:`Lander.step` would.

A lander flies its scenario's plant (``[truth]``, :class:`~sim_vehicle.scenario.Truth`) where
one is given: it starts at the plant's wet mass, reports the plant's true state (its
propellant above the plant's dry mass), and flies the plant's engine and bias; its announced
vehicle is what its outcome's thrust box is scored against, as the law was told.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from sim_vehicle.disturbance import DisturbanceSample, noise_table
from sim_vehicle.dynamics import Plant, TruthState, engine_target, propagate, propagate_many
from sim_vehicle.outcome import Outcome, Trajectory, evaluate
from sim_vehicle.scenario import Disturbance, InitialState, Mission, Truth, Vehicle
from sim_vehicle.telemetry import NavSample, received_command, report, time_ms

BATCH_FROM = 3
""":func:`step_many` flies a group of this many landers or more as arrays, fewer one by one
(measured: one lander alone costs half what a batch of one does, three in a batch less than
three alone)."""


class Lander:
    """Truth dynamics over one descent. ``rng`` supplies the disturbance noise; ``vehicle``
    is the vehicle as announced and ``truth`` the plant flown on top of it (None: the
    announced vehicle itself).

    Deterministic given its inputs; the only state is the flown history.
    """

    def __init__(
        self,
        vehicle: Vehicle,
        mission: Mission,
        disturbance: Disturbance,
        initial: InitialState,
        rng: np.random.Generator,
        truth: Truth | None = None,
    ) -> None:
        self.vehicle, self.mission, self.disturbance = vehicle, mission, disturbance
        self.truth = truth
        plant = vehicle if truth is None else truth.plant_vehicle(vehicle)
        self.plant_vehicle = plant
        """The vehicle the dynamics fly: ``vehicle`` with ``truth``'s true values."""
        self.lagged = truth is not None and truth.thrust_lag_s > 0.0
        """Whether the engine lags (the state then carries its delivered thrust)."""
        self._noise = noise_table(disturbance, rng, mission.steps)
        self._noise_rows: list[list[float]] | None = None  # the same as lists, for step_many
        self.state = TruthState(
            0.0,
            np.array([initial.rx_m, initial.rz_m]),
            np.array([initial.vx_m_s, initial.vz_m_s]),
            plant.wet_mass_kg,
        )
        self.step_index = 0
        self._states = [self.state]
        self._forces: list[np.ndarray] = []
        self._weights: list[np.ndarray] = []
        self._report: NavSample | None = None  # of self.state, when step_many made it
        self._row: list[float] | None = None  # self.state as [rx, rz, vx, vz, m], likewise
        t = truth or Truth()
        self.plant_row = (
            plant.fx_max_n,
            plant.fz_max_n,
            plant.exhaust_velocity_m_s,
            plant.dry_mass_kg,
            disturbance.amplitude_m_s2,
            disturbance.frequency_rad_s,
            t.thrust_scale,
            t.thrust_lag_s,
            t.bias_x_m_s2,
            t.bias_z_m_s2,
        )
        """This lander's row of a :class:`~sim_vehicle.dynamics.Plant`."""

    @property
    def done(self) -> bool:
        """tf reached, or ground contact."""
        return self.step_index >= self.mission.steps or self.state.r_m[1] <= 0.0

    def report(self) -> NavSample:
        if self._report is not None:
            return self._report
        return report(self.state, self.plant_vehicle.dry_mass_kg)

    def step(self, force_n: np.ndarray, weights: np.ndarray | None = None) -> None:
        """Apply ``force_n`` (as received over the wire) for one control sample.

        ``force_n`` may hold one row per sub-step (a setpoint arriving mid-sample); the flown
        history then records the sample's mean force.
        """
        force = self._record(force_n, weights)
        sample = DisturbanceSample(self.disturbance, self._noise[self.step_index])
        nxt = propagate(self.state, force, self.vehicle, self.mission, sample, self.truth)
        self._stepped(nxt.r_m, nxt.v_m_s, nxt.mass_kg, None, None, nxt.thrust_n)

    def applied_n(self, force_n: np.ndarray) -> np.ndarray:
        """The thrust the engine delivered over the sample just flown on command ``force_n``
        (as received, one row or one per sub-step): its target's mean over the rows, or, for
        an engine with a lag, what it delivers at the sample's end."""
        if self.state.thrust_n is not None:
            return self.state.thrust_n
        target = engine_target(force_n, self.vehicle, self.truth)
        return target if target.ndim == 1 else target.mean(axis=0)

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
        thrust_n: np.ndarray | None = None,
    ) -> None:
        self.step_index += 1
        t_s = self.step_index * self.mission.dt_s
        self.state = TruthState(t_s, r_m, v_m_s, mass_kg, thrust_n)
        self._states.append(self.state)
        self._report, self._row = sample, row

    def _state_row(self) -> list[float]:
        """The state as a row of ``propagate_many``: with the delivered thrust (NaN before
        the first command) when the engine lags."""
        if self._row is None:
            s = self.state
            self._row = [*s.r_m.tolist(), *s.v_m_s.tolist(), float(s.mass_kg)]
            if self.lagged:
                thrust = [math.nan, math.nan] if s.thrust_n is None else s.thrust_n.tolist()
                self._row += thrust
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
        """The descent scored; its commands against the announced thrust box."""
        return evaluate(self.trajectory(), self.vehicle, self.mission)


def step_many(landers: Sequence[Lander], forces: Sequence[np.ndarray]) -> None:
    """``lander.step(force)`` for each pair, flown as one ``propagate_many`` per mission, force
    shape and engine (lagging or not): every lander ends in the state, history and report its
    own ``step`` gives, bit for bit. Each lander appears at most once."""
    groups: dict[tuple[Mission, tuple[int, ...], bool], list[int]] = {}
    for k, (lander, force_n) in enumerate(zip(landers, forces, strict=True)):
        groups.setdefault((lander.mission, np.shape(force_n), lander.lagged), []).append(k)
    for (mission, shape, lagged), rows in groups.items():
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
        _step_all(group, nxt, plant.dry_mass_kg, mission, lagged)


def _step_all(
    group: list[Lander], nxt: np.ndarray, dry: np.ndarray, mission: Mission, lagged: bool
) -> None:
    """Take each lander to its row of ``nxt`` (with the engine's delivered thrust when
    ``lagged``), with its report made for all rows at once (the float32 rounding of
    :func:`~sim_vehicle.telemetry.report`, element by element)."""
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
        thrust = nxt[k, 5:7] if lagged else None
        lander._stepped(nxt[k, 0:2], nxt[k, 2:4], row[4], sample, row, thrust)
