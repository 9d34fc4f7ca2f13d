"""Receding-horizon fuel-optimal guidance: re-solve the convexified SOCP from the measured state.

Every ``replan_period_s`` (1 Hz) the law solves the problem of
:mod:`service.guidance.fuel_optimal` from the measured position, velocity and mass over the
remaining time-to-go, with a fixed node count over the shrinking horizon: the node interval
t_go/N enters as Parameter values only, so one compiled problem serves every re-plan. Between
re-plans it flies the plan: the planned thrust acceleration of the current node times the
measured mass, clipped to the box. Only flight-computer knowledge enters: measured state, mass
and time, the known gravity and the announced limits.

What differs from the reference problem, and why (each a parameter; every gain is a share of a
vehicle's own limits, fuel value or tf, measured on the shipped families of
``sim_vehicle/scenarios``, ``docs/lab/families.md``):

* **Vertical headroom.** The fuel-optimal descent ends in a burn with F_z saturated, so a
  re-plan has no authority left against a downward disturbance. Over the plan's final burn
  (the previous plan's trailing run of intervals at half its largest thrust or more, plus one
  re-plan period; the whole horizon for the first plan) the plan's F_z limit is lowered by a
  share of F_z,max sized from the disturbance the law measures: ``fz_headroom`` (2 %) plus
  ``headroom_sigmas`` (3) RMS of the estimated vertical disturbance over ``spread_window_s``
  (10 s), at most ``fz_headroom_max`` (25 %). The remaining authority is still available, at
  ``headroom_penalty`` (6) times the fuel a velocity change costs the vehicle (m / c per m/s)
  per m/s it provides (a soft limit), so a re-plan that needs it uses it rather than failing.
  A fixed 10 % over the last 10 s (no longer selectable) landed the paper's ICs but cost fuel
  on short descents with no disturbance at all, where the optimum burns at nearly full thrust,
  and a 10 s window left a 25 s descent's final burn unprotected. The floor is small
  because the heavy lander needs most of its margin: with 5 % (``{"fz_headroom": 0.05}``) it
  keeps too much of it back with its disturbance on (``pdg campaign --scenario
  sim_vehicle/scenarios/heavy_low_twr.toml --draws 200 --seed 0 --law convex``: 147 of 200
  landed against 181 with 2 %).
* **Soft terminal condition.** r(tf) = r* and v(tf) = 0 become L1 penalties of
  ``miss_penalty`` (60) times m / c per m/s and, per metre, the same over one re-plan period:
  an exact penalty scaled to the vehicle (a fixed 1000 kg per m and per m/s is 1160 times a
  2 t lander's fuel per m/s, and crashed it): if the target is reachable it is reached, and if
  not the re-plan
  returns a best effort instead of "infeasible".
* **Box at the planned mass** (``box_model = "fixed-mass"``): |u_i| <= F_i,max / m_ref with
  m_ref from the previous plan. With the tangent (``"tangent"``) and a hard limit, a nearly
  infeasible re-plan inflates sigma above ||u||, burning fictitious fuel so the lighter
  modelled vehicle gains thrust acceleration, and commands F_x bursts it has no use for
  (measured: a 2 MN burst at t_go = 3 s, +120 kg on case 1 IC 14). The fixed-mass box leaves
  sigma no such use; with the soft headroom both models land every IC at nearly equal fuel.
* **Cone margin.** The glide slope is tightened by ``cone_margin_m``, tapering linearly to zero
  over the last ``cone_margin_taper`` (a tenth) of tf (the cone's apex is the target). Without
  it the disturbance pushes one descent (seed 0) 0.50 m outside the cone between re-plans.
* **Disturbance estimate** (``estimate_disturbance``, off by default): successive velocities
  and the law's own commands give d_hat (:mod:`service.guidance.estimation`), low-pass
  filtered over ``disturbance_filter_s`` and fed into the plan as a known acceleration
  fading over ``disturbance_lookahead_s``. It lands 60/60 too (seeds 0-3) but costs fuel (mean
  fuel ratio 1.0046 against 1.0024 without, worst 1.0105 against 1.0075): re-planning at 1 Hz
  absorbs the disturbance on its own.

Terminal phase: below t_go = ``terminal`` tf (4 % of tf, 2 s on the paper's) the re-plans
become short and ill-conditioned (node interval 40 ms, the tail burn at its limit), so the law
stops re-planning and flies
ZEM/ZEV, a = 6 ZEM/T^2 - 2 ZEV/T with gravity (and d_hat if estimated) folded in, box-clipped.

Failures: a re-plan that fails (infeasible, solver error, any exception) keeps the previous
plan while it covers the current time; with no usable plan the law flies box-clipped ZEM/ZEV.
A non-finite observation holds the last command. ``step`` never raises, and its command always
lies inside the box. ``StepInfo.extra`` gives the mode (``plan``, ``previous-plan``,
``terminal``, ``zemzev-fallback``, ``rejected-input``), whether this step re-planned, the
solver status, the counts of re-plans and failures, and ``solve_s``, the solver's own reported
time (a diagnostic; everything else is deterministic given the inputs).

Compiled problems are cached per process and node count (:func:`fuel_optimal.solve_shared`),
behind a lock; the law object itself stays a frozen dataclass and its state is explicit.

Each vehicle's re-plan is its own SOCP: ``step_many`` loops over the vehicles, one
:class:`ConvexState` each (held in :class:`ConvexStates`), and answers with the batches.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np

from service.guidance.batch import ObservationBatch, ProblemBatch, StepInfoBatch
from service.guidance.estimation import estimate_disturbance
from service.guidance.fuel_optimal import (
    PlanInputs,
    PlanSolution,
    fixed_mass_box,
    initial_log_mass_guess,
    solve_shared,
    tangent_box,
)
from service.guidance.law import OneVehicle
from service.guidance.problem import Array, GuidanceProblem, Observation, StepInfo
from service.guidance.zemzev import zero_effort_errors


@dataclass(frozen=True)
class ConvexPlan:
    """A solved plan: node k at t0 + k h; ``log_mass`` is ln(m) (absolute) at the nodes."""

    t0_s: float
    interval_s: float
    r_m: Array
    v_m_s: Array
    u_m_s2: Array
    accel_m_s2: Array
    log_mass: Array

    @property
    def end_s(self) -> float:
        return self.t0_s + self.interval_s * len(self.u_m_s2)


@dataclass(frozen=True)
class ConvexState:
    plan: ConvexPlan | None = None
    attempted_at_s: float | None = None
    previous: Observation | None = None
    last_force_n: Array = field(default_factory=lambda: np.zeros(2))
    disturbance_m_s2: Array = field(default_factory=lambda: np.zeros(2))
    disturbance_ms: Array = field(default_factory=lambda: np.zeros(2))
    samples: int = 0
    replans: int = 0
    failures: int = 0
    last_status: str = "none"


@dataclass(frozen=True)
class ConvexStates:
    """N vehicles' :class:`ConvexState`, an object array (N,)."""

    rows: np.ndarray

    @staticmethod
    def of(states: list[ConvexState]) -> ConvexStates:
        rows = np.empty(len(states), dtype=object)
        rows[:] = states
        return ConvexStates(rows)


@dataclass(frozen=True)
class Convex(OneVehicle):
    """Receding-horizon fuel-optimal guidance; the module docstring explains each parameter.

    Defaults: 50 nodes, re-plan at 1 Hz, ZEM/ZEV below t_go = 4 % of tf, 3 linearisations on
    the first plan and one (about the previous plan's mass) per re-plan after, 1 m cone margin
    tapering over the last tenth of tf, F_z headroom of 2 % plus 3 RMS of the measured
    disturbance over the final burn, miss penalties 60 and headroom penalty 6 times the fuel a
    velocity change costs (m / c per m/s).
    """

    name: ClassVar[str] = "convex"
    nodes: int = 50
    replan_period_s: float = 1.0
    terminal: float = 0.04
    first_iterations: int = 3
    cone_margin_m: float = 1.0
    cone_margin_taper: float = 0.1
    fz_headroom: float = 0.02
    headroom_sigmas: float = 3.0
    fz_headroom_max: float = 0.25
    spread_window_s: float = 10.0
    estimate_disturbance: bool = False
    disturbance_filter_s: float = 1.0
    disturbance_lookahead_s: float = 3.0
    box_model: Literal["fixed-mass", "tangent"] = "fixed-mass"
    headroom_penalty: float = 6.0
    miss_penalty: float = 60.0
    t_go_floor_s: float = 0.05

    def __post_init__(self) -> None:
        if self.nodes < 2:
            raise ValueError(f"nodes must be >= 2, got {self.nodes}")
        if self.replan_period_s <= 0:
            raise ValueError("replan_period_s must be > 0")
        if not 0.0 <= self.fz_headroom <= self.fz_headroom_max < 1.0:
            raise ValueError("need 0 <= fz_headroom <= fz_headroom_max < 1")
        if not (self.headroom_sigmas >= 0.0 and self.spread_window_s > 0.0):
            raise ValueError("need headroom_sigmas >= 0 and spread_window_s > 0")
        if self.first_iterations < 1:
            raise ValueError("first_iterations must be >= 1")

    def reset_many(self, problems: ProblemBatch, observations: ObservationBatch) -> ConvexStates:
        return ConvexStates.of([ConvexState() for _ in range(len(observations))])

    def step_many(
        self, state: ConvexStates, observations: ObservationBatch, problems: ProblemBatch
    ) -> tuple[ConvexStates, Array, StepInfoBatch]:
        """One SOCP per vehicle: :meth:`step_vehicle` on each row in turn. A vehicle whose
        observation was rejected reports d_hat NaN (its ``StepInfo`` has none)."""
        n = len(observations)
        states, forces, infos = [], np.zeros((n, 2)), []
        for i in range(n):
            new, forces[i], info = self.step_vehicle(
                state.rows[i], observations.row(i), problems.row(i)
            )
            states.append(new)
            infos.append(info)
        d_hat = np.array(
            [
                np.full(2, np.nan)
                if i.disturbance_estimate_m_s2 is None
                else i.disturbance_estimate_m_s2
                for i in infos
            ]
        ).reshape(n, 2)
        keys = dict.fromkeys(k for i in infos for k in i.extra)
        extra = {}
        for key in keys:
            extra[key] = np.empty(n, dtype=object)
            extra[key][:] = [i.extra.get(key) for i in infos]
        return ConvexStates.of(states), forces, StepInfoBatch(None, None, d_hat, extra)

    def commanded(self, state: ConvexStates, force_n: Array) -> ConvexStates:
        """``state`` told the thrust actually commanded (N, 2)."""
        return ConvexStates.of(
            [
                dataclasses.replace(s, last_force_n=f)
                for s, f in zip(state.rows, force_n, strict=True)
            ]
        )

    def headroom_fraction(self, obs: Observation, problem: GuidanceProblem, spread: Array) -> float:
        """The share of F_z,max the plan keeps in hand over its final burn: ``fz_headroom`` plus
        ``headroom_sigmas`` RMS of the estimated vertical disturbance, as a share of F_z,max at
        the measured mass, at most ``fz_headroom_max``."""
        rms = math.sqrt(max(float(spread[1]), 0.0))
        share = self.fz_headroom + self.headroom_sigmas * rms * obs.mass_kg / problem.fz_max_n
        return min(share, self.fz_headroom_max)

    # ------------------------------------------------------------------ planning
    def _inputs(
        self,
        problem: GuidanceProblem,
        obs: Observation,
        t_go: float,
        z_ref: Array,
        disturbance: Array,
        window_s: float,
        headroom_share: float,
    ) -> PlanInputs:
        n = self.nodes
        h = t_go / n
        node_t_go = t_go - h * np.arange(1, n + 1)
        taper = np.clip(node_t_go / max(self.cone_margin_taper * problem.tf_s, 1e-9), 0.0, 1.0)
        margin = self.cone_margin_m * taper
        interval_t_go = t_go - h * np.arange(n)
        derate = np.where(interval_t_go <= window_s, headroom_share, 0.0)
        limits = np.vstack([np.full(n, problem.fx_max_n), problem.fz_max_n * (1.0 - derate)])
        mass_ref = obs.mass_kg * np.exp(z_ref[:-1])
        if self.box_model == "tangent":
            a, b = tangent_box(limits, obs.mass_kg, z_ref[:-1])
        else:
            a, b = fixed_mass_box(limits, mass_ref)
        headroom = problem.fz_max_n * derate / mass_ref
        fuel_per_m_s = obs.mass_kg / problem.exhaust_velocity_m_s
        z_floor = math.log(problem.dry_mass_kg / obs.mass_kg) if obs.mass_kg > 0 else 0.0
        start = h * np.arange(n)
        fade = np.exp(-start / max(self.disturbance_lookahead_s, 1e-9))
        accel = disturbance[None, :] * fade[:, None]
        return PlanInputs(
            obs.r_m,
            obs.v_m_s,
            obs.mass_kg,
            h,
            a,
            b,
            np.full(n + 1, z_floor),
            margin,
            accel_m_s2=accel,
            miss_penalty_kg_per_m=self.miss_penalty * fuel_per_m_s / self.replan_period_s,
            miss_penalty_kg_per_m_s=self.miss_penalty * fuel_per_m_s,
            headroom_z_m_s2=headroom,
            headroom_penalty_kg_per_m_s=self.headroom_penalty * fuel_per_m_s,
        )

    def _solve(
        self,
        problem: GuidanceProblem,
        obs: Observation,
        t_go: float,
        previous: ConvexPlan | None,
        disturbance: Array,
        headroom: float,
    ) -> tuple[ConvexPlan | None, str, float]:
        n = self.nodes
        node_t = obs.t_s + np.linspace(0.0, t_go, n + 1)
        if previous is not None:
            z_ref = np.interp(
                node_t, previous.t0_s + previous.interval_s * np.arange(n + 1), previous.log_mass
            ) - math.log(obs.mass_kg)
            iterations = 1
        else:
            z_ref = initial_log_mass_guess(n)
            iterations = self.first_iterations
        solved: PlanSolution | None = None
        status, solve_s = "none", 0.0
        window = t_go  # the first plan keeps the headroom throughout, later ones in the final burn
        if previous is not None:
            window = _final_burn_s(previous) + self.replan_period_s
        inputs = self._inputs(problem, obs, t_go, z_ref, disturbance, window, headroom)
        for _ in range(iterations):
            sol = solve_shared(n, problem, inputs, soft=True)
            status, solve_s = sol.status, solve_s + sol.solve_s
            if not sol.solved:
                break
            solved = sol
            inputs = self._inputs(problem, obs, t_go, sol.z, disturbance, window, headroom)
        if solved is None or not np.all(np.isfinite(solved.u_m_s2)):
            return None, status, solve_s
        plan = ConvexPlan(
            t0_s=obs.t_s,
            interval_s=t_go / n,
            r_m=solved.r_m,
            v_m_s=solved.v_m_s,
            u_m_s2=solved.u_m_s2,
            accel_m_s2=np.asarray(inputs.accel_m_s2, dtype=float),
            log_mass=solved.z + math.log(obs.mass_kg),
        )
        return plan, status, solve_s

    # ------------------------------------------------------------------ commands
    @staticmethod
    def _track(plan: ConvexPlan, obs: Observation) -> Array:
        """The planned thrust acceleration of the node that contains the current time. A
        sample on a node's start counts as in it within a millionth of a node: sample times are
        decimal (55.4 - 55.0 is 0.3999... in binary), and flying the node before instead
        delays a final burn by a sample, which at the edge of the thrust limit makes every
        later re-plan infeasible (it crashed 11 of 199 calm ``gfold_light`` draws)."""
        n = len(plan.u_m_s2)
        k = int(min(max(math.floor((obs.t_s - plan.t0_s) / plan.interval_s + 1e-6), 0), n - 1))
        return np.asarray(plan.u_m_s2[k], dtype=float)

    def _zemzev(self, obs: Observation, problem: GuidanceProblem, disturbance: Array) -> Array:
        t_go = max(problem.tf_s - obs.t_s, self.t_go_floor_s)
        zem, zev = zero_effort_errors(obs, problem, t_go)
        zem = zem - 0.5 * disturbance * t_go**2
        zev = zev - disturbance * t_go
        return np.asarray(6.0 * zem / t_go**2 - 2.0 * zev / t_go, dtype=float)

    def step_vehicle(
        self, state: ConvexState, observation: Observation, problem: GuidanceProblem
    ) -> tuple[ConvexState, Array, StepInfo]:
        """One vehicle's step."""
        obs = observation
        fmax = problem.thrust_max_n
        finite = (
            math.isfinite(obs.t_s)
            and math.isfinite(obs.mass_kg)
            and obs.mass_kg > 0
            and bool(np.all(np.isfinite(obs.r_m)))
            and bool(np.all(np.isfinite(obs.v_m_s)))
        )
        if not finite:
            held = np.clip(np.nan_to_num(state.last_force_n), -fmax, fmax)
            return state, held, StepInfo(extra={"mode": "rejected-input", **_counts(state)})

        disturbance, spread, samples = state.disturbance_m_s2, state.disturbance_ms, state.samples
        if state.previous is not None:
            dt = obs.t_s - state.previous.t_s
            if dt > 0:
                sample = estimate_disturbance(state.previous, obs, state.last_force_n, problem)
                if np.all(np.isfinite(sample)):
                    samples += 1
                    weight = max(1.0 - math.exp(-dt / self.spread_window_s), 1.0 / samples)
                    spread = spread + weight * (sample * sample - spread)
                    if self.estimate_disturbance:
                        gain = 1.0 - math.exp(-dt / max(self.disturbance_filter_s, 1e-9))
                        disturbance = disturbance + gain * (sample - disturbance)

        t_go = problem.tf_s - obs.t_s
        plan, status = state.plan, state.last_status
        replans, failures = state.replans, state.failures
        attempted = state.attempted_at_s
        replanned = False
        extra: dict[str, Any] = {}
        if t_go <= self.terminal * problem.tf_s:
            mode = "terminal"
            accel = self._zemzev(obs, problem, disturbance)
        else:
            due = (
                attempted is None
                or obs.t_s - attempted >= self.replan_period_s - 1e-9
                or obs.t_s < attempted
            )
            if due:
                attempted = obs.t_s
                try:
                    headroom = self.headroom_fraction(obs, problem, spread)
                    new_plan, status, solve_s = self._solve(
                        problem, obs, t_go, plan, disturbance, headroom
                    )
                except Exception as err:  # the law must never raise: report and fall back
                    new_plan, status, solve_s = None, f"error: {type(err).__name__}: {err}", 0.0
                replanned = True
                if new_plan is not None:
                    plan = new_plan
                    replans += 1
                else:
                    failures += 1
                extra["solve_s"] = solve_s
            if plan is not None and plan.t0_s <= obs.t_s < plan.end_s:
                mode = "plan" if plan.t0_s == attempted else "previous-plan"
                accel = self._track(plan, obs)
            else:
                mode = "zemzev-fallback"
                accel = self._zemzev(obs, problem, disturbance)
        force = np.clip(obs.mass_kg * accel, -fmax, fmax)
        if not np.all(np.isfinite(force)):
            force = np.zeros(2)
        new_state = ConvexState(
            plan=plan,
            attempted_at_s=attempted,
            previous=obs,
            last_force_n=force,
            disturbance_m_s2=disturbance,
            disturbance_ms=spread,
            samples=samples,
            replans=replans,
            failures=failures,
            last_status=status,
        )
        extra.update(mode=mode, replanned=replanned, status=status, **_counts(new_state))
        return new_state, force, StepInfo(disturbance_estimate_m_s2=disturbance, extra=extra)


def _final_burn_s(plan: ConvexPlan) -> float:
    """How long before the plan's end its final burn begins: the trailing run of intervals
    whose thrust acceleration is at least half the plan's largest."""
    size = np.linalg.norm(plan.u_m_s2, axis=1)
    low = np.flatnonzero(size < 0.5 * np.max(size))
    start = 0 if len(low) == 0 else int(low[-1]) + 1
    return max(plan.end_s - (plan.t0_s + start * plan.interval_s), 0.0)


def _counts(state: ConvexState) -> dict[str, int]:
    return {"replans": state.replans, "failures": state.failures}
