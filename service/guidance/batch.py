"""Batches of vehicles for the laws' ``reset_many`` / ``step_many``: arrays with a leading dim N.

Every law steps N vehicles at once on numpy arrays of shape (N, ...): row i of each array is
vehicle i. A law's state is a frozen dataclass of such arrays (nested dataclasses of arrays
allowed, ``None`` for an absent part), so :func:`take`, :func:`put` and :func:`concat` select,
update and join vehicles of any batch by indexing each field, with no knowledge of the law.

``reset`` and ``step`` on one vehicle are :func:`reset_one` and :func:`step_one`: batches of
one through the law's ``*_many`` methods, row 0 of the result.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

import numpy as np

from service.guidance.problem import Array, GuidanceProblem, Mask, Observation, StepInfo

B = TypeVar("B")
Index = Any
"""What numpy accepts as an index along the leading axis: an int array, a bool mask, a slice."""


@dataclass(frozen=True)
class ProblemBatch:
    """:class:`GuidanceProblem` of N vehicles, each field a float64 array of shape (N,).

    The derived arrays (``thrust_max_n``, ``tan_glide_slope``, ...) are computed once per
    batch, on first use."""

    fx_max_n: Array
    fz_max_n: Array
    exhaust_velocity_m_s: Array
    dry_mass_kg: Array
    gravity_m_s2: Array
    tf_s: Array
    zf_m: Array
    glide_slope_rad: Array
    target_x_m: Array

    @staticmethod
    def of(problems: Sequence[GuidanceProblem]) -> ProblemBatch:
        if len(problems) == 1:
            return _one_problem(problems[0])
        rows = [[getattr(p, name) for name in _PROBLEM_FIELDS] for p in problems]
        table = np.array(rows, dtype=np.float64).reshape(len(problems), len(_PROBLEM_FIELDS))
        return ProblemBatch(*(table[:, j].copy() for j in range(len(_PROBLEM_FIELDS))))

    def __len__(self) -> int:
        return len(self.tf_s)

    def row(self, i: int) -> GuidanceProblem:
        return GuidanceProblem(*(float(getattr(self, name)[i]) for name in _PROBLEM_FIELDS))

    @functools.cached_property
    def _derived(self) -> dict[Any, Any]:
        return {}

    def derived(self, key: Any, make: Callable[[ProblemBatch], Any]) -> Any:
        """``make(self)``, computed on the first call with ``key`` and kept with the batch: the
        constants a law derives from the problems (a key names the law and its parameters)."""
        memo = self._derived
        value = memo.get(key)
        if value is None:
            value = memo[key] = make(self)
        return value

    @functools.cached_property
    def thrust_max_n(self) -> Array:
        """(N, 2): [F_x,max, F_z,max] per vehicle."""
        return np.ascontiguousarray(self.thrust_max_xz.T)

    @functools.cached_property
    def target_m(self) -> Array:
        """(N, 2): r* = [target_x, zf] (Sec. 2.1)."""
        return np.ascontiguousarray(self.target_xz.T)

    @functools.cached_property
    def gravity_vector_m_s2(self) -> Array:
        """(N, 2): [0, -g]."""
        return np.ascontiguousarray(self.gravity_xz.T)

    @functools.cached_property
    def tan_glide_slope(self) -> Array:
        return np.tan(self.glide_slope_rad)  # libm's tan, as math.tan

    @functools.cached_property
    def gravity_up_m_s2(self) -> Array:
        """(N, 2): [0, g]."""
        return np.stack([np.zeros_like(self.gravity_m_s2), self.gravity_m_s2], axis=-1)

    # axis first, [x, z] x N: element-wise loops over these run along the vehicles

    @functools.cached_property
    def thrust_max_xz(self) -> Array:
        """(2, N): [F_x,max, F_z,max]."""
        return np.array([self.fx_max_n, self.fz_max_n])

    @functools.cached_property
    def thrust_max_sq_xz(self) -> Array:
        """(2, N): F_i,max ** 2 (libm's pow, as a float's ``**``)."""
        return np.float_power(self.thrust_max_xz, 2.0)

    @functools.cached_property
    def target_xz(self) -> Array:
        """(2, N): r* = [target_x, zf]."""
        return np.array([self.target_x_m, self.zf_m])

    @functools.cached_property
    def gravity_xz(self) -> Array:
        """(2, N): [0, -g]."""
        return np.array([np.zeros_like(self.gravity_m_s2), -self.gravity_m_s2])


_PROBLEM_FIELDS = tuple(f.name for f in dataclasses.fields(GuidanceProblem))


@functools.lru_cache(maxsize=1024)
def _one_problem(problem: GuidanceProblem) -> ProblemBatch:
    """A batch of one problem (read-only arrays); cached, so a vehicle stepped alone reuses its
    derived arrays."""
    columns = [np.array([getattr(problem, name)], dtype=np.float64) for name in _PROBLEM_FIELDS]
    for column in columns:
        column.flags.writeable = False
    return ProblemBatch(*columns)


@dataclass(frozen=True)
class ObservationBatch:
    """:class:`Observation` of N vehicles: t_s (N,), r_m (N, 2), v_m_s (N, 2), mass_kg (N,)."""

    t_s: Array
    r_m: Array
    v_m_s: Array
    mass_kg: Array

    @staticmethod
    def of(observations: Sequence[Observation]) -> ObservationBatch:
        n = len(observations)
        if n == 1:
            o = observations[0]  # views of its arrays, as the laws held the observation
            return ObservationBatch(
                np.array([o.t_s], dtype=np.float64),
                np.asarray(o.r_m, dtype=np.float64).reshape(1, 2),
                np.asarray(o.v_m_s, dtype=np.float64).reshape(1, 2),
                np.array([o.mass_kg], dtype=np.float64),
            )
        return ObservationBatch(
            np.array([o.t_s for o in observations], dtype=np.float64),
            np.array([o.r_m for o in observations], dtype=np.float64).reshape(n, 2),
            np.array([o.v_m_s for o in observations], dtype=np.float64).reshape(n, 2),
            np.array([o.mass_kg for o in observations], dtype=np.float64),
        )

    def __len__(self) -> int:
        return len(self.t_s)

    def row(self, i: int) -> Observation:
        return Observation(
            float(self.t_s[i]), self.r_m[i].copy(), self.v_m_s[i].copy(), float(self.mass_kg[i])
        )


@dataclass(frozen=True)
class StepInfoBatch:
    """:class:`StepInfo` of N vehicles: weights (N, k), residual (N,) with NaN where the law
    computed none this step, disturbance_estimate_m_s2 (N, 2), and ``extra`` arrays of leading
    dim N (an object array holding None at row i leaves that key out of row i)."""

    weights: Array | None = None
    residual: Array | None = None
    disturbance_estimate_m_s2: Array | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def row(self, i: int) -> StepInfo:
        residual = None
        if self.residual is not None:
            value = float(self.residual[i])
            residual = None if value != value else value
        extra = {}
        for key, values in self.extra.items():
            item = values[i]
            if item is not None:
                extra[key] = item.item() if isinstance(item, np.generic) else item
        return StepInfo(
            None if self.weights is None else self.weights[i].copy(),
            residual,
            None
            if self.disturbance_estimate_m_s2 is None
            else self.disturbance_estimate_m_s2[i].copy(),
            extra,
        )


@functools.lru_cache(maxsize=64)
def all_true(n: int) -> Mask:
    """(n,) True, read-only (a mask a law's state holds, e.g. ``has_previous`` after a step)."""
    out = np.ones(n, dtype=bool)
    out.flags.writeable = False
    return out


# --- generic selection over batches ---------------------------------------------------------

_FIELDS: dict[type, tuple[str, ...]] = {}


def _names(cls: type) -> tuple[str, ...]:
    names = _FIELDS.get(cls)
    if names is None:
        names = _FIELDS[cls] = tuple(f.name for f in dataclasses.fields(cls))
    return names


def _map(value: Any, fn: Callable[[np.ndarray], np.ndarray]) -> Any:
    """``fn`` applied to every array of ``value`` (a batch dataclass, a dict, an array, None)."""
    if value is None:
        return None
    if isinstance(value, np.ndarray):
        return fn(value)
    if isinstance(value, dict):
        return {key: _map(item, fn) for key, item in value.items()}
    if not dataclasses.is_dataclass(value):
        return value  # a scalar shared by every vehicle
    cls: Any = type(value)
    return cls(**{name: _map(getattr(value, name), fn) for name in _names(cls)})


def take(batch: B, idx: Index) -> B:
    """The vehicles ``idx`` of ``batch`` (any batch dataclass), as a new batch."""
    out: B = _map(batch, lambda a: a[idx])
    return out


def _put(batch: Any, idx: Index, sub: Any) -> Any:
    if batch is None:
        return None
    if isinstance(batch, np.ndarray):
        out = batch.copy()
        out[idx] = sub
        return out
    if isinstance(batch, dict):
        return {key: _put(item, idx, sub[key]) for key, item in batch.items()}
    if not dataclasses.is_dataclass(batch):
        return batch
    cls: Any = type(batch)
    return cls(**{n: _put(getattr(batch, n), idx, getattr(sub, n)) for n in _names(cls)})


def put(batch: B, idx: Index, sub: B) -> B:
    """A new batch: ``batch`` with the vehicles ``idx`` replaced by those of ``sub``."""
    out: B = _put(batch, idx, sub)
    return out


def _concat(batches: Sequence[Any]) -> Any:
    first = batches[0]
    if first is None:
        return None
    if isinstance(first, np.ndarray):
        return np.concatenate(batches)
    if isinstance(first, dict):
        return {key: _concat([b[key] for b in batches]) for key in first}
    if not dataclasses.is_dataclass(first):
        return first
    cls: Any = type(first)
    return cls(**{n: _concat([getattr(b, n) for b in batches]) for n in _names(cls)})


def concat(batches: Sequence[B]) -> B:
    """The vehicles of all ``batches``, in order, as one batch."""
    out: B = _concat(batches)
    return out


# --- one vehicle through the batch methods ----------------------------------------------------


class BatchLaw(Protocol):
    def reset_many(self, problems: ProblemBatch, observations: ObservationBatch) -> Any: ...

    def step_many(
        self, state: Any, observations: ObservationBatch, problems: ProblemBatch
    ) -> tuple[Any, Array, StepInfoBatch]: ...


def reset_one(law: BatchLaw, problem: GuidanceProblem, observation: Observation) -> Any:
    """``law.reset_many`` on a batch of one: the state of a batch of one vehicle."""
    return law.reset_many(ProblemBatch.of([problem]), ObservationBatch.of([observation]))


def step_one(
    law: BatchLaw, state: Any, observation: Observation, problem: GuidanceProblem
) -> tuple[Any, Array, StepInfo]:
    """``law.step_many`` on a batch of one: (state of a batch of one, force (2,), StepInfo)."""
    state, force, info = law.step_many(
        state, ObservationBatch.of([observation]), ProblemBatch.of([problem])
    )
    return state, force[0], info.row(0)
