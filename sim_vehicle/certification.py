"""Certifying a fuel-optimal reference: a lossless relaxation whose thrust, flown, lands.

The reference SOCP (:mod:`service.guidance.fuel_optimal`) relaxes ||u|| = sigma to
||u|| <= sigma. Its optimum is the real problem's only where that relaxation is lossless. Where
sigma > ||u||, the solution burns propellant that buys no thrust: the lower mass loosens the
mass-dependent box F_max/m, so the plan gets more thrust acceleration than the vehicle has.
That fuel is fictitious, and the thrust does not fly the vehicle it was solved for. So a
solution the solver calls optimal is certified only if both of these hold:

(a) lossless: ``slack_max_m_s2`` = max_k (sigma_k - ||u_k||) <= LOSSLESS_TOLERANCE * a_max,
    with a_max = ||(F_x,max, F_z,max)|| / m_dry, the largest thrust acceleration the box
    allows at any mass. The bound sits far above solver round-off, and a slack within it burns
    at most m0 * LOSSLESS_TOLERANCE * a_max * tf / c of fictitious propellant (see
    :data:`LOSSLESS_TOLERANCE`).
(b) lands open loop: the reference's thrust, held per control sample and flown through the
    truth dynamics with no disturbance, meets the scoring's ``landed`` definition
    (:mod:`sim_vehicle.outcome`) unchanged: miss <= 1 m and speed <= 1 m/s at tf, cone margin
    >= -0.5 m at every sample, never below the floor, inside the box.

Otherwise the status is ``not_lossless`` (a fails; checked first) or ``not_landed`` (b fails).
A solve that found no solution keeps the solver's status (``infeasible``, ...).

Measured on the paper's 60 ICs (``pdg reference --nodes N``): slack <= 3.1e-8 m/s^2 at 50,
100, 200 and 500 nodes, i.e. <= 6e-10 a_max (a_max = 51.5 m/s^2), 1600 times inside (a).
Open loop at 100 nodes: miss <= 0.039 m, speed <= 1e-8 m/s, cone margin >= -0.071 m; at 500
nodes: 0.0015 m, 1e-8 m/s, -0.003 m; all 60 land. At 50 nodes (1 s intervals) the flight cuts
the cone between nodes by up to 1.7 m on 3 ICs, so those are ``not_landed`` there: the strict
definition is kept, and a campaign's draws, which are certified at 100 nodes or more, refine
instead (:func:`sim_vehicle.reference.solve_draw_reference`). On the 1000-draw campaign
(``pdg campaign --draws 1000 --seed 0``) the certified draws have slack <= 8.5e-8 m/s^2
(2e-9 a_max), open-loop miss <= 0.05 m and cone margin >= -0.49 m; the 8 that are not lossless
have slack 715 to 6810 m/s^2 (14 to 140 a_max at 500 nodes, seven to eight orders of magnitude
outside (a)), and their thrust misses by 232 to 2237 m.

Pure core: no I/O, no clock, no logging.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from service.guidance.fuel_optimal import SOLVED, FuelOptimalResult
from sim_vehicle.outcome import Outcome
from sim_vehicle.scenario import Vehicle

LOSSLESS_TOLERANCE = 1e-6
"""Largest slack, as a fraction of a_max, of a lossless relaxation.

From below: Clarabel stops at relative feasibility and gap tolerances of 1e-8 in units where
accelerations are O(1) (10 m/s^2), so a tight cone leaves a slack of order 1e-8 of a_max or
less (measured: 6e-10). The bound sits a hundred times above that. From above: a slack of at
most s on every interval lowers ln(m) by at most s tf / c more than the thrust needs, so the
fictitious propellant is at most m0 s tf / c; at s = 1e-6 a_max that is 1e-6 m0 a_max tf / c
(7e-7 of the wet mass for the paper's vehicle, 0.04 kg), far below the 1e-3 fuel agreement a
campaign asks of its grids and the fuel ratio's printed digits."""

NOT_LOSSLESS = "not_lossless"
NOT_LANDED = "not_landed"
UNCERTIFIED = frozenset({NOT_LOSSLESS, NOT_LANDED})
"""The statuses of a solution the solver found but certification rejects."""


def max_thrust_acceleration_m_s2(vehicle: Vehicle) -> float:
    """a_max = ||(F_x,max, F_z,max)|| / m_dry: an upper bound on ||u|| at any mass."""
    return math.hypot(vehicle.fx_max_n, vehicle.fz_max_n) / vehicle.dry_mass_kg


def slack_tolerance_m_s2(vehicle: Vehicle) -> float:
    """The largest ``slack_max_m_s2`` of a lossless relaxation for ``vehicle``."""
    return LOSSLESS_TOLERANCE * max_thrust_acceleration_m_s2(vehicle)


@dataclass(frozen=True)
class Certificate:
    """The verdict on one reference solve. NaN (and None) where the solver found nothing.

    ``status`` is the solver's (``optimal``, ``optimal_inaccurate``) when certified,
    ``not_lossless`` or ``not_landed`` when not, and the solver's own status when unsolved.
    The ``open_loop_*`` figures score the reference's thrust flown open loop.
    """

    status: str
    solver_status: str
    slack_max_m_s2: float
    slack_tolerance_m_s2: float
    open_loop_landed: bool | None
    open_loop_miss_m: float
    open_loop_speed_m_s: float
    open_loop_min_cone_margin_m: float

    @property
    def certified(self) -> bool:
        return self.status in SOLVED

    @property
    def lossless(self) -> bool:
        return self.slack_max_m_s2 <= self.slack_tolerance_m_s2


def certify(result: FuelOptimalResult, vehicle: Vehicle, open_loop: Outcome | None) -> Certificate:
    """Certify ``result``, solved for ``vehicle``, given its open-loop flight ``open_loop``.

    ``open_loop`` is needed for a solved ``result`` (else ``ValueError``) and ignored otherwise.
    """
    tolerance = slack_tolerance_m_s2(vehicle)
    if not result.solved:
        nan = math.nan
        return Certificate(result.status, result.status, nan, tolerance, None, nan, nan, nan)
    if open_loop is None:
        raise ValueError("a solved reference needs its open-loop flight to be certified")
    slack = float(result.slack_max_m_s2)
    if not slack <= tolerance:  # NaN is not lossless either
        status = NOT_LOSSLESS
    elif not open_loop.landed:
        status = NOT_LANDED
    else:
        status = result.status
    return Certificate(
        status,
        result.status,
        slack,
        tolerance,
        open_loop.landed,
        open_loop.miss_m,
        open_loop.touchdown_speed_m_s,
        open_loop.min_glide_slope_margin_m,
    )
