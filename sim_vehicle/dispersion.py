"""Monte Carlo dispersions: a spread of initial states, vehicles and disturbances to fly.

A :class:`Dispersion` (defined with the scenario, whose ``[dispersion]`` table it is) says how
far each quantity may stray; :func:`envelope` is a scenario's own, and :func:`draw` turns one
random stream into one :class:`Draw` (its own vehicle, disturbance and initial state; the
mission is the base scenario's, unchanged). Every quantity is uniform over its range.

Absolute ranges (``*_range``) are [low, high] in the named unit. Relative spreads
(``*_fraction``) scale the base scenario's value by 1 + U[-f, f]:

* initial mass: the wet mass is scaled and the difference goes into the propellant, so the dry
  mass is unchanged (more or less propellant loaded);
* specific impulse, and F_x,max and F_z,max independently.

The disturbance amplitude and noise sigma are drawn over absolute ranges; its frequency is the
base scenario's.

What the guidance is told: the dispersed vehicle announces its own mass, exhaust velocity and
thrust limits through the normal announcement (``guidance_problem(vehicle, mission)``), as a
real vehicle reports its measured state. Without ``[truth]`` a campaign therefore measures
robustness to the spread of initial conditions, vehicles and disturbances alone. A mismatch
between announced and true parameters is the scenario's ``[truth]``
(:class:`~sim_vehicle.scenario.Truth`), applied on top of each draw for the plant alone: every
vehicle field it gives replaces the draw's value (absolute), and its thrust scale, lag and bias
are flown as given; the draw's announcement and its record's parameters stay the dispersed
vehicle's.

Pure core: no I/O, no clock, no logging; all randomness comes from the Generator passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pdg_errors import ConfigError
from sim_vehicle.scenario import Dispersion, Disturbance, InitialState, Range, Scenario, Vehicle

__all__ = [
    "Dispersion",
    "Draw",
    "Range",
    "dispersion_rng",
    "draw",
    "envelope",
    "flight_rng",
]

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


def envelope(scenario: Scenario) -> Dispersion:
    """The campaign envelope of a scenario's family: its ``[dispersion]`` table, or else the
    bounding box of its initial states (each axis [min, max] over every case) with the
    default vehicle and disturbance spreads of :class:`Dispersion`."""
    if scenario.dispersion is not None:
        return scenario.dispersion
    states = [s for case in scenario.cases for s in case.initial_states]

    def box(name: str) -> Range:
        values = [getattr(s, name) for s in states]
        return (min(values), max(values))

    return Dispersion(
        rx0_range_m=box("rx_m"),
        rz0_range_m=box("rz_m"),
        vx0_range_m_s=box("vx_m_s"),
        vz0_range_m_s=box("vz_m_s"),
    )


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
