"""Fuel-optimal powered descent by lossless convexification (G-FOLD style), as an SOCP.

The problem is the paper's as stated (eqs. 1, 4-7, Sec. 2.1) with the mass-flow sign corrected:
fixed horizon, thrust box |F_x| <= F_x,max and |F_z| <= F_z,max, glide slope
|r_x - x*| <= tan(theta)(r_z - z_f) and r_z >= z_f at every node after the first, terminal
r = [x*, z_f] and v = 0, m_dot = -||F||/c, no disturbance. Fuel is minimised.

Change of variables (Acikmese-Blackmore lossless convexification): u = F/m, sigma >= ||u||
(tight at the optimum, reported as ``slack_max``), z = ln(m/m0), so z_dot = -sigma/c and the
dynamics are linear. The box |u_i| <= F_i,max e^{-z}/m0 is not convex; it is replaced by the
tangent of e^{-z} at a reference log-mass profile, which lies below e^{-z}, so every iterate is
feasible for the true box. Re-linearising about the last solution converges in a few iterations.

Discretisation: N intervals of length h, u and sigma held over each interval (zero-order hold on
u). For a thrust held constant over an interval the rocket equation gives the velocity change
c (z_k - z_{k+1}) along the thrust, which is exactly h u_k when sigma_k = ||u_k||; so the model
matches a vehicle that holds F_k = m_k u_k phi(sigma_k h / c), phi(x) = (1 - e^{-x})/x, up to a
position error of order h^2 ||u|| sigma h / c per interval.

Lower bound (optional): the same SOCP with the box replaced by the chord of e^{-z} over the
log-mass range any descent using no more fuel than the optimum can have, widened for phi; its
optimum bounds the discretised problem's from below (up to solver tolerance).

Measured on the paper's 60 ICs at 500 nodes (0.1 s each, one per control sample): every IC
optimal; fuel within 0.012 % of FINDINGS.md section 4 (which rounds to 1 kg); optimum minus
lower bound <= 2.9 kg (case 1), 0.01 kg (case 2), 0.6 kg (case 3); sigma - ||u|| <= 5e-9;
the fuel changes by < 0.01 kg from the 2nd to the 3rd linearisation; ~0.08 s per SOCP.

The cvxpy problem is built once per node count with Parameters only (DPP) and compiled when
the :class:`FuelOptimalSocp` is made: cvxpy's compiled map from the Parameters to the solver's
data is kept, and a solve evaluates it with numpy and calls Clarabel directly, without cvxpy
(whose per-solve overhead, ~4 ms, was about a third of a 50-node solve). Clarabel gets the very
data cvxpy would give it, in the same layout and with the same default settings, so the
solutions are bit for bit those of ``problem.solve(solver=cp.CLARABEL)``; statuses are cvxpy's
names (a Clarabel failure is ``solver_error: SolverError``, as cvxpy raised it), but no
"inaccurate" warning is emitted. ``soft=True`` builds the variant the receding-horizon law
uses (soft terminal condition and soft vertical headroom; see :mod:`service.guidance.convex`).
Like every guidance core this module does no I/O, reads no clock and does not log;
``solve_s`` is the solver's own reported time. cvxpy and Clarabel are imported only when a
problem is built, so the module imports without them.
"""

from __future__ import annotations

import importlib.util
import math
import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from pdg_errors import PdgError
from service.guidance.problem import Array, GuidanceProblem

if TYPE_CHECKING:
    import cvxpy as cp

SOLVED = frozenset({"optimal", "optimal_inaccurate"})
"""Statuses whose solution is used; anything else (infeasible, solver_error, ...) is not."""

LENGTH_SCALE_M = 1000.0
TIME_SCALE_S = 10.0
LOG_MASS_SCALE = 0.1
"""The SOCP is solved in these units (velocity L/T, acceleration L/T^2) so Clarabel sees O(1)
numbers; unscaled, its iterates stall a few percent above the optimum at 500 nodes."""

DEFAULT_NODES = 500
DEFAULT_ITERATIONS = 3
INITIAL_FUEL_GUESS_FRACTION = 0.1
"""First linearisation: mass falling linearly by this fraction of m0 over the horizon."""


class SolverUnavailableError(PdgError, ImportError):
    """cvxpy or Clarabel is missing; install the ``convex`` extra (pip install pdg[convex])."""


def _cvxpy() -> Any:
    try:
        import cvxpy
    except ImportError as err:
        raise SolverUnavailableError(
            f"the fuel-optimal SOCP needs cvxpy ({err}); install it with: pip install 'pdg[convex]'"
        ) from err
    if importlib.util.find_spec("clarabel") is None:
        raise SolverUnavailableError(
            "the fuel-optimal SOCP needs the Clarabel solver; install it with: "
            "pip install 'pdg[convex]'"
        )
    return cvxpy


def phi(x: Array) -> Array:
    """(1 - e^{-x})/x, with phi(0) = 1: thrust per unit (m_k u_k) for a held force."""
    x = np.asarray(x, dtype=float)
    small = np.abs(x) < 1e-8
    safe = np.where(small, 1.0, x)
    return np.where(small, 1.0 - 0.5 * x, -np.expm1(-safe) / safe)


@dataclass(frozen=True)
class PlanSolution:
    """One SOCP solve. Arrays hold N+1 nodes (states) or N intervals (controls); NaN if unsolved.

    ``z`` is ln(m/m0) with m0 the initial mass of the solve; ``u_m_s2`` the thrust acceleration
    held over each interval and ``sigma_m_s2`` its slack bound.
    """

    status: str
    r_m: Array
    v_m_s: Array
    z: Array
    u_m_s2: Array
    sigma_m_s2: Array
    solve_s: float

    @property
    def solved(self) -> bool:
        return self.status in SOLVED


@dataclass(frozen=True)
class PlanInputs:
    """Numbers for one solve, N intervals of ``interval_s``.

    ``box_a``/``box_b`` (2, N): |u_i,k| <= b_i,k - a_i,k z_k. ``z_min`` (N+1): floor on
    ln(m/m0). ``cone_margin_m`` (N): glide-slope tightening at nodes 1..N. ``accel_m_s2``
    (N, 2) or (2,): known acceleration besides gravity over each interval (a disturbance
    estimate), zero for the paper's problem.

    Used only by a problem built with ``soft=True`` (otherwise r_N = r* and v_N = 0 are hard
    and the box is strict): the miss penalties, fuel-equivalent kg per metre of |r_N - r*|_1
    and per m/s of |v_N|_1; ``headroom_z_m_s2`` (N), vertical thrust acceleration allowed
    beyond ``box_b`` at ``headroom_penalty_kg_per_m_s`` per m/s of velocity change it gives.
    """

    r0_m: Array
    v0_m_s: Array
    mass0_kg: float
    interval_s: float
    box_a: Array
    box_b: Array
    z_min: Array
    cone_margin_m: Array
    accel_m_s2: Array = field(default_factory=lambda: np.zeros(2))
    miss_penalty_kg_per_m: float = 0.0
    miss_penalty_kg_per_m_s: float = 0.0
    headroom_z_m_s2: Array = field(default_factory=lambda: np.zeros(1))
    headroom_penalty_kg_per_m_s: float = 0.0


_CLARABEL_STATUS = {
    "Solved": "optimal",
    "PrimalInfeasible": "infeasible",
    "DualInfeasible": "unbounded",
    "AlmostSolved": "optimal_inaccurate",
    "AlmostPrimalInfeasible": "infeasible_inaccurate",
    "AlmostDualInfeasible": "unbounded_inaccurate",
    "MaxIterations": "user_limit",
    "MaxTime": "user_limit",
}
"""Clarabel's statuses by the names cvxpy gives them (its ``CLARABEL.STATUS_MAP``). Any other
(NumericalError, InsufficientProgress, ...) is a solver error, which cvxpy raised as a
``SolverError``: it is reported as ``solver_error: SolverError``, as when cvxpy solved."""

NONNEG_TOLERANCE = 1e-10
"""A nonneg Parameter takes values down to minus this (cvxpy's ``GENERAL_PROJECTION_TOL``)."""


@dataclass(frozen=True)
class _Slot:
    """Where a Parameter's value (flattened in Fortran order) sits in the parameter vector."""

    name: str
    start: int
    stop: int


class _ConicData:
    """The solver data of a compiled problem, as an affine map of the parameter vector.

    cvxpy compiles a DPP problem to a tensor with one row per stored entry of the solver's
    [A | b] and of q, the entry being that row times [parameters, 1]. Here every row has a
    single term, a coefficient times one parameter (or times the trailing 1), so the data of a
    solve is one gather and multiply. The numbers are the ones cvxpy computes (its sparse
    product gives 0.0 + coefficient * parameter; A is negated, as cvxpy hands Clarabel -A),
    in its sparse layout, explicit zeros included, so Clarabel does the same arithmetic.
    """

    def __init__(self, cvx: Any, problem: cp.Problem, params: dict[str, Any]) -> None:
        import scipy.sparse as sp

        for param in params.values():  # any admissible values: the tensors do not use them
            param.value = np.ones(param.shape)
        data, _, _ = problem.get_problem_data(cvx.CLARABEL)
        prog = data[cvx.settings.PARAM_PROB]
        nx = int(prog.x.size)
        by_id = {param.id: name for name, param in params.items()}
        self.slots = [
            _Slot(by_id[pid], col, col + int(prog.param_id_to_size[pid]))
            for pid, col in prog.param_id_to_col.items()
            if pid in by_id
        ]
        self.size = int(prog.total_param_size) + 1
        (self.constant,) = (c for pid, c in prog.param_id_to_col.items() if pid not in by_id)
        prog.reduced_A.cache()
        reduced = prog.reduced_A.reduced_mat.tocsr()
        indices, indptr, (rows, cols) = prog.reduced_A.problem_data_index
        q_tensor = prog.q.tocoo()
        q_tensor.eliminate_zeros()
        in_q = q_tensor.row < nx
        dims = prog.cone_dims
        if (  # pragma: no cover - a construction error
            any(getattr(prog, attr, None) is not None for attr in ("P", "lb_tensor", "ub_tensor"))
            or dims.psd
            or dims.exp
            or dims.p3d
            or dims.pnd
            or cols != nx + 1
            or np.any(np.diff(reduced.indptr) != 1)
            or len(np.unique(q_tensor.row[in_q])) != np.count_nonzero(in_q)
        ):
            raise RuntimeError("fuel-optimal SOCP compiled to an unexpected form")
        self.coef = np.asarray(reduced.data, dtype=float)
        self.column = np.asarray(reduced.indices, dtype=np.intp)
        self.split = int(indptr[nx])
        self.b_rows = np.asarray(indices[self.split :], dtype=np.intp)
        self.q_rows = np.asarray(q_tensor.row[in_q], dtype=np.intp)
        self.q_column = np.asarray(q_tensor.col[in_q], dtype=np.intp)
        self.q_coef = np.asarray(q_tensor.data[in_q], dtype=float)
        self.nx = nx
        self.rows = int(rows)
        self.A = sp.csc_array(
            (np.zeros(self.split), indices[: self.split], indptr[: nx + 1]), shape=(rows, nx)
        )
        self.P = sp.triu(sp.csc_array((nx, nx))).tocsc()
        self.var_offset = {int(k): int(v) for k, v in prog.var_id_to_col.items()}
        self.dims = (int(dims.zero), int(dims.nonneg), tuple(int(d) for d in dims.soc))

    def update(self, pv: Array) -> tuple[Array, Array]:
        """Write A's entries for parameter vector ``pv`` into ``self.A``; return (q, b)."""
        values = self.coef * pv[self.column]
        values += 0.0  # as the sparse product's sum starting from 0.0 (-0.0 becomes 0.0)
        np.negative(values[: self.split], out=self.A.data)
        b = np.zeros(self.rows)
        b[self.b_rows] = values[self.split :]
        q = np.zeros(self.nx)
        q[self.q_rows] = self.q_coef * pv[self.q_column] + 0.0
        return q, b


class FuelOptimalSocp:
    """The parametrised SOCP for a fixed node count; build once, solve many times.

    ``soft`` replaces the hard terminal condition and the strict F_z limit by exact penalties
    (see :class:`PlanInputs`). Not thread-safe: a solve writes the compiled data in place.
    The problem data (gravity, exhaust velocity, target, glide slope) are Parameters too, so
    one compiled problem serves any vehicle.
    """

    def __init__(self, nodes: int, *, soft: bool = False) -> None:
        if nodes < 2:
            raise ValueError(f"nodes must be >= 2, got {nodes}")
        cvx = _cvxpy()
        n = nodes
        self.nodes = n
        self.soft = soft
        self._p = {
            "r0": cvx.Parameter(2),
            "v0": cvx.Parameter(2),
            "h": cvx.Parameter(nonneg=True),
            "h2": cvx.Parameter(nonneg=True),
            "h_c": cvx.Parameter(nonneg=True),
            "dv_ext": cvx.Parameter((n, 2)),
            "dr_ext": cvx.Parameter((n, 2)),
            "target": cvx.Parameter(2),
            "tan": cvx.Parameter(nonneg=True),
            "cone_offset": cvx.Parameter(n),
            "ax": cvx.Parameter(n, nonneg=True),
            "bx": cvx.Parameter(n),
            "az": cvx.Parameter(n, nonneg=True),
            "bz": cvx.Parameter(n),
            "z_min": cvx.Parameter(n + 1),
            "w_r": cvx.Parameter(nonneg=True),
            "w_v": cvx.Parameter(nonneg=True),
            "w_q": cvx.Parameter(nonneg=True),
            "q_max": cvx.Parameter(n, nonneg=True),
        }
        p = self._p
        r = cvx.Variable((n + 1, 2))
        v = cvx.Variable((n + 1, 2))
        z = cvx.Variable(n + 1)
        u = cvx.Variable((n, 2))
        s = cvx.Variable(n)
        constraints = [
            r[0] == p["r0"],
            v[0] == p["v0"],
            z[0] == 0.0,
            r[1:] == r[:-1] + p["h"] * v[:-1] + p["h2"] * u + p["dr_ext"],
            v[1:] == v[:-1] + p["h"] * u + p["dv_ext"],
            z[1:] == z[:-1] - p["h_c"] * s,
            cvx.SOC(s, u, axis=1),
            cvx.abs(u[:, 0]) <= p["bx"] - cvx.multiply(p["ax"], z[:-1]),
            cvx.abs(r[1:, 0] - p["target"][0]) <= p["tan"] * r[1:, 1] - p["cone_offset"],
            r[1:, 1] >= p["target"][1],
            z >= p["z_min"],
        ]
        objective = -z[n]
        if soft:
            miss = cvx.Variable(2)
            headroom = cvx.Variable(n, nonneg=True)
            constraints += [
                miss == r[n] - p["target"],
                cvx.abs(u[:, 1]) <= p["bz"] - cvx.multiply(p["az"], z[:-1]) + headroom,
                headroom <= p["q_max"],
            ]
            objective = (
                objective
                + p["w_r"] * cvx.sum(cvx.abs(miss))
                + p["w_v"] * cvx.sum(cvx.abs(v[n]))
                + p["w_q"] * cvx.sum(headroom)
            )
        else:
            constraints += [
                cvx.abs(u[:, 1]) <= p["bz"] - cvx.multiply(p["az"], z[:-1]),
                r[n] == p["target"],
                v[n] == 0.0,
            ]
        problem: cp.Problem = cvx.Problem(cvx.Minimize(objective), constraints)
        if not problem.is_dpp():  # pragma: no cover - a construction error
            raise RuntimeError("fuel-optimal SOCP is not DPP")
        self._problem = problem  # kept to check against: a solve does not use it
        self._variables = (r, v, z, u, s)
        self._data = _ConicData(cvx, problem, p)
        self._shapes = {name: param.shape for name, param in p.items()}
        self._nonneg = frozenset(name for name, param in p.items() if param.is_nonneg())
        self._vars = tuple(
            (self._data.var_offset[var.id], var.size, var.shape) for var in (r, v, z, u, s)
        )
        clarabel = importlib.import_module("clarabel")
        self._solver = clarabel.DefaultSolver
        zero, nonneg, soc = self._data.dims
        self._cones = (
            ([clarabel.ZeroConeT(zero)] if zero else [])
            + ([clarabel.NonnegativeConeT(nonneg)] if nonneg else [])
            + [clarabel.SecondOrderConeT(d) for d in soc]
        )
        self._settings = clarabel.DefaultSettings()  # cvxpy's: the defaults, quiet
        self._settings.verbose = False

    def solve(self, problem: GuidanceProblem, inputs: PlanInputs) -> PlanSolution:
        """Solve for ``inputs``; never raises on bad numbers or solver failure (see ``status``)."""
        n = self.nodes
        try:
            pv = self._parameter_vector(problem, inputs)
        except ValueError as err:  # wrong shape, NaN, or a negative value for a nonneg Parameter
            return _unsolved(f"invalid_input: {err}", n, 0.0)
        data = self._data
        try:
            q, b = data.update(pv)
            result = self._solver(data.P, q, data.A, b, self._cones, self._settings).solve()
        except (ValueError, ArithmeticError) as err:
            return _unsolved(f"solver_error: {type(err).__name__}", n, 0.0)
        status = _CLARABEL_STATUS.get(str(result.status), "solver_error")
        if status == "solver_error":
            return _unsolved("solver_error: SolverError", n, 0.0)
        solve_s = float(result.solve_time) if result.solve_time else 0.0
        if status not in SOLVED or result.x is None:
            return _unsolved(status, n, solve_s)
        x = np.asarray(result.x, dtype=float)
        r, v, z, u, s = (
            np.reshape(x[offset : offset + size], shape, order="F")
            for offset, size, shape in self._vars
        )
        L, T, Z = LENGTH_SCALE_M, TIME_SCALE_S, LOG_MASS_SCALE
        return PlanSolution(
            status, r * L, v * (L / T), z * Z, u * (L / T**2), s * (L / T**2), solve_s
        )

    def _parameter_vector(self, problem: GuidanceProblem, inputs: PlanInputs) -> Array:
        """``inputs`` in the scaled units the problem is built in, as the parameter vector.

        Checked as cvxpy checks a Parameter's value, with its messages (the shape; not NaN;
        nonneg to within :data:`NONNEG_TOLERANCE`), then every value for finiteness.
        """
        n = self.nodes
        values: dict[str, Array] = {}
        sums: list[float] = []  # finite unless a value is not (or the sum overflows)

        def put(name: str, value: Any) -> None:
            arr = np.asarray(value, dtype=float)
            if arr.shape != self._shapes[name]:
                raise ValueError(f"Invalid dimensions {arr.shape} for Parameter value.")
            total = float(arr.sum())
            if name in self._nonneg:
                if not arr.min() >= -NONNEG_TOLERANCE:  # NaN fails too
                    raise ValueError("Parameter value must be nonnegative.")
            elif math.isnan(total) and np.isnan(arr).any():
                raise ValueError("Parameter value must be real.")
            values[name] = arr
            sums.append(total)

        L, T, Z = LENGTH_SCALE_M, TIME_SCALE_S, LOG_MASS_SCALE
        V, A = L / T, L / T**2
        h = float(inputs.interval_s) / T
        external = (
            problem.gravity_vector_m_s2[None, :]
            + np.broadcast_to(np.asarray(inputs.accel_m_s2, dtype=float), (n, 2))
        ) / A
        put("r0", np.asarray(inputs.r0_m, dtype=float) / L)
        put("v0", np.asarray(inputs.v0_m_s, dtype=float) / V)
        put("h", h)
        put("h2", 0.5 * h * h)
        put("h_c", float(inputs.interval_s) * A / (problem.exhaust_velocity_m_s * Z))
        put("dv_ext", h * external)
        put("dr_ext", 0.5 * h * h * external)
        put("target", problem.target_m / L)
        put("tan", problem.tan_glide_slope)
        margin = np.broadcast_to(np.asarray(inputs.cone_margin_m, dtype=float), (n,))
        put("cone_offset", (problem.tan_glide_slope * problem.zf_m + margin) / L)
        box_a = np.asarray(inputs.box_a, dtype=float) * (Z / A)
        box_b = np.asarray(inputs.box_b, dtype=float) / A
        ax, az = box_a[0], box_a[1]
        put("ax", ax)
        put("az", az)
        bx, bz = box_b[0], box_b[1]
        put("bx", bx)
        put("bz", bz)
        put("z_min", np.asarray(inputs.z_min, dtype=float) / Z)
        fuel_per_unit_kg = Z * float(inputs.mass0_kg)
        put("w_r", inputs.miss_penalty_kg_per_m * L / fuel_per_unit_kg)
        put("w_v", inputs.miss_penalty_kg_per_m_s * V / fuel_per_unit_kg)
        put("w_q", inputs.headroom_penalty_kg_per_m_s * V * h / fuel_per_unit_kg)
        put(
            "q_max",
            np.broadcast_to(np.asarray(inputs.headroom_z_m_s2, dtype=float) / A, (n,)),
        )
        if not all(math.isfinite(total) for total in sums):
            for name in self._shapes:
                if not np.all(np.isfinite(values[name])):
                    raise ValueError(f"parameter {name} is not finite")
        pv = np.zeros(self._data.size)
        for slot in self._data.slots:
            pv[slot.start : slot.stop] = values[slot.name].ravel(order="F")
        pv[self._data.constant] = 1.0
        return pv


def _unsolved(status: str, n: int, solve_s: float) -> PlanSolution:
    return PlanSolution(
        status,
        np.full((n + 1, 2), np.nan),
        np.full((n + 1, 2), np.nan),
        np.full(n + 1, np.nan),
        np.full((n, 2), np.nan),
        np.full(n, np.nan),
        solve_s,
    )


_SHARED: dict[tuple[int, bool], FuelOptimalSocp] = {}
_SHARED_LOCK = threading.Lock()


def solve_shared(
    nodes: int, problem: GuidanceProblem, inputs: PlanInputs, *, soft: bool = False
) -> PlanSolution:
    """Solve on a process-wide compiled problem for (``nodes``, ``soft``), built once.

    A memo of compiled problems, not state: the answer depends only on the arguments (Clarabel
    is deterministic and is not warm-started). The lock makes concurrent sessions safe.
    """
    with _SHARED_LOCK:
        key = (nodes, soft)
        socp = _SHARED.get(key)
        if socp is None:
            socp = _SHARED[key] = FuelOptimalSocp(nodes, soft=soft)
        return socp.solve(problem, inputs)


def _limits(limits_n: Array, count: int) -> Array:
    """Thrust limits per axis and interval, (2, count), from (2,) or (2, count)."""
    limits = np.asarray(limits_n, dtype=float)
    return np.broadcast_to(limits[:, None] if limits.ndim == 1 else limits, (2, count))


def fixed_mass_box(limits_n: Array, mass_ref_kg: Array) -> tuple[Array, Array]:
    """|u_i,k| <= F_i,max / m_ref,k: the box at a given mass profile, independent of z.

    Not an inner approximation when the plan burns less than the profile, but it removes the
    incentive to inflate sigma (burning fuel that buys thrust acceleration) near infeasibility.
    """
    mass = np.asarray(mass_ref_kg, dtype=float)
    b = _limits(limits_n, len(mass)) / mass[None, :]
    return np.zeros_like(b), b


def tangent_box(limits_n: Array, mass0_kg: float, z_ref: Array) -> tuple[Array, Array]:
    """Inner (conservative) box: the tangent of F_i e^{-z}/m0 at ``z_ref`` (one per interval).

    ``limits_n`` is [F_x,max, F_z,max], or one such column per interval.
    """
    z_ref = np.asarray(z_ref, dtype=float)
    base = np.exp(-z_ref)[None, :] * _limits(limits_n, len(z_ref)) / mass0_kg
    return base, base * (1.0 + z_ref)[None, :]


def chord_box(
    limits_n: Array, mass0_kg: float, z_lo: Array, z_hi: Array, widen: float = 1.0
) -> tuple[Array, Array]:
    """Outer (relaxed) box on [z_lo, z_hi]: the chord of F_i e^{-z}/m0, scaled by ``widen``."""
    z_lo = np.asarray(z_lo, dtype=float)
    z_hi = np.asarray(z_hi, dtype=float)
    width = z_hi - z_lo
    flat = width < 1e-12
    slope = np.where(
        flat, -np.exp(-z_lo), (np.exp(-z_hi) - np.exp(-z_lo)) / np.where(flat, 1.0, width)
    )
    scale = _limits(limits_n, len(z_lo)) * (widen / mass0_kg)
    a = -slope[None, :] * scale
    b = np.exp(-z_lo)[None, :] * scale + a * z_lo[None, :]
    return a, b


@dataclass(frozen=True)
class FuelOptimalResult:
    """The fuel-optimal open-loop descent. ``thrust_n[k]`` is held over [t_s[k], t_s[k+1]).

    ``fuel_kg`` is m0 - m(tf) of the last iterate (an upper bound: every iterate meets the true
    box). ``lower_bound_kg`` is the optimum of the chord relaxation (a certified lower bound for
    the same discretisation, up to solver tolerance), when asked for. ``fuel_history_kg`` is the
    fuel after each linearisation; ``slack_max_m_s2`` = max(sigma - ||u||) checks losslessness.
    """

    status: str
    fuel_kg: float
    t_s: Array
    thrust_n: Array
    r_m: Array
    v_m_s: Array
    mass_kg: Array
    solve_s: float
    nodes: int
    iterations: int
    fuel_history_kg: tuple[float, ...]
    slack_max_m_s2: float
    lower_bound_kg: float | None = None
    lower_bound_status: str | None = None

    @property
    def solved(self) -> bool:
        return self.status in SOLVED


def thrust_from_plan(solution: PlanSolution, mass0_kg: float, interval_s: float, c: float) -> Array:
    """Held force per interval whose rocket-equation velocity change equals h u_k."""
    m = mass0_kg * np.exp(solution.z[:-1])
    factor = phi(solution.sigma_m_s2 * interval_s / c)
    return np.asarray(solution.u_m_s2 * (m * factor)[:, None], dtype=float)


def initial_log_mass_guess(nodes: int, fraction: float = INITIAL_FUEL_GUESS_FRACTION) -> Array:
    """ln(m/m0) for mass falling linearly by ``fraction`` of m0 over the horizon."""
    return np.asarray(np.log1p(-fraction * np.linspace(0.0, 1.0, nodes + 1)), dtype=float)


def solve_fuel_optimal(
    problem: GuidanceProblem,
    r0_m: Array,
    v0_m_s: Array,
    mass0_kg: float,
    *,
    nodes: int = DEFAULT_NODES,
    iterations: int = DEFAULT_ITERATIONS,
    horizon_s: float | None = None,
    lower_bound: bool = False,
    socp: FuelOptimalSocp | None = None,
) -> FuelOptimalResult:
    """Fuel-optimal descent from (r0, v0, m0) at t = tf - horizon to the target at tf.

    ``iterations`` linearisations of the box; the first about a linearly falling mass. Pass a
    prebuilt ``socp`` with the same node count to skip compilation.
    """
    if socp is None:
        socp = FuelOptimalSocp(nodes)
    elif socp.nodes != nodes or socp.soft:
        raise ValueError(f"need a hard-constrained socp with {nodes} nodes")
    horizon = problem.tf_s if horizon_s is None else float(horizon_s)
    h = horizon / nodes
    c = problem.exhaust_velocity_m_s
    z_floor = math.log(problem.dry_mass_kg / mass0_kg)
    z_min = np.full(nodes + 1, z_floor)
    zero_margin = np.zeros(nodes)
    r0 = np.asarray(r0_m, dtype=float)
    v0 = np.asarray(v0_m_s, dtype=float)
    z_ref = initial_log_mass_guess(nodes)
    history: list[float] = []
    total_s = 0.0
    best: PlanSolution | None = None
    status = "not_run"
    for _ in range(iterations):
        a, b = tangent_box(problem.thrust_max_n, mass0_kg, z_ref[:-1])
        sol = socp.solve(problem, PlanInputs(r0, v0, mass0_kg, h, a, b, z_min, zero_margin))
        total_s += sol.solve_s
        status = sol.status
        if not sol.solved:
            break
        best = sol
        history.append(float(mass0_kg * -np.expm1(sol.z[-1])))
        z_ref = sol.z
    t = np.linspace(0.0, horizon, nodes + 1) + (problem.tf_s - horizon)
    if best is None:
        return FuelOptimalResult(
            status,
            math.nan,
            t,
            np.full((nodes, 2), np.nan),
            np.full((nodes + 1, 2), np.nan),
            np.full((nodes + 1, 2), np.nan),
            np.full(nodes + 1, np.nan),
            total_s,
            nodes,
            0,
            (),
            math.nan,
        )
    thrust = np.clip(
        thrust_from_plan(best, mass0_kg, h, c), -problem.thrust_max_n, problem.thrust_max_n
    )
    slack = float(np.max(best.sigma_m_s2 - np.linalg.norm(best.u_m_s2, axis=1)))
    lb: float | None = None
    lb_status: str | None = None
    if lower_bound:
        lb, lb_status, lb_s = _lower_bound(problem, socp, r0, v0, mass0_kg, h, history[-1])
        total_s += lb_s
    return FuelOptimalResult(
        best.status,  # a later linearisation cannot fail in exact arithmetic: best is feasible
        history[-1],
        t,
        thrust,
        best.r_m,
        best.v_m_s,
        mass0_kg * np.exp(best.z),
        total_s,
        nodes,
        len(history),
        tuple(history),
        slack,
        lb,
        lb_status,
    )


def _lower_bound(
    problem: GuidanceProblem,
    socp: FuelOptimalSocp,
    r0: Array,
    v0: Array,
    mass0_kg: float,
    h: float,
    fuel_ub_kg: float,
) -> tuple[float | None, str, float]:
    """Optimum of a relaxation that contains every feasible descent using <= ``fuel_ub_kg``.

    On that set m_k >= max(m0 - fuel_ub, m0 - ||F_max|| t_k / c, m_dry) and m_k <= m0, and on
    [z_lo, z_hi] the chord lies above e^{-z}. The box on F_k = m_k u_k phi allows
    ||u|| up to F/(m_k phi), and phi >= 1 - x/2 with x = ||F_max|| h/(c m_min): the chord is
    widened by 1/(1 - x/2).
    """
    n = socp.nodes
    c = problem.exhaust_velocity_m_s
    f_norm = float(np.linalg.norm(problem.thrust_max_n))
    t = np.arange(n + 1) * h
    m_lo = np.maximum.reduce(
        [
            np.full(n + 1, mass0_kg - fuel_ub_kg * (1.0 + 1e-9)),
            mass0_kg - f_norm * t / c,
            np.full(n + 1, problem.dry_mass_kg),
        ]
    )
    z_lo = np.log(m_lo / mass0_kg)
    z_hi = np.zeros(n + 1)
    x_max = f_norm * h / (c * float(m_lo.min()))
    a, b = chord_box(
        problem.thrust_max_n, mass0_kg, z_lo[:-1], z_hi[:-1], widen=1.0 / (1.0 - 0.5 * x_max)
    )
    sol = socp.solve(problem, PlanInputs(r0, v0, mass0_kg, h, a, b, z_lo, np.zeros(n)))
    if not sol.solved:
        return None, sol.status, sol.solve_s
    return float(mass0_kg * -np.expm1(sol.z[-1])), sol.status, sol.solve_s
