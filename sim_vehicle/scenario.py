"""Scenario data: vehicle, mission, disturbance and initial conditions, loaded from TOML.

Two optional tables go beyond what the vehicle announces. ``[truth]`` (:class:`Truth`) is the
plant the lander really flies while its announcement and the guidance see ``[vehicle]``: a
thrust scale and engine lag, a constant unmodelled acceleration, and true values of any
``[vehicle]`` field. ``[dispersion]`` (:class:`Dispersion`) is the family's envelope of initial
states and spreads that ``pdg campaign`` draws from (:mod:`sim_vehicle.dispersion`).

Every field is validated at load time; a bad file raises :class:`pdg_errors.ConfigError`
naming the offending field (for example ``vehicle.isp_s``). Every number is bounded, so that
what the dynamics and the laws derive from them (squares of thrust over mass, step counts, the
announcement's float32 fields) stays finite and allocatable: |x| <= ``MAX_MAGNITUDE``, a
quantity that must be positive is >= ``MIN_POSITIVE``, and the counts of samples, sub-steps and
initial states are capped.

The caps are resource limits, not tuning: a control sample is one round trip over the link
(``MIN_DT_S``); a descent in flight holds about 1.1 KB per sample and ``pdg simulate`` keeps
about 250 B per sample of every descent for its figures (``MAX_STEPS``,
``MAX_SCENARIO_SAMPLES``); each initial state of ``pdg vehicle`` is a vehicle with its own link
and files (``MAX_INITIAL_STATES``); and each integration sub-step costs tens of microseconds
(``MAX_SUBSTEPS``, ``MAX_DESCENT_SUBSTEPS``).
"""

from __future__ import annotations

import itertools
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

from pdg_errors import ConfigError
from sim_vehicle.site import LandingSite

G0_M_S2 = 9.807
"""Standard gravity used to turn specific impulse into exhaust velocity, c = g0 Isp (Sec. 2.1)."""

MAX_MAGNITUDE = 1.0e9
"""Largest |value| of any scenario number, in its SI unit (the paper's largest is 2e6 N)."""
MIN_POSITIVE = 1.0e-6
"""Smallest value of a quantity that must be positive (a mass, a thrust limit, a time step)."""
MIN_DT_S = 1.0e-3
"""Shortest control sample [s], a kilohertz of round trips per vehicle; the paper's is 0.1 s."""
MAX_STEPS = 100_000
"""Most control samples in a mission (tf_s / dt_s); the paper's has 500."""
MAX_SUBSTEPS = 1_000
"""Most integration sub-steps per control sample; the paper's has 10."""
MAX_DESCENT_SUBSTEPS = 1_000_000
"""Most integration sub-steps in one descent (tf_s / dt_s x substeps); the paper's has 5000."""
MAX_INITIAL_STATES = 10_000
"""Most initial states in a scenario, all its cases together; the paper's has 60."""
MAX_SCENARIO_SAMPLES = 2_000_000
"""Most control samples over all of a scenario's descents (initial states x tf_s / dt_s); the
paper's has 30,000."""


@dataclass(frozen=True)
class Vehicle:
    """Lander mass properties and thrust box limits (eqs. 1, 6, 7)."""

    wet_mass_kg: float
    propellant_kg: float
    isp_s: float
    fx_max_n: float
    fz_max_n: float

    @property
    def dry_mass_kg(self) -> float:
        return self.wet_mass_kg - self.propellant_kg

    @property
    def exhaust_velocity_m_s(self) -> float:
        return G0_M_S2 * self.isp_s


@dataclass(frozen=True)
class Mission:
    """Fixed-final-time landing mission: target r* = [target_x_m, zf_m] at tf_s (Sec. 2.1, 2.3)."""

    tf_s: float
    zf_m: float
    glide_slope_deg: float
    gravity_m_s2: float
    target_x_m: float = 0.0
    dt_s: float = 0.1
    substeps: int = 10

    @property
    def glide_slope_rad(self) -> float:
        return math.radians(self.glide_slope_deg)

    @property
    def steps(self) -> int:
        return round(self.tf_s / self.dt_s)


@dataclass(frozen=True)
class Disturbance:
    """d = amplitude sin(frequency t) + N(0, sigma) per axis, noise held per sample (Sec. 4)."""

    amplitude_m_s2: float = 0.5
    frequency_rad_s: float = 0.2
    sigma_m_s2: float = 0.1

    @property
    def off(self) -> Disturbance:
        return Disturbance(0.0, self.frequency_rad_s, 0.0)


VEHICLE_FIELDS = ("wet_mass_kg", "propellant_kg", "isp_s", "fx_max_n", "fz_max_n")
"""The fields of :class:`Vehicle`, each of which ``[truth]`` may give a true value."""


@dataclass(frozen=True)
class Truth:
    """What the plant flies, unknown to the announcement and the law (``[truth]``).

    The engine delivers ``thrust_scale`` times the commanded thrust on both axes, clipped to
    the plant's thrust box, and follows that target through a first-order lag of time constant
    ``thrust_lag_s`` (0: at once); mass flow follows the delivered thrust. ``bias_x_m_s2`` and
    ``bias_z_m_s2`` are a constant acceleration added to the disturbance. Each ``[vehicle]``
    field given here (None: not given) is the plant's true value, absolute: it replaces the
    announced one in the dynamics alone (:meth:`plant_vehicle`)."""

    thrust_scale: float = 1.0
    thrust_lag_s: float = 0.0
    bias_x_m_s2: float = 0.0
    bias_z_m_s2: float = 0.0
    wet_mass_kg: float | None = None
    propellant_kg: float | None = None
    isp_s: float | None = None
    fx_max_n: float | None = None
    fz_max_n: float | None = None

    def plant_vehicle(self, announced: Vehicle) -> Vehicle:
        """``announced`` with each vehicle field given here replaced by its true value (a
        dispersed draw's vehicle as well as the scenario's); a plant left without dry mass is a
        :class:`ConfigError` naming the field that emptied it."""
        given = {name: getattr(self, name) for name in VEHICLE_FIELDS}
        overrides = {name: value for name, value in given.items() if value is not None}
        if not overrides:
            return announced
        plant = replace(announced, **overrides)
        if plant.propellant_kg >= plant.wet_mass_kg:
            name = "propellant_kg" if self.propellant_kg is not None else "wet_mass_kg"
            raise ConfigError(
                f"truth.{name}",
                f"leaves the plant no dry mass: propellant {plant.propellant_kg!r} kg of a "
                f"wet mass of {plant.wet_mass_kg!r} kg",
            )
        return plant


Range = tuple[float, float]


@dataclass(frozen=True)
class Dispersion:
    """How far each quantity of a campaign's draws strays (``[dispersion]``,
    :mod:`sim_vehicle.dispersion`). Defaults cover the paper's IC envelope and beyond it.

    The paper's ICs span rx0 in [-2000, 2000] m, rz0 in [1500, 1900] m, vx0 in [0, 190] m/s
    with vz0 = -75 m/s (Sec. 4); the defaults widen each of these. ``*_range`` fields are
    [low, high] in the named unit; ``*_fraction`` fields scale the base scenario's value by
    1 + U[-f, f].
    """

    rx0_range_m: Range = (-2200.0, 2200.0)
    rz0_range_m: Range = (1400.0, 2000.0)
    vx0_range_m_s: Range = (-20.0, 200.0)
    vz0_range_m_s: Range = (-90.0, -60.0)
    wet_mass_fraction: float = 0.02
    isp_fraction: float = 0.05
    fx_max_fraction: float = 0.05
    fz_max_fraction: float = 0.05
    amplitude_range_m_s2: Range = (0.0, 0.75)
    sigma_range_m_s2: Range = (0.0, 0.15)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name.endswith("_fraction"):
                if not (math.isfinite(value) and 0.0 <= value < 1.0):
                    raise ConfigError(f"dispersion.{f.name}", f"must lie in [0, 1), got {value!r}")
                continue
            low, high = value
            if not (math.isfinite(low) and math.isfinite(high) and low <= high):
                raise ConfigError(
                    f"dispersion.{f.name}", f"needs finite low <= high, got {value!r}"
                )
        for name in ("amplitude_range_m_s2", "sigma_range_m_s2"):
            if getattr(self, name)[0] < 0.0:
                raise ConfigError(f"dispersion.{name}", "must not go below 0")
        if self.rz0_range_m[0] <= 0.0:
            raise ConfigError("dispersion.rz0_range_m", "must lie above the ground (> 0)")


@dataclass(frozen=True)
class InitialState:
    rx_m: float
    rz_m: float
    vx_m_s: float
    vz_m_s: float


@dataclass(frozen=True)
class Case:
    id: int
    name: str
    initial_states: tuple[InitialState, ...]


@dataclass(frozen=True)
class Scenario:
    vehicle: Vehicle
    mission: Mission
    disturbance: Disturbance
    cases: tuple[Case, ...]
    site: LandingSite = field(default_factory=LandingSite)
    """Where ground stations place the landing site (``[site]``, :mod:`sim_vehicle.site`)."""
    truth: Truth | None = None
    """The plant the lander flies (``[truth]``); None: the announced vehicle, exactly."""
    dispersion: Dispersion | None = None
    """The family's campaign envelope (``[dispersion]``); None: derived from the initial states
    (:func:`sim_vehicle.dispersion.envelope`)."""

    @property
    def plant_vehicle(self) -> Vehicle:
        """The vehicle the plant flies: ``[vehicle]`` with ``[truth]``'s true values."""
        return self.vehicle if self.truth is None else self.truth.plant_vehicle(self.vehicle)

    def case(self, case_id: int) -> Case:
        for c in self.cases:
            if c.id == case_id:
                return c
        raise ConfigError("cases", f"no case with id {case_id}; have {[c.id for c in self.cases]}")


def _number(table: Mapping[str, Any], key: str, path: str) -> float:
    return _value(table[key], f"{path}.{key}")


def _value(value: Any, field: str) -> float:
    """``value`` as a float, if it is a finite number within +-``MAX_MAGNITUDE``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(field, f"must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(field, f"must be finite, got {value!r}")
    if abs(value) > MAX_MAGNITUDE:
        raise ConfigError(field, f"must lie within +-{MAX_MAGNITUDE:g}, got {value!r}")
    return float(value)


def _build(cls: type, table: Any, path: str) -> Any:
    """Build a frozen dataclass of numbers from a TOML table, rejecting unknown or missing keys."""
    if not isinstance(table, Mapping):
        raise ConfigError(path, f"must be a table, got {type(table).__name__}")
    known = {f.name: f for f in fields(cls)}
    for key in table:
        if key not in known:
            raise ConfigError(f"{path}.{key}", f"unknown field; expected one of {sorted(known)}")
    values: dict[str, Any] = {}
    for name, f in known.items():
        if name not in table:
            if f.default is f.default_factory:  # both MISSING: no default
                raise ConfigError(f"{path}.{name}", "missing required field")
            continue
        if f.type == "int":
            v = table[name]
            if isinstance(v, bool) or not isinstance(v, int):
                raise ConfigError(f"{path}.{name}", f"must be an integer, got {v!r}")
            values[name] = v
        else:
            values[name] = _number(table, name, path)
    return cls(**values)


def _positive(path: str, value: float) -> None:
    if value <= 0:
        raise ConfigError(path, f"must be > 0, got {value!r}")
    if value < MIN_POSITIVE:
        raise ConfigError(path, f"must be >= {MIN_POSITIVE:g}, got {value!r}")


def _validate(vehicle: Vehicle, mission: Mission, disturbance: Disturbance) -> None:
    for name in ("wet_mass_kg", "propellant_kg", "isp_s", "fx_max_n", "fz_max_n"):
        _positive(f"vehicle.{name}", getattr(vehicle, name))
    if vehicle.propellant_kg >= vehicle.wet_mass_kg:
        raise ConfigError("vehicle.propellant_kg", "must be less than vehicle.wet_mass_kg")
    for name in ("tf_s", "dt_s", "gravity_m_s2"):
        _positive(f"mission.{name}", getattr(mission, name))
    if mission.dt_s < MIN_DT_S:
        raise ConfigError(
            "mission.dt_s", f"must be >= {MIN_DT_S:g} s (one sample per ms), got {mission.dt_s!r}"
        )
    if mission.zf_m < 0:
        raise ConfigError("mission.zf_m", f"must be >= 0, got {mission.zf_m!r}")
    if not 0 < mission.glide_slope_deg < 90:
        raise ConfigError("mission.glide_slope_deg", "must lie in (0, 90) degrees from vertical")
    if not 1 <= mission.substeps <= MAX_SUBSTEPS:
        raise ConfigError(
            "mission.substeps", f"must lie in 1..{MAX_SUBSTEPS}, got {mission.substeps!r}"
        )
    if abs(mission.steps * mission.dt_s - mission.tf_s) > 1e-9 * mission.tf_s:
        raise ConfigError("mission.dt_s", "tf_s must be a whole number of control samples")
    if mission.steps > MAX_STEPS:
        raise ConfigError(
            "mission.dt_s", f"tf_s / dt_s is {mission.steps} control samples; at most {MAX_STEPS}"
        )
    if mission.steps * mission.substeps > MAX_DESCENT_SUBSTEPS:
        raise ConfigError(
            "mission.substeps",
            f"tf_s / dt_s x substeps is {mission.steps * mission.substeps} integration sub-steps "
            f"per descent; at most {MAX_DESCENT_SUBSTEPS}",
        )
    if disturbance.sigma_m_s2 < 0:
        raise ConfigError("disturbance.sigma_m_s2", "must be >= 0")
    if disturbance.frequency_rad_s < 0:
        raise ConfigError("disturbance.frequency_rad_s", "must be >= 0")


def _validate_site(site: LandingSite) -> None:
    if not -90.0 <= site.latitude_deg <= 90.0:
        raise ConfigError("site.latitude_deg", f"must lie in [-90, 90], got {site.latitude_deg!r}")
    if not -180.0 <= site.longitude_deg <= 180.0:
        raise ConfigError(
            "site.longitude_deg", f"must lie in [-180, 180], got {site.longitude_deg!r}"
        )
    _positive("site.planet_radius_m", site.planet_radius_m)


def _truth(table: Any, vehicle: Vehicle) -> Truth:
    """``[truth]``, checked field by field and against the announced ``vehicle``."""
    truth: Truth = _build(Truth, table, "truth")
    _positive("truth.thrust_scale", truth.thrust_scale)
    if truth.thrust_lag_s < 0:
        raise ConfigError("truth.thrust_lag_s", f"must be >= 0, got {truth.thrust_lag_s!r}")
    for name in VEHICLE_FIELDS:
        value = getattr(truth, name)
        if value is not None:
            _positive(f"truth.{name}", value)
    truth.plant_vehicle(vehicle)
    return truth


def _dispersion(table: Any) -> Dispersion:
    """``[dispersion]``: each ``*_range`` a [low, high] pair, each ``*_fraction`` a number."""
    if not isinstance(table, Mapping):
        raise ConfigError("dispersion", f"must be a table, got {type(table).__name__}")
    known = [f.name for f in fields(Dispersion)]
    values: dict[str, Any] = {}
    for key, raw in table.items():
        path = f"dispersion.{key}"
        if key not in known:
            raise ConfigError(path, f"unknown field; expected one of {sorted(known)}")
        if key.endswith("_fraction"):
            values[key] = _value(raw, path)
            continue
        if not isinstance(raw, list) or len(raw) != 2:
            raise ConfigError(path, f"must be a [low, high] pair, got {raw!r}")
        values[key] = (_value(raw[0], f"{path}[0]"), _value(raw[1], f"{path}[1]"))
    return Dispersion(**values)


def _axis_values(spec: Any, path: str) -> list[float]:
    """A grid axis: a number, a list of numbers, or an inclusive {start, stop, step} range."""
    if isinstance(spec, Mapping):
        for key in spec:
            if key not in ("start", "stop", "step"):
                raise ConfigError(f"{path}.{key}", "unknown range key; use start, stop, step")
        for key in ("start", "stop", "step"):
            if key not in spec:
                raise ConfigError(f"{path}.{key}", "missing range key")
        start, stop, step = (_number(spec, k, path) for k in ("start", "stop", "step"))
        if step <= 0 or stop < start:
            raise ConfigError(path, "range needs step > 0 and stop >= start")
        n = math.floor((stop - start) / step + 1e-9) + 1
        if n > MAX_INITIAL_STATES:
            raise ConfigError(path, f"range has {n} values; at most {MAX_INITIAL_STATES}")
        return [start + i * step for i in range(n)]
    if isinstance(spec, list):
        if not spec:
            raise ConfigError(path, "list must not be empty")
        return [_value(v, f"{path}[{i}]") for i, v in enumerate(spec)]
    return [_value(spec, path)]


_STATE_KEYS = ("rx_m", "rz_m", "vx_m_s", "vz_m_s")


def _check_state_count(field: str, n: int, before: int) -> None:
    """At most ``MAX_INITIAL_STATES`` in a scenario: ``n`` here, ``before`` in earlier cases."""
    if before + n > MAX_INITIAL_STATES:
        earlier = f" after {before} in earlier cases" if before else ""
        raise ConfigError(
            field, f"has {n} initial states{earlier}; at most {MAX_INITIAL_STATES} in a scenario"
        )


def _initial_states(table: Mapping[str, Any], path: str, before: int) -> tuple[InitialState, ...]:
    """The case's initial states, checked before they are built against the scenario's cap,
    ``before`` of it taken by earlier cases."""
    states: list[InitialState] = []
    if "grid" in table:
        grid = table["grid"]
        if not isinstance(grid, Mapping):
            raise ConfigError(f"{path}.grid", "must be a table")
        for key in grid:
            if key not in _STATE_KEYS:
                raise ConfigError(f"{path}.grid.{key}", f"unknown axis; expected {_STATE_KEYS}")
        missing = [k for k in _STATE_KEYS if k not in grid]
        if missing:
            raise ConfigError(f"{path}.grid.{missing[0]}", "missing grid axis")
        axes = [_axis_values(grid[k], f"{path}.grid.{k}") for k in _STATE_KEYS]
        _check_state_count(f"{path}.grid", math.prod(len(axis) for axis in axes), before)
        states += [InitialState(*combo) for combo in itertools.product(*axes)]
    rows = table.get("initial_states", [])
    if not isinstance(rows, list):
        raise ConfigError(f"{path}.initial_states", "must be an array of tables")
    _check_state_count(path, len(states) + len(rows), before)
    for i, row in enumerate(rows):
        states.append(_build(InitialState, row, f"{path}.initial_states[{i}]"))
    if not states:
        raise ConfigError(path, "needs a grid or a list of initial_states")
    return tuple(states)


_SECTIONS = ("vehicle", "mission", "disturbance", "site", "truth", "dispersion", "cases")


def parse_scenario(data: Mapping[str, Any], source: str | None = None) -> Scenario:
    """Validate a parsed TOML document and build a :class:`Scenario`."""
    try:
        for key in data:
            if key not in _SECTIONS:
                raise ConfigError(key, f"unknown section; expected one of {list(_SECTIONS)}")
        for key in ("vehicle", "mission", "cases"):
            if key not in data:
                raise ConfigError(key, "missing section")
        vehicle = _build(Vehicle, data["vehicle"], "vehicle")
        mission = _build(Mission, data["mission"], "mission")
        disturbance = _build(Disturbance, data.get("disturbance", {}), "disturbance")
        _validate(vehicle, mission, disturbance)
        site = _build(LandingSite, data.get("site", {}), "site")
        _validate_site(site)
        truth = _truth(data["truth"], vehicle) if "truth" in data else None
        dispersion = _dispersion(data["dispersion"]) if "dispersion" in data else None
        raw_cases = data["cases"]
        if not isinstance(raw_cases, list) or not raw_cases:
            raise ConfigError("cases", "must be a non-empty array of tables [[cases]]")
        cases, states = [], 0
        for i, raw in enumerate(raw_cases):
            path = f"cases[{i}]"
            if not isinstance(raw, Mapping):
                raise ConfigError(path, "must be a table")
            for key in raw:
                if key not in ("id", "name", "grid", "initial_states"):
                    raise ConfigError(f"{path}.{key}", "unknown field")
            case_id = raw.get("id", i + 1)
            if isinstance(case_id, bool) or not isinstance(case_id, int):
                raise ConfigError(f"{path}.id", f"must be an integer, got {case_id!r}")
            name = raw.get("name", f"case {case_id}")
            if not isinstance(name, str):
                raise ConfigError(f"{path}.name", "must be a string")
            cases.append(Case(case_id, name, _initial_states(raw, path, states)))
            states += len(cases[-1].initial_states)
        samples = states * mission.steps
        if samples > MAX_SCENARIO_SAMPLES:
            raise ConfigError(
                "cases",
                f"initial states x tf_s / dt_s is {samples} control samples; "
                f"at most {MAX_SCENARIO_SAMPLES} in a scenario",
            )
        ids = [c.id for c in cases]
        if len(set(ids)) != len(ids):
            raise ConfigError("cases", f"case ids must be unique, got {ids}")
    except ConfigError as err:
        if source and err.source is None:
            raise ConfigError(err.field, err.message, source) from None
        raise
    return Scenario(vehicle, mission, disturbance, tuple(cases), site, truth, dispersion)


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Load a scenario TOML file; ``None`` loads the paper's scenario shipped with the package."""
    if path is None:
        text = resources.files("sim_vehicle").joinpath("scenarios/paper.toml").read_text()
        source = "paper.toml"
    else:
        source = str(path)
        try:
            text = Path(path).read_text()
        except OSError as err:
            raise ConfigError("file", f"cannot read scenario: {err.strerror}", source) from err
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError("toml", str(err), source) from err
    return parse_scenario(data, source)
