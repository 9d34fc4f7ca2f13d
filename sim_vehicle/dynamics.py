"""Truth dynamics of the lander, eq. (1), with the mass-flow sign corrected.

State s = [rx, rz, vx, vz, m] in the paper's 2-D frame (x downrange, z up, SI units).
The paper prints m_dot = +||F||/c; propellant is consumed, so m_dot = -||F||/c.
Thrust is held over each control sample and integrated with fixed-step RK4.

The plant may differ from the announced vehicle (``[truth]``,
:class:`~sim_vehicle.scenario.Truth`). Its engine aims at the commanded thrust times
``thrust_scale``, clipped to the plant's own thrust box (:func:`engine_target`). Without a lag
it delivers that target at once. With a lag tau > 0 the delivered thrust F_d obeys
dF_d/dt = (target - F_d) / tau, solved exactly over each RK4 sub-step (the target is held over
it): F_d(t0 + s) = target + (F_d(t0) - target) exp(-s / tau) at the sub-step's stage times, and
RK4 integrates the rest of the state under that thrust. The engine starts at the first
command's target (lit and settled when the descent begins, as at powered-descent initiation);
the lag acts on every change after it. Mass flow follows the delivered thrust, -||F_d||/c with
the plant's exhaust velocity. The bias is a constant acceleration, added to the held noise.
Without ``[truth]`` the plant is the announced vehicle and the arithmetic is exactly that of
the dynamics without it.

Two entries, one integrator:

* ``propagate(state, force_n, vehicle, mission, disturbance, truth) -> TruthState``: one
  vehicle, one control sample; the engine's delivered thrust, for a plant with a lag, rides
  in :attr:`TruthState.thrust_n`.
* ``propagate_many(t_s, x, force_n, plant, mission, noise_m_s2) -> x_next``: N vehicles, one
  control sample each, as numpy arrays. ``t_s`` (N,) is each row's sample start time, ``x``
  (N, 5) its state [rx, rz, vx, vz, m], or (N, 7) with the delivered thrust [Fx, Fz] at the
  sample's start in columns 5 and 6 (a plant with a lag needs them; NaN before the first
  command), ``force_n`` (N, 2) its thrust held over the sample or (N, mission.substeps, 2) one
  row per RK4 sub-step, ``plant`` a :class:`Plant` of per-row vehicle, disturbance and truth
  parameters (:meth:`Plant.of`), ``noise_m_s2`` (N, 2) each row's held disturbance noise; it
  returns the states at ``t_s + mission.dt_s``, as wide as ``x``. The mission (dt, sub-steps,
  gravity) is shared by all rows.

Row k of ``propagate_many`` is bit for bit what ``propagate`` gives for row k alone, at any N
(with the engine's columns exactly when the row's plant has a lag): both run :func:`_rk4`,
written once on operands that are plain floats (one row, or a few rows one at a time, where
numpy's per-call cost would dominate) or numpy arrays of N rows. Every operation in it is a
correctly rounded IEEE operation, and those that are not (the sines of the disturbance, the
held thrust's magnitude, the lag's exponentials) come from :mod:`math` on every path: the sines
once per distinct (frequency, start time), the magnitude once per distinct thrust row.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim_vehicle.disturbance import DisturbanceSample
from sim_vehicle.scenario import Disturbance, Mission, Truth, Vehicle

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
    thrust_n: Array | None = None
    """[Fx, Fz] the engine delivers at ``t_s``, for a plant with an engine lag (None without
    one, and before the first command)."""

    def as_vector(self) -> Array:
        return np.array([*self.r_m, *self.v_m_s, self.mass_kg])


@dataclass(frozen=True)
class Plant:
    """What :func:`propagate_many` needs to know of each of N vehicles: one (N,) array per
    field, row k being vehicle k's plant: its thrust box, exhaust velocity and dry mass, its
    disturbance's sinusoid (the held noise comes with each call), and its truth's thrust
    scale, engine lag and bias."""

    fx_max_n: Array
    fz_max_n: Array
    exhaust_velocity_m_s: Array
    dry_mass_kg: Array
    amplitude_m_s2: Array
    frequency_rad_s: Array
    thrust_scale: Array
    thrust_lag_s: Array
    bias_x_m_s2: Array
    bias_z_m_s2: Array

    @classmethod
    def of(
        cls,
        vehicles: Vehicle | Sequence[Vehicle],
        disturbances: Disturbance | Sequence[Disturbance],
        n: int | None = None,
        truth: Truth | None = None,
    ) -> Plant:
        """The plant of N vehicles: ``vehicles`` (as announced) and ``disturbances`` each one
        per row, or one for every row (then ``n``, or the other's length, says how many
        rows); ``truth``, if given, is every row's plant on top of its vehicle."""
        vs = [vehicles] if isinstance(vehicles, Vehicle) else list(vehicles)
        ds = [disturbances] if isinstance(disturbances, Disturbance) else list(disturbances)
        rows = n if n is not None else max(len(vs), len(ds))
        if len(vs) == 1:
            vs = vs * rows
        if len(ds) == 1:
            ds = ds * rows
        if len(vs) != rows or len(ds) != rows:
            raise ValueError(f"need {rows} vehicles and disturbances, got {len(vs)}, {len(ds)}")
        if truth is not None:
            vs = [truth.plant_vehicle(v) for v in vs]
        t = truth or Truth()
        return cls(
            np.array([v.fx_max_n for v in vs], dtype=float),
            np.array([v.fz_max_n for v in vs], dtype=float),
            np.array([v.exhaust_velocity_m_s for v in vs], dtype=float),
            np.array([v.dry_mass_kg for v in vs], dtype=float),
            np.array([d.amplitude_m_s2 for d in ds], dtype=float),
            np.array([d.frequency_rad_s for d in ds], dtype=float),
            np.full(rows, t.thrust_scale),
            np.full(rows, t.thrust_lag_s),
            np.full(rows, t.bias_x_m_s2),
            np.full(rows, t.bias_z_m_s2),
        )

    @property
    def n(self) -> int:
        return len(self.fx_max_n)

    @cached_property
    def lagged(self) -> bool:
        """Whether any row's engine has a lag (its states then carry the delivered thrust)."""
        return any(lag > 0.0 for lag in self.thrust_lag_s.tolist())

    @cached_property
    def scaled(self) -> bool:
        """Whether any row's thrust scale is other than 1."""
        return any(scale != 1.0 for scale in self.thrust_scale.tolist())

    @cached_property
    def bias_m_s2(self) -> Array | None:
        """The (N, 2) constant biases [x, z]; None when no row has one."""
        if not (any(self.bias_x_m_s2.tolist()) or any(self.bias_z_m_s2.tolist())):
            return None
        return np.stack([self.bias_x_m_s2, self.bias_z_m_s2], axis=-1)

    def take(self, rows: Any) -> Plant:
        """The plant of the vehicles ``rows`` (an index array, a slice or a mask)."""
        return Plant(*(getattr(self, f.name)[rows] for f in fields(self)))


def clip_to_box(force_n: Array, vehicle: Vehicle) -> Array:
    """Apply the thrust box |Fx| <= Fx,max, |Fz| <= Fz,max (eqs. 6, 7)."""
    limits = np.array([vehicle.fx_max_n, vehicle.fz_max_n])
    return np.clip(force_n, -limits, limits)


def engine_target(force_n: Array, vehicle: Vehicle, truth: Truth | None = None) -> Array:
    """The thrust the plant's engine aims at for command ``force_n`` (one row, or one per
    sub-step): times ``truth``'s thrust scale, clipped to the plant's thrust box (``vehicle``
    as announced, with ``truth``'s true values); without ``truth``, the command clipped to
    ``vehicle``'s box."""
    forces = np.asarray(force_n, dtype=float)
    if truth is None:
        return clip_to_box(forces, vehicle)
    return clip_to_box(forces * truth.thrust_scale, truth.plant_vehicle(vehicle))


def propagate(
    state: TruthState,
    force_n: Array,
    vehicle: Vehicle,
    mission: Mission,
    disturbance: DisturbanceSample,
    truth: Truth | None = None,
) -> TruthState:
    """Advance one control sample of ``mission.dt_s`` with thrust held (zero-order hold).

    ``force_n`` is one [Fx, Fz] for the whole sample, or one row per RK4 sub-step when a new
    setpoint arrives part-way through the sample (realtime mode). ``vehicle`` is the vehicle
    as announced and ``truth`` the plant on top of it (None: the announced vehicle, exactly).
    The engine flies :func:`engine_target` of the force, through its lag if it has one (from
    ``state.thrust_n``). The engine cuts off for any sub-step that starts with no propellant
    left, and the mass never drops below the dry mass. This is :func:`propagate_many`'s one-row
    case.
    """
    forces = engine_target(force_n, vehicle, truth)
    plant = vehicle
    noise = disturbance.noise_m_s2
    lag = None
    if truth is not None:
        plant = truth.plant_vehicle(vehicle)
        if truth.bias_x_m_s2 or truth.bias_z_m_s2:
            noise = _biased(noise, np.array([truth.bias_x_m_s2, truth.bias_z_m_s2]))
        if truth.thrust_lag_s > 0.0:
            lag = truth.thrust_lag_s
    model = disturbance.model
    rx, rz = state.r_m.tolist()
    vx, vz = state.v_m_s.tolist()
    nx, nz = noise.tolist()
    y = [rx, rz, vx, vz, float(state.mass_kg)]
    if lag is not None:
        y += [math.nan, math.nan] if state.thrust_n is None else state.thrust_n.tolist()
    out = _propagate_row(
        y,
        forces.tolist(),
        (nx, nz),
        plant.exhaust_velocity_m_s,
        plant.dry_mass_kg,
        model.amplitude_m_s2,
        _sines(model.frequency_rad_s, state.t_s, mission),
        mission,
        lag,
    )
    r = np.array(out[:2])
    v = np.array(out[2:4])
    thrust = None if lag is None else np.array(out[5:7])
    return TruthState(state.t_s + mission.dt_s, r, v, out[4], thrust)


def propagate_many(
    t_s: Array,
    x: Array,
    force_n: Array,
    plant: Plant,
    mission: Mission,
    noise_m_s2: Array,
) -> Array:
    """Advance N vehicles one control sample each: ``x`` (N, 5) [rx, rz, vx, vz, m], or (N, 7)
    with the delivered thrust [Fx, Fz] at the sample's start (needed when ``plant`` has a lag;
    NaN before the first command), at times ``t_s`` (N,) under ``force_n`` (N, 2), or
    (N, substeps, 2) one row per sub-step, with ``plant``'s per-row parameters and held noise
    ``noise_m_s2`` (N, 2); returns the states at ``t_s + mission.dt_s``, as wide as ``x``.
    Row k is bit for bit ``propagate`` of row k alone (the same target, lag, bias, engine
    cut-off and dry-mass floor)."""
    t = np.asarray(t_s, dtype=float).reshape(-1)
    states = np.asarray(x, dtype=float)
    n = len(t)
    forces = np.asarray(force_n, dtype=float)
    substeps = mission.substeps
    if states.shape not in ((n, 5), (n, 7)):
        raise ValueError(f"x must be ({n}, 5) or ({n}, 7), got {states.shape}")
    if forces.shape not in ((n, 2), (n, substeps, 2)):
        raise ValueError(f"force_n must be ({n}, 2) or ({n}, {substeps}, 2), got {forces.shape}")
    if plant.n != n or np.shape(noise_m_s2) != (n, 2):
        raise ValueError(f"plant and noise_m_s2 must have {n} rows")
    lagged = states.shape[1] == 7
    if plant.lagged and not lagged:
        raise ValueError(f"a plant with an engine lag needs x ({n}, 7): the delivered thrust")
    limits = np.stack([plant.fx_max_n, plant.fz_max_n], axis=-1)
    if forces.ndim == 3:
        limits = limits[:, None, :]
    if plant.scaled:  # (times 1.0 changes nothing: the other rows as given)
        scale = plant.thrust_scale[:, None]
        forces = forces * (scale[:, None, :] if forces.ndim == 3 else scale)
    forces = np.clip(forces, -limits, limits)
    noise = np.asarray(noise_m_s2, dtype=float)
    if plant.bias_m_s2 is not None:
        noise = _biased(noise, plant.bias_m_s2)
    if n < ROWS_VECTORISED_FROM:
        out = np.empty((n, states.shape[1]))
        columns = (
            plant.exhaust_velocity_m_s.tolist(),
            plant.dry_mass_kg.tolist(),
            plant.amplitude_m_s2.tolist(),
            plant.frequency_rad_s.tolist(),
            plant.thrust_lag_s.tolist() if lagged else [None] * n,
        )
        sines: dict[tuple[float, float], list[float]] = {}  # rows in step share them
        for k, (tk, xk, fk, nk, c, dry, amp, omega, lag) in enumerate(
            zip(t.tolist(), states.tolist(), forces.tolist(), noise.tolist(), *columns, strict=True)
        ):
            row_sines = sines.get((omega, tk))
            if row_sines is None:
                row_sines = sines[omega, tk] = _sines(omega, tk, mission)
            out[k] = _propagate_row(xk, fk, nk, c, dry, amp, row_sines, mission, lag)
        return out
    return _propagate_arrays(t, states, forces, noise, plant, mission)


def _biased(noise: Array, bias: Array) -> Array:
    """The held noise plus the truth's constant bias, element by element where the bias is not
    zero (elsewhere the noise as it is, to the bit)."""
    return np.where(bias != 0.0, noise + bias, noise)


# --- the one integrator and its two kinds of operands -----------------------------------------


class _Floats:
    """The integrator's non-arithmetic operations on plain floats (one row); ``live`` is True
    or False. ``norm`` is the lagging engine's thrust magnitude: a square root of a sum of
    squares, correctly rounded on floats and arrays alike (the held thrust's is
    :func:`math.hypot`'s, as before the engine could lag)."""

    @staticmethod
    def live(m: Any, dry: Any) -> Any:
        return m > dry

    @staticmethod
    def select(live: Any, value: Any) -> Any:
        return value if live else 0.0

    @staticmethod
    def floor(m: Any, dry: Any) -> Any:
        return max(m, dry)

    @staticmethod
    def norm(fx: Any, fz: Any) -> Any:
        return math.sqrt(fx * fx + fz * fz)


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

    @staticmethod
    def norm(fx: Any, fz: Any) -> Any:
        return np.sqrt(fx * fx + fz * fz)


def _rk4(
    ops: type[_Floats] | type[_Arrays],
    y: Sequence[Any],
    rows: Sequence[Any],
    rates: Sequence[Any],
    sines: Sequence[Any],
    amp: Any,
    noise: tuple[Any, Any],
    dry: Any,
    mission: Mission,
    burning: bool = False,
    lagged: bool = False,
) -> tuple[Any, Any, Any, Any, Any]:
    """Eq. (1) over one control sample, RK4 sub-step by sub-step, on floats or (N,) arrays.

    ``y`` is [rx, rz, vx, vz, m]; ``rows[i]`` the (Fx, Fz) of sub-step i and ``rates[i]`` its
    mass flow -||F||/c. ``lagged``: the thrust varies over the sub-step (an engine lag), and
    ``rows[i]`` and ``rates[i]`` are instead triples, at the sub-step's start, mid-point and
    end. ``sines`` are the 2 * substeps + 1 values sin(omega t) at the distinct stage times
    (the sample's start, then each sub-step's mid-point and end: the mid-point stages share
    one, and a sub-step's end is the next one's start).
    r' = v, v' = F/m + g + d, m' = -||F||/c, with d = amp sin(omega t) + noise.

    The acceleration depends on the stage's thrust, mass and time alone. With the thrust held,
    stages 2 and 3 share all three, so stage 3's is stage 2's; with a lag they share thrust
    and time but not mass. A sub-step that starts with no propellant flies no thrust and no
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
        if lagged:
            (fx, fz), (fxh, fzh), (fx1, fz1) = rows[i]
            mdot, mdoth, mdot1 = rates[i]
        else:
            fx, fz = fxh, fzh = fx1, fz1 = rows[i]
            mdot = mdoth = mdot1 = rates[i]
        if not burning:
            live = live_of(m, dry)  # the engine cuts off once the propellant is gone
            if live is not True:
                fx, fz, mdot = select(live, fx), select(live, fz), select(live, mdot)
                fxh, fzh, mdoth = select(live, fxh), select(live, fzh), select(live, mdoth)
                fx1, fz1, mdot1 = select(live, fx1), select(live, fz1), select(live, mdot1)
        wave1 = amp * sines[2 * i + 1]
        wave2 = amp * sines[2 * i + 2]
        dx0, dz0 = wave0 + nx, wave0 + nz
        dx1, dz1 = wave1 + nx, wave1 + nz
        dx2, dz2 = wave2 + nx, wave2 + nz
        # k1 at s
        a1, b1 = fx / m + dx0, fz / m - g + dz0
        # k2 at s + h/2 k1
        vx2, vz2, m2 = vx + half * a1, vz + half * b1, m + half * mdot
        a2, b2 = fxh / m2 + dx1, fzh / m2 - g + dz1
        # k3 at s + h/2 k2: the same time and thrust as k2
        vx3, vz3 = vx + half * a2, vz + half * b2
        if lagged:  # the mass at k3 follows the mid-point's flow
            m3 = m + half * mdoth
            a3, b3 = fxh / m3 + dx1, fzh / m3 - g + dz1
        else:  # and the same mass: the same acceleration
            a3, b3 = a2, b2
        # k4 at s + h k3
        vx4, vz4, m4 = vx + h * a3, vz + h * b3, m + h * mdoth
        a4, b4 = fx1 / m4 + dx2, fz1 / m4 - g + dz2
        rx = rx + w * (vx + 2.0 * vx2 + 2.0 * vx3 + vx4)
        rz = rz + w * (vz + 2.0 * vz2 + 2.0 * vz3 + vz4)
        vx = vx + w * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        vz = vz + w * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        m = m + w * (mdot + 2.0 * mdoth + 2.0 * mdoth + mdot1)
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


def _lag_factors(lag_s: float, mission: Mission) -> tuple[float, float]:
    """exp(-s / lag) over half a sub-step and a whole one (0 for no lag: the target at once)."""
    if lag_s == 0.0:
        return 0.0, 0.0
    h = mission.dt_s / mission.substeps
    return math.exp(-(0.5 * h) / lag_s), math.exp(-h / lag_s)


def _engine_points(
    targets: Sequence[tuple[Any, Any]], start: tuple[Any, Any], factors: tuple[Any, Any]
) -> list[tuple[Any, Any]]:
    """The delivered thrust at a sample's distinct stage times (its start, then each
    sub-step's mid-point and end), on floats or (N,) arrays: the first-order lag solved
    exactly from ``start`` toward each sub-step's target, held over it."""
    e_half, e_full = factors
    sx, sz = start
    points = [(sx, sz)]
    for tx, tz in targets:
        dx, dz = sx - tx, sz - tz
        points.append((tx + dx * e_half, tz + dz * e_half))
        sx, sz = tx + dx * e_full, tz + dz * e_full
        points.append((sx, sz))
    return points


def _stages(values: Sequence[Any]) -> list[tuple[Any, Any, Any]]:
    """Values at the distinct stage times as (start, mid-point, end) of each sub-step."""
    return [(values[k], values[k + 1], values[k + 2]) for k in range(0, len(values) - 1, 2)]


def _propagate_row(
    y: Sequence[float],
    forces: list[Any],
    noise: Sequence[float],
    c: float,
    dry: float,
    amp: float,
    sines: list[float],
    mission: Mission,
    lag_s: float | None = None,
) -> tuple[float, ...]:
    """One row on plain floats: ``y`` [rx, rz, vx, vz, m], with the delivered thrust appended
    when ``lag_s`` is given (the engine's time constant); ``forces`` the engine's target
    [Fx, Fz], or one per sub-step; ``sines`` those of the row's frequency and start time
    (:func:`_sines`). Returns the state as wide as ``y``."""
    nx, nz = noise
    m = y[4]
    if forces and isinstance(forces[0], float):
        fx, fz = forces
        rows: list[tuple[float, float]] = [(fx, fz)] * mission.substeps
        if lag_s is None:
            rate = -math.hypot(fx, fz) / c
            rates = [rate] * mission.substeps
    else:
        rows = [(fx, fz) for fx, fz in forces]
        if lag_s is None:
            rates = [-math.hypot(fx, fz) / c for fx, fz in rows]
            rate = min(rates)
    if lag_s is None:
        burning = m + 4.0 * mission.dt_s * rate > dry  # (the same test as _burns_through)
        return _rk4(_Floats, y, rows, rates, sines, amp, (nx, nz), dry, mission, burning)
    (tx, tz), sx, sz = rows[0], y[5], y[6]
    start = (tx if math.isnan(sx) else sx, tz if math.isnan(sz) else sz)
    points = _engine_points(rows, start, _lag_factors(lag_s, mission))
    flows = [-_Floats.norm(px, pz) / c for px, pz in points]
    burning = m + 4.0 * mission.dt_s * min(flows) > dry
    out = _rk4(
        _Floats,
        y[:5],
        _stages(points),
        _stages(flows),
        sines,
        amp,
        (nx, nz),
        dry,
        mission,
        burning,
        lagged=True,
    )
    return (*out, *points[-1])


def _propagate_arrays(
    t: Array, x: Array, forces: Array, noise: Array, plant: Plant, mission: Mission
) -> Array:
    """All rows at once on (N,) arrays (``forces`` the engine's targets, ``noise`` biased)."""
    substeps = mission.substeps
    c = plant.exhaust_velocity_m_s
    lagged = x.shape[1] == 7
    rows: list[Any]
    rates: list[Any]
    if forces.ndim == 2:
        fx, fz = forces[:, 0].copy(), forces[:, 1].copy()
        rows = [(fx, fz)] * substeps
        if not lagged:
            rate = -np.array(list(map(math.hypot, fx.tolist(), fz.tolist()))) / c
            rates = [rate] * substeps
    elif lagged:
        rows = [(forces[:, i, 0].copy(), forces[:, i, 1].copy()) for i in range(substeps)]
    else:
        flat = forces.reshape(-1, 2)
        norm = np.array(list(map(math.hypot, flat[:, 0].tolist(), flat[:, 1].tolist())))
        rate_all = -norm.reshape(len(t), substeps) / c[:, None]
        rows = [(forces[:, i, 0].copy(), forces[:, i, 1].copy()) for i in range(substeps)]
        rates = [rate_all[:, i].copy() for i in range(substeps)]
    end: tuple[Any, Any] | None = None
    if lagged:
        (tx, tz), sx, sz = rows[0], x[:, 5], x[:, 6]
        start = (np.where(np.isnan(sx), tx, sx), np.where(np.isnan(sz), tz, sz))
        factors = np.array([_lag_factors(lag, mission) for lag in plant.thrust_lag_s.tolist()])
        points = _engine_points(rows, start, (factors[:, 0].copy(), factors[:, 1].copy()))
        flows = [-_Arrays.norm(px, pz) / c for px, pz in points]
        rows, rates, end = _stages(points), _stages(flows), points[-1]
        slowest = np.min(np.stack(flows), axis=0)
    else:
        slowest = rates[0] if forces.ndim == 2 else np.min(np.stack(rates), axis=0)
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
        lagged,
    )
    if end is not None:
        return np.stack([*out, *end], axis=-1)
    return np.stack(out, axis=-1)
