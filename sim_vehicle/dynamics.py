"""Truth dynamics of the lander, eq. (1), with the mass-flow sign corrected.

State s = [rx, rz, vx, vz, m] in the paper's 2-D frame (x downrange, z up, SI units).
The paper prints m_dot = +||F||/c; propellant is consumed, so m_dot = -||F||/c.
Thrust is held over each control sample and integrated with fixed-step RK4.

Two entries, one integrator:

* ``propagate(state, force_n, vehicle, mission, disturbance) -> TruthState``: one vehicle, one
  control sample.
* ``propagate_many(t_s, x, force_n, plant, mission, noise_m_s2) -> x_next``: N vehicles, one
  control sample each, as numpy arrays. ``t_s`` (N,) is each row's sample start time, ``x``
  (N, 5) its state [rx, rz, vx, vz, m], ``force_n`` (N, 2) its thrust held over the sample or
  (N, mission.substeps, 2) one row per RK4 sub-step, ``plant`` a :class:`Plant` of per-row
  vehicle and disturbance parameters (:meth:`Plant.of`), ``noise_m_s2`` (N, 2) each row's held
  disturbance noise; it returns the (N, 5) states at ``t_s + mission.dt_s``. The mission (dt,
  sub-steps, gravity) is shared by all rows.

Row k of ``propagate_many`` is bit for bit what ``propagate`` gives for row k alone, at any N:
both run :func:`_rk4`, written once on operands that are plain floats (one row, or a few rows
one at a time, where numpy's per-call cost would dominate) or numpy arrays of N rows. Every
operation in it is a correctly rounded IEEE operation, and the two that are not (the sines of
the disturbance and the thrust magnitude) come from :mod:`math` on every path: the sines once
per distinct (frequency, start time), the magnitude once per distinct thrust row.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim_vehicle.disturbance import DisturbanceSample
from sim_vehicle.scenario import Disturbance, Mission, Vehicle

Array = NDArray[np.float64]

ROWS_VECTORISED_FROM = 32
"""``propagate_many`` integrates this many rows or more as arrays, fewer one row at a time
(the same arithmetic; below this, numpy's per-call cost exceeds the rows' own)."""


@dataclass(frozen=True)
class TruthState:
    """Truth state of the lander at sim time ``t_s``."""

    t_s: float
    r_m: Array
    v_m_s: Array
    mass_kg: float

    def as_vector(self) -> Array:
        return np.array([*self.r_m, *self.v_m_s, self.mass_kg])


@dataclass(frozen=True)
class Plant:
    """What :func:`propagate_many` needs to know of each of N vehicles: one (N,) array per
    field, row k being vehicle k's thrust box, exhaust velocity and dry mass and its
    disturbance's sinusoid (the held noise comes with each call)."""

    fx_max_n: Array
    fz_max_n: Array
    exhaust_velocity_m_s: Array
    dry_mass_kg: Array
    amplitude_m_s2: Array
    frequency_rad_s: Array

    @classmethod
    def of(
        cls,
        vehicles: Vehicle | Sequence[Vehicle],
        disturbances: Disturbance | Sequence[Disturbance],
        n: int | None = None,
    ) -> Plant:
        """The plant of N vehicles: ``vehicles`` and ``disturbances`` each one per row, or one
        for every row (then ``n``, or the other's length, says how many rows)."""
        vs = [vehicles] if isinstance(vehicles, Vehicle) else list(vehicles)
        ds = [disturbances] if isinstance(disturbances, Disturbance) else list(disturbances)
        rows = n if n is not None else max(len(vs), len(ds))
        if len(vs) == 1:
            vs = vs * rows
        if len(ds) == 1:
            ds = ds * rows
        if len(vs) != rows or len(ds) != rows:
            raise ValueError(f"need {rows} vehicles and disturbances, got {len(vs)}, {len(ds)}")
        return cls(
            np.array([v.fx_max_n for v in vs], dtype=float),
            np.array([v.fz_max_n for v in vs], dtype=float),
            np.array([v.exhaust_velocity_m_s for v in vs], dtype=float),
            np.array([v.dry_mass_kg for v in vs], dtype=float),
            np.array([d.amplitude_m_s2 for d in ds], dtype=float),
            np.array([d.frequency_rad_s for d in ds], dtype=float),
        )

    @property
    def n(self) -> int:
        return len(self.fx_max_n)

    def take(self, rows: Any) -> Plant:
        """The plant of the vehicles ``rows`` (an index array, a slice or a mask)."""
        return Plant(
            self.fx_max_n[rows],
            self.fz_max_n[rows],
            self.exhaust_velocity_m_s[rows],
            self.dry_mass_kg[rows],
            self.amplitude_m_s2[rows],
            self.frequency_rad_s[rows],
        )


def clip_to_box(force_n: Array, vehicle: Vehicle) -> Array:
    """Apply the thrust box |Fx| <= Fx,max, |Fz| <= Fz,max (eqs. 6, 7)."""
    limits = np.array([vehicle.fx_max_n, vehicle.fz_max_n])
    return np.clip(force_n, -limits, limits)


def propagate(
    state: TruthState,
    force_n: Array,
    vehicle: Vehicle,
    mission: Mission,
    disturbance: DisturbanceSample,
) -> TruthState:
    """Advance one control sample of ``mission.dt_s`` with thrust held (zero-order hold).

    ``force_n`` is one [Fx, Fz] for the whole sample, or one row per RK4 sub-step when a new
    setpoint arrives part-way through the sample (realtime mode). The force is clipped to the
    box. The engine cuts off for any sub-step that starts with no propellant left, and the mass
    never drops below the dry mass. This is :func:`propagate_many`'s one-row case.
    """
    forces = clip_to_box(np.asarray(force_n, dtype=float), vehicle)
    model = disturbance.model
    rx, rz = state.r_m.tolist()
    vx, vz = state.v_m_s.tolist()
    nx, nz = disturbance.noise_m_s2.tolist()
    out = _propagate_row(
        (rx, rz, vx, vz, float(state.mass_kg)),
        forces.tolist(),
        (nx, nz),
        vehicle.exhaust_velocity_m_s,
        vehicle.dry_mass_kg,
        model.amplitude_m_s2,
        _sines(model.frequency_rad_s, state.t_s, mission),
        mission,
    )
    r = np.array(out[:2])
    v = np.array(out[2:4])
    return TruthState(t_s=state.t_s + mission.dt_s, r_m=r, v_m_s=v, mass_kg=out[4])


def propagate_many(
    t_s: Array,
    x: Array,
    force_n: Array,
    plant: Plant,
    mission: Mission,
    noise_m_s2: Array,
) -> Array:
    """Advance N vehicles one control sample each: ``x`` (N, 5) [rx, rz, vx, vz, m] at times
    ``t_s`` (N,) under ``force_n`` (N, 2), or (N, substeps, 2) one row per sub-step, with
    ``plant``'s per-row parameters and held noise ``noise_m_s2`` (N, 2); returns the (N, 5)
    states at ``t_s + mission.dt_s``. Row k is bit for bit ``propagate`` of row k alone (the
    same clipping, engine cut-off and dry-mass floor)."""
    t = np.asarray(t_s, dtype=float).reshape(-1)
    states = np.asarray(x, dtype=float)
    n = len(t)
    forces = np.asarray(force_n, dtype=float)
    substeps = mission.substeps
    if states.shape != (n, 5):
        raise ValueError(f"x must be ({n}, 5), got {states.shape}")
    if forces.shape not in ((n, 2), (n, substeps, 2)):
        raise ValueError(f"force_n must be ({n}, 2) or ({n}, {substeps}, 2), got {forces.shape}")
    if plant.n != n or np.shape(noise_m_s2) != (n, 2):
        raise ValueError(f"plant and noise_m_s2 must have {n} rows")
    limits = np.stack([plant.fx_max_n, plant.fz_max_n], axis=-1)
    if forces.ndim == 3:
        limits = limits[:, None, :]
    forces = np.clip(forces, -limits, limits)
    noise = np.asarray(noise_m_s2, dtype=float)
    if n < ROWS_VECTORISED_FROM:
        out = np.empty((n, 5))
        columns = (
            plant.exhaust_velocity_m_s.tolist(),
            plant.dry_mass_kg.tolist(),
            plant.amplitude_m_s2.tolist(),
            plant.frequency_rad_s.tolist(),
        )
        sines: dict[tuple[float, float], list[float]] = {}  # rows in step share them
        for k, (tk, xk, fk, nk, c, dry, amp, omega) in enumerate(
            zip(t.tolist(), states.tolist(), forces.tolist(), noise.tolist(), *columns, strict=True)
        ):
            row_sines = sines.get((omega, tk))
            if row_sines is None:
                row_sines = sines[omega, tk] = _sines(omega, tk, mission)
            out[k] = _propagate_row(xk, fk, nk, c, dry, amp, row_sines, mission)
        return out
    return _propagate_arrays(t, states, forces, noise, plant, mission)


# --- the one integrator and its two kinds of operands -----------------------------------------


class _Floats:
    """The integrator's three non-arithmetic operations on plain floats (one row); ``live``
    is True or False."""

    @staticmethod
    def live(m: Any, dry: Any) -> Any:
        return m > dry

    @staticmethod
    def select(live: Any, value: Any) -> Any:
        return value if live else 0.0

    @staticmethod
    def floor(m: Any, dry: Any) -> Any:
        return max(m, dry)


class _Arrays:
    """The same on (N,) arrays, row by row; ``live`` is True itself while every engine burns."""

    @staticmethod
    def live(m: Any, dry: Any) -> Any:
        mask = np.greater(m, dry)
        return True if mask.all() else mask

    @staticmethod
    def select(live: Any, value: Any) -> Any:
        return value if live is True else np.where(live, value, 0.0)

    @staticmethod
    def floor(m: Any, dry: Any) -> Any:
        return np.maximum(m, dry)


def _rk4(
    ops: type[_Floats] | type[_Arrays],
    y: Sequence[Any],
    rows: Sequence[tuple[Any, Any]],
    rates: Sequence[Any],
    sines: Sequence[Any],
    amp: Any,
    noise: tuple[Any, Any],
    dry: Any,
    mission: Mission,
    burning: bool = False,
) -> tuple[Any, Any, Any, Any, Any]:
    """Eq. (1) over one control sample, RK4 sub-step by sub-step, on floats or (N,) arrays.

    ``y`` is [rx, rz, vx, vz, m]; ``rows[i]`` the clipped (Fx, Fz) of sub-step i and
    ``rates[i]`` its mass flow -||F||/c; ``sines`` the 2 * substeps + 1 values sin(omega t)
    at the distinct stage times (the sample's start, then each sub-step's mid-point and end:
    the mid-point stages share one, and a sub-step's end is the next one's start).
    r' = v, v' = F/m + g + d, m' = -||F||/c, with d = amp sin(omega t) + noise.

    The acceleration depends on the stage's mass and time alone, and stages 2 and 3 share both,
    so stage 3's is stage 2's. A sub-step that starts with no propellant flies no thrust and no
    mass flow: ``mdot`` is then 0.0 where ``propagate`` always had -||F||/c = -0.0, an exact
    zero either way, added to a positive mass. ``burning``: the caller knows that every row
    keeps propellant through the whole sample (:func:`_burns_through`), so the cut-off and the
    dry-mass floor, which would change nothing, are not looked at.
    """
    h = mission.dt_s / mission.substeps
    g = mission.gravity_m_s2
    rx, rz, vx, vz, m = y
    nx, nz = noise
    half = 0.5 * h
    w = h / 6.0
    wave0 = amp * sines[0]
    live_of, select, floor = ops.live, ops.select, ops.floor
    for i in range(mission.substeps):
        fx, fz = rows[i]
        mdot = rates[i]
        if not burning:
            live = live_of(m, dry)  # the engine cuts off once the propellant is gone
            if live is not True:
                fx, fz, mdot = select(live, fx), select(live, fz), select(live, mdot)
        wave1 = amp * sines[2 * i + 1]
        wave2 = amp * sines[2 * i + 2]
        dx0, dz0 = wave0 + nx, wave0 + nz
        dx1, dz1 = wave1 + nx, wave1 + nz
        dx2, dz2 = wave2 + nx, wave2 + nz
        # k1 at s
        a1, b1 = fx / m + dx0, fz / m - g + dz0
        # k2 at s + h/2 k1
        vx2, vz2, m2 = vx + half * a1, vz + half * b1, m + half * mdot
        a2, b2 = fx / m2 + dx1, fz / m2 - g + dz1
        # k3 at s + h/2 k2: the same mass and time as k2, so the same acceleration
        vx3, vz3 = vx + half * a2, vz + half * b2
        a3, b3 = a2, b2
        # k4 at s + h k3
        vx4, vz4, m4 = vx + h * a3, vz + h * b3, m + h * mdot
        a4, b4 = fx / m4 + dx2, fz / m4 - g + dz2
        rx = rx + w * (vx + 2.0 * vx2 + 2.0 * vx3 + vx4)
        rz = rz + w * (vz + 2.0 * vz2 + 2.0 * vz3 + vz4)
        vx = vx + w * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        vz = vz + w * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        m = m + w * (mdot + 2.0 * mdot + 2.0 * mdot + mdot)
        if not burning:
            m = floor(m, dry)
        wave0 = wave2
    return rx, rz, vx, vz, m


def _burns_through(m: Any, rate: Any, dry: Any, mission: Mission) -> bool:
    """True when mass ``m`` stays above ``dry`` over a whole sample at a mass flow of at least
    ``rate`` (<= 0) per second, with a wide margin: every sub-step then starts with propellant
    and ends above the dry mass, so the cut-off and the floor do nothing. False for NaN."""
    return bool(np.all(m + 4.0 * mission.dt_s * rate > dry))


def _sines(omega: float, t: float, mission: Mission) -> list[float]:
    """sin(omega t) at a sample's distinct stage times from ``t`` (see :func:`_rk4`): each
    sub-step's start is the previous one's plus h, accumulated."""
    h = mission.dt_s / mission.substeps
    half = 0.5 * h
    out = [math.sin(omega * t)]
    for _ in range(mission.substeps):
        out.append(math.sin(omega * (t + half)))
        out.append(math.sin(omega * (t + h)))
        t += h
    return out


def _propagate_row(
    y: Sequence[float],
    forces: list[Any],
    noise: Sequence[float],
    c: float,
    dry: float,
    amp: float,
    sines: list[float],
    mission: Mission,
) -> tuple[float, float, float, float, float]:
    """One row on plain floats: ``forces`` is the clipped [Fx, Fz], or one per sub-step;
    ``sines`` those of the row's frequency and start time (:func:`_sines`)."""
    if forces and isinstance(forces[0], float):
        fx, fz = forces
        rows: list[tuple[float, float]] = [(fx, fz)] * mission.substeps
        rate = -math.hypot(fx, fz) / c
        rates = [rate] * mission.substeps
    else:
        rows = [(fx, fz) for fx, fz in forces]
        rates = [-math.hypot(fx, fz) / c for fx, fz in rows]
        rate = min(rates)
    nx, nz = noise
    m = y[4]
    burning = m + 4.0 * mission.dt_s * rate > dry  # (the same test as _burns_through)
    return _rk4(_Floats, y, rows, rates, sines, amp, (nx, nz), dry, mission, burning)


def _propagate_arrays(
    t: Array, x: Array, forces: Array, noise: Array, plant: Plant, mission: Mission
) -> Array:
    """All rows at once on (N,) arrays (``forces`` already clipped)."""
    substeps = mission.substeps
    c = plant.exhaust_velocity_m_s
    if forces.ndim == 2:
        fx, fz = forces[:, 0].copy(), forces[:, 1].copy()
        rate = -np.array(list(map(math.hypot, fx.tolist(), fz.tolist()))) / c
        rows = [(fx, fz)] * substeps
        rates = [rate] * substeps
    else:
        flat = forces.reshape(-1, 2)
        norm = np.array(list(map(math.hypot, flat[:, 0].tolist(), flat[:, 1].tolist())))
        rate_all = -norm.reshape(len(t), substeps) / c[:, None]
        rows = [(forces[:, i, 0].copy(), forces[:, i, 1].copy()) for i in range(substeps)]
        rates = [rate_all[:, i].copy() for i in range(substeps)]
    omega = plant.frequency_rad_s
    sines: list[Any]
    if bool(np.all(t == t[0])) and bool(np.all(omega == omega[0])):  # a fleet in step
        sines = _sines(float(omega[0]), float(t[0]), mission)
    else:
        keys = list(zip(omega.tolist(), t.tolist(), strict=True))
        groups: dict[tuple[float, float], int] = {}
        index = np.array([groups.setdefault(key, len(groups)) for key in keys])
        table = np.array([_sines(om, tk, mission) for om, tk in groups])[index]
        sines = [table[:, k].copy() for k in range(2 * substeps + 1)]
    y = [x[:, j].copy() for j in range(5)]
    slowest = rates[0] if forces.ndim == 2 else np.min(np.stack(rates), axis=0)
    burning = _burns_through(y[4], slowest, plant.dry_mass_kg, mission)
    out = _rk4(
        _Arrays,
        y,
        rows,
        rates,
        sines,
        plant.amplitude_m_s2,
        (noise[:, 0].copy(), noise[:, 1].copy()),
        plant.dry_mass_kg,
        mission,
        burning,
    )
    return np.stack(out, axis=-1)
