"""The vehicles that fly one law, stepped together.

A group holds its law's state for every member as one batch (leading dimension: the member's
slot). Each service tick steps the members that have a fresh state with one ``step_many``
over just those rows. A vehicle is reset on its first state after an announcement. A row whose
law raises or returns a force that is not two finite numbers is a ``law_error`` for that
vehicle alone: its state stays as it was, and the other rows of the tick are unaffected.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from service.guidance import GuidanceLaw
from service.guidance.batch import ObservationBatch, ProblemBatch, concat, put, take
from service.guidance.problem import Array, GuidanceProblem


@dataclass(frozen=True)
class GroupStep:
    """What one tick's step gave, row for row with the names it was asked for."""

    force_n: Array  # (n, 2); rows where ``ok`` is false are unspecified
    ok: np.ndarray  # (n,) bool: False where the law failed that vehicle
    residual: Array  # (n,) the law's residual, NaN where it reports none
    degraded: np.ndarray  # (n,) bool: the law flies a degraded mode (its ``no_gate``)


_NONE = np.zeros(1, dtype=bool)
_NONE.flags.writeable = False


class LawGroup:
    """One law and its members' states. Not thread-safe: the service loop owns it."""

    def __init__(self, law: GuidanceLaw) -> None:
        self.law = law
        self._slot: dict[str, int] = {}
        self._pending: dict[str, GuidanceProblem] = {}  # announced, not yet reset
        self._problems: ProblemBatch | None = None
        self._states: Any = None
        self._order: list[int] = []  # every slot, in order

    def __len__(self) -> int:
        return len(self._slot)

    def admit(self, name: str, problem: GuidanceProblem) -> None:
        """(Re)start ``name`` on ``problem``: its law is reset on its next state."""
        self._pending[name] = problem

    def step(self, names: Sequence[str], observations: ObservationBatch) -> GroupStep:
        """One law step for each of ``names`` (distinct members, each admitted) at its row of
        ``observations``."""
        pending = self._pending
        if not pending or not any(name in pending for name in names):  # the usual tick
            slot = self._slot
            return GroupStep(*self._step_rows([slot[name] for name in names], observations))
        n = len(names)
        ok = np.ones(n, dtype=bool)
        fresh = [i for i, name in enumerate(names) if name in pending]
        ok[fresh] = self._reset([names[i] for i in fresh], take(observations, fresh))
        force = np.zeros((n, 2))
        residual = np.full(n, np.nan)
        degraded = np.zeros(n, dtype=bool)
        rows = np.flatnonzero(ok)
        if rows.size:
            slots = [self._slot[names[i]] for i in rows.tolist()]
            obs = observations if rows.size == n else take(observations, rows)
            stepped = self._step_rows(slots, obs)
            force[rows] = stepped[0]
            ok[rows] = stepped[1]  # a row that failed keeps ok False
            residual[rows] = stepped[2]
            degraded[rows] = stepped[3]
        return GroupStep(force, ok, residual, degraded)

    # -- internals ------------------------------------------------------------------------------

    def _reset(self, names: list[str], observations: ObservationBatch) -> np.ndarray:
        """Reset ``names``' law states; which of them succeeded."""
        problems = ProblemBatch.of([self._pending[name] for name in names])
        try:
            states = self.law.reset_many(problems, observations)
            done = np.ones(len(names), dtype=bool)
        except Exception:  # one bad row must not fail the others: reset them one by one
            if len(names) == 1:
                return np.zeros(1, dtype=bool)
            return self._reset_one_by_one(names, problems, observations)
        self._store(names, problems, states, done)
        return done

    def _reset_one_by_one(
        self, names: list[str], problems: ProblemBatch, observations: ObservationBatch
    ) -> np.ndarray:
        done = np.zeros(len(names), dtype=bool)
        for i, name in enumerate(names):
            try:
                state = self.law.reset_many(take(problems, [i]), take(observations, [i]))
            except Exception:
                continue
            self._store([name], take(problems, [i]), state, np.ones(1, dtype=bool))
            done[i] = True
        return done

    def _store(
        self, names: list[str], problems: ProblemBatch, states: Any, done: np.ndarray
    ) -> None:
        """Put freshly reset rows into their slots: existing members in place, new ones
        appended."""
        old = [i for i, name in enumerate(names) if name in self._slot]
        new = [i for i, name in enumerate(names) if name not in self._slot]
        if old:
            slots = [self._slot[names[i]] for i in old]
            self._problems = put(self._problems, slots, take(problems, old))
            self._states = put(self._states, slots, take(states, old))
        if new:
            base = len(self._slot)
            for k, i in enumerate(new):
                self._slot[names[i]] = base + k
                self._order.append(base + k)
            added_p, added_s = take(problems, new), take(states, new)
            if self._problems is None:
                self._problems, self._states = added_p, added_s
            else:
                self._problems = concat([self._problems, added_p])
                self._states = concat([self._states, added_s])
        for i in np.flatnonzero(done).tolist():
            del self._pending[names[i]]

    def _step_rows(
        self, slots: list[int], observations: ObservationBatch
    ) -> tuple[Array, np.ndarray, Array, np.ndarray]:
        """(force, ok, residual, degraded) for the members in ``slots``; their states are advanced
        where ok. A tick that steps every member steps the group's batch as it is, in slot
        order, without selecting rows out of it and back."""
        assert self._problems is not None  # every member in ``slots`` has been reset
        n = len(slots)
        members = self._order
        in_order = slots == members
        whole = in_order or (n == len(members) and sorted(slots) == members)
        index = np.array(slots)
        order = np.argsort(index, kind="stable") if whole and not in_order else None
        if whole:
            states, problems = self._states, self._problems
            obs = observations if order is None else take(observations, order)
            stepped = index if order is None else index[order]
        else:
            states, problems = take(self._states, index), take(self._problems, index)
            obs, stepped = observations, index
        try:
            new_states, force, info = self.law.step_many(states, obs, problems)
            force = np.asarray(force, dtype=float)
            if force.shape != (n, 2):
                raise ValueError(f"law returned forces of shape {force.shape}")
        except Exception:  # find the rows that fail, and step the others
            if n == 1:
                return np.zeros((1, 2)), np.zeros(1, dtype=bool), np.full(1, np.nan), _NONE
            return self._step_one_by_one(slots, observations)
        residual = (
            np.full(n, np.nan)
            if info.residual is None
            else np.asarray(info.residual, dtype=float).reshape(n)
        )
        flag = info.extra.get("no_gate")
        degraded = np.zeros(n, dtype=bool) if flag is None else np.asarray(flag, dtype=bool)
        ok = np.asarray(np.isfinite(force).all(axis=1))
        if ok.all():
            self._states = new_states if whole else put(self._states, index, new_states)
        else:
            keep = np.flatnonzero(ok)
            if keep.size:
                self._states = put(self._states, stepped[keep], take(new_states, keep))
        if order is not None:  # back to the order of ``slots``
            back = np.empty(n, dtype=int)
            back[order] = np.arange(n)
            return force[back], ok[back], residual[back], degraded[back]
        return force, ok, residual, degraded

    def _step_one_by_one(
        self, slots: list[int], observations: ObservationBatch
    ) -> tuple[Array, np.ndarray, Array, np.ndarray]:
        n = len(slots)
        force, ok = np.zeros((n, 2)), np.zeros(n, dtype=bool)
        residual, degraded = np.full(n, np.nan), np.zeros(n, dtype=bool)
        for i in range(n):
            one = self._step_rows(slots[i : i + 1], take(observations, [i]))
            force[i], ok[i], residual[i], degraded[i] = one[0][0], one[1][0], one[2][0], one[3][0]
        return force, ok, residual, degraded
