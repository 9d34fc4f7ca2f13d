"""Monte Carlo dispersions: a spread of initial states, vehicles and disturbances to fly.

A :class:`Dispersion` says how far each quantity may stray; :func:`draw` turns one random
stream into one :class:`Draw` (its own vehicle, disturbance and initial state; the mission is
the base scenario's, unchanged). Every quantity is uniform over its range.

Absolute ranges (``*_range``) are [low, high] in the named unit. Relative spreads
(``*_fraction``) scale the base scenario's value by 1 + U[-f, f]:

* initial mass: the wet mass is scaled and the difference goes into the propellant, so the dry
  mass is unchanged (more or less propellant loaded);
* specific impulse, and F_x,max and F_z,max independently.

The disturbance amplitude and noise sigma are drawn over absolute ranges; its frequency is the
base scenario's.

What the guidance is told: the dispersed vehicle announces its own true mass, exhaust velocity
and thrust limits through the normal announcement (``guidance_problem(vehicle, mission)``), as
a real vehicle reports its measured state. A campaign therefore measures robustness to the
spread of initial conditions, vehicles and disturbances, not to a mismatch between announced
and true parameters.

Pure core: no I/O, no clock, no logging; all randomness comes from the Generator passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from pdg_errors import ConfigError
from sim_vehicle.scenario import Disturbance, InitialState, Scenario, Vehicle

Range = tuple[float, float]

_DRAW_ORDER = (
    "rx0_range_m",
    "rz0_range_m",
    "vx0_range_m_s",
    "vz0_range_m_s",
    "wet_mass_fraction",
    "isp_fraction",
    "fx_max_fraction",
    "fz_max_fraction",
    "amplitude_range_m_s2",
    "sigma_range_m_s2",
)
"""One uniform variate per entry, taken from the stream in this order (a fixed count per draw,
so a zero-width range never shifts the variates of the others)."""


@dataclass(frozen=True)
class Dispersion:
    """How far each quantity strays. Defaults cover the paper's IC envelope and beyond it.

    The paper's ICs span rx0 in [-2000, 2000] m, rz0 in [1500, 1900] m, vx0 in [0, 190] m/s
    with vz0 = -75 m/s (Sec. 4); the defaults widen each of these.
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
class Draw:
    """One dispersed descent: what the lander flies with and from (the mission is shared)."""

    vehicle: Vehicle
    disturbance: Disturbance
    initial: InitialState

    def parameters(self) -> dict[str, float]:
        """The dispersed numbers, flat and named with their units (for records)."""
        return {
            "rx0_m": self.initial.rx_m,
            "rz0_m": self.initial.rz_m,
            "vx0_m_s": self.initial.vx_m_s,
            "vz0_m_s": self.initial.vz_m_s,
            "wet_mass_kg": self.vehicle.wet_mass_kg,
            "isp_s": self.vehicle.isp_s,
            "fx_max_n": self.vehicle.fx_max_n,
            "fz_max_n": self.vehicle.fz_max_n,
            "amplitude_m_s2": self.disturbance.amplitude_m_s2,
            "sigma_m_s2": self.disturbance.sigma_m_s2,
        }


def draw(spec: Dispersion, base: Scenario, rng: np.random.Generator) -> Draw:
    """Draw one dispersed vehicle, disturbance and initial state about ``base``.

    Takes exactly ten uniform variates from ``rng`` (in the order of ``_DRAW_ORDER``).
    """
    u = rng.random(len(_DRAW_ORDER))
    value = dict(zip(_DRAW_ORDER, u, strict=True))

    def over(name: str) -> float:
        low, high = getattr(spec, name)
        return float(low + (high - low) * value[name])

    def scale(name: str) -> float:
        f: float = getattr(spec, name)
        return float(1.0 + f * (2.0 * value[name] - 1.0))

    v = base.vehicle
    wet = v.wet_mass_kg * scale("wet_mass_fraction")
    propellant = v.propellant_kg + (wet - v.wet_mass_kg)
    if propellant <= 0.0:
        raise ConfigError(
            "dispersion.wet_mass_fraction", "removes all propellant from the base vehicle"
        )
    vehicle = Vehicle(
        wet_mass_kg=wet,
        propellant_kg=propellant,
        isp_s=v.isp_s * scale("isp_fraction"),
        fx_max_n=v.fx_max_n * scale("fx_max_fraction"),
        fz_max_n=v.fz_max_n * scale("fz_max_fraction"),
    )
    disturbance = Disturbance(
        amplitude_m_s2=over("amplitude_range_m_s2"),
        frequency_rad_s=base.disturbance.frequency_rad_s,
        sigma_m_s2=over("sigma_range_m_s2"),
    )
    initial = InitialState(
        rx_m=over("rx0_range_m"),
        rz_m=over("rz0_range_m"),
        vx_m_s=over("vx0_range_m_s"),
        vz_m_s=over("vz0_range_m_s"),
    )
    return Draw(vehicle, disturbance, initial)


def dispersion_rng(seed: int, index: int) -> np.random.Generator:
    """The stream for draw ``index``'s dispersion."""
    return np.random.default_rng([seed, index])


def flight_rng(seed: int, index: int) -> np.random.Generator:
    """The stream for draw ``index``'s disturbance noise in flight, independent of the above."""
    return np.random.default_rng([seed, index, 1])
