"""Every law's ``step_many`` reproduces the recorded descents exactly, alone and in any batch.

``data/golden_descents.npz`` (:mod:`tests.guidance.golden`) holds closed-loop descents flown
with the laws as they were before they were vectorised (one scalar ``step`` per vehicle): every
observation and everything each step returned. They are replayed here observation by
observation through ``step_many``, for each vehicle alone (N = 1), through the one-vehicle
``step``, and in batches: all of a law's descents stacked, and shuffled batches with duplicates
whose vehicles start at different ticks, so one batch holds vehicles in different phases (before
and after the braking-gate switch, with the cone filter projecting or not, some finished). Each
tick steps only the vehicles that have an observation (``take`` / ``put`` on the state batch).
Equality is exact (``np.array_equal``, NaN where the law gave no residual): behind the cone
filter d_hat feeds each command back into the next, so a last-bit difference would not stay
small.

The recording depends on this machine's BLAS kernels (numpy's dot products call them), as the
laws themselves do.
"""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from service.guidance import make_law
from service.guidance.batch import (
    ObservationBatch,
    ProblemBatch,
    StepInfoBatch,
    concat,
    put,
    take,
)
from tests.guidance.golden import DESCENTS, VARIANTS, Descent, law_of, load

DATA = load()
LABELS = sorted(DATA)
HAS_CVXPY = importlib.util.find_spec("cvxpy") is not None


def _laws() -> list[str]:
    """Every recorded law: the registered ones with their defaults and the variants."""
    return [n for n in LABELS if n != "convex" or HAS_CVXPY]


Row = tuple[int, int]
"""(descent index, tick of its first observation)."""


def _replay(name: str, rows: list[Row]) -> list[list[tuple[np.ndarray, StepInfoBatch]]]:
    """Fly the recorded observations of ``rows`` through one batch; per row, per step: the
    command and the row's StepInfoBatch (N = 1)."""
    descents = DATA[name]
    law = law_of(name)
    firsts = [descents[d].observations[0] for d, _ in rows]
    problems = ProblemBatch.of([descents[d].problem for d, _ in rows])
    state = law.reset_many(problems, ObservationBatch.of(firsts))
    out: list[list[tuple[np.ndarray, StepInfoBatch]]] = [[] for _ in rows]
    end = max(start + len(descents[d].observations) for d, start in rows)
    for tick in range(end):
        active = [
            i
            for i, (d, start) in enumerate(rows)
            if start <= tick < start + len(descents[d].observations)
        ]
        if not active:
            continue
        idx = np.array(active)
        obs = ObservationBatch.of(
            [descents[rows[i][0]].observations[tick - rows[i][1]] for i in active]
        )
        sub = take(state, idx)
        new, force, info = law.step_many(sub, obs, take(problems, idx))
        assert force.shape == (len(active), 2)
        assert force.dtype == np.float64
        state = put(state, idx, new)
        for j, i in enumerate(active):
            out[i].append((force[j], take(info, np.array([j]))))
    return out


def _assert_matches(descent: Descent, steps: list[tuple[np.ndarray, StepInfoBatch]]) -> None:
    assert len(steps) == len(descent.observations)
    force = np.array([f for f, _ in steps])
    assert np.array_equal(force, descent.force_n)
    infos = [i for _, i in steps]
    if descent.weights is None:
        assert all(i.weights is None for i in infos)
    else:
        assert np.array_equal(np.concatenate([i.weights for i in infos]), descent.weights)
    residual = np.concatenate(
        [np.full(1, np.nan) if i.residual is None else i.residual for i in infos]
    )
    assert np.array_equal(residual, descent.residual, equal_nan=True)
    d_hat = [i.disturbance_estimate_m_s2 for i in infos]
    if descent.disturbance_m_s2 is None:
        assert all(d is None for d in d_hat)
    else:
        assert np.array_equal(np.concatenate(d_hat), descent.disturbance_m_s2)
    for key, recorded in descent.extra.items():
        got = np.concatenate([i.extra[key] for i in infos])
        floats = recorded.dtype.kind == "f"
        assert np.array_equal(got.astype(recorded.dtype), recorded, equal_nan=floats), key


@pytest.mark.parametrize("name", _laws())
def test_each_descent_alone_is_the_recorded_one(name: str) -> None:
    for j, descent in enumerate(DATA[name]):
        _assert_matches(descent, _replay(name, [(j, 0)])[0])


@pytest.mark.parametrize("name", _laws())
def test_the_one_vehicle_step_is_the_recorded_one(name: str) -> None:
    """``step`` (a batch of one) returns the scalar StepInfo the laws always returned."""
    law = law_of(name)
    for descent in DATA[name]:
        state = law.reset(descent.problem, descent.observations[0])
        for k, obs in enumerate(descent.observations):
            state, force, info = law.step(state, obs, descent.problem)
            assert force.shape == (2,)
            assert np.array_equal(force, descent.force_n[k])
            if descent.weights is None:
                assert info.weights is None
            else:
                assert np.array_equal(info.weights, descent.weights[k])
            recorded = float(descent.residual[k])
            assert info.residual == (None if np.isnan(recorded) else recorded)
            if descent.disturbance_m_s2 is None:
                assert info.disturbance_estimate_m_s2 is None
            else:
                assert np.array_equal(info.disturbance_estimate_m_s2, descent.disturbance_m_s2[k])
            expected = {key: values[k].item() for key, values in descent.extra.items()}
            got = {key: info.extra[key] for key in expected}
            assert got == expected
            assert all(type(got[key]) is type(expected[key]) for key in expected)


@pytest.mark.parametrize("name", _laws())
def test_all_descents_in_one_batch(name: str) -> None:
    rows = [(j, 0) for j in range(len(DATA[name]))]
    for (j, _), steps in zip(rows, _replay(name, rows), strict=True):
        _assert_matches(DATA[name][j], steps)


@pytest.mark.parametrize("name", [n for n in _laws() if n != "convex"])
@pytest.mark.parametrize("seed", [0, 1])
def test_shuffled_batches_with_duplicates_and_offsets(name: str, seed: int) -> None:
    """Twelve vehicles: the law's descents in random order, some twice, each starting at its
    own tick, so the batch mixes phases and its size changes from tick to tick."""
    rng = np.random.default_rng(seed)
    n = len(DATA[name])
    picks = list(rng.permutation(n)) + list(rng.integers(0, n, size=12 - n))
    rows = [(int(d), int(rng.integers(0, 300))) for d in rng.permutation(picks)]
    for (j, _), steps in zip(rows, _replay(name, rows), strict=True):
        _assert_matches(DATA[name][j], steps)


def test_the_recording_covers_every_phase() -> None:
    """The recorded descents exercise what the batches must keep apart: the braking-gate
    switch, learning, the filter projecting (case 1 IC 19 rides the cone) and infeasible, a
    descent ending early, another vehicle, the laws' other parameters."""
    assert DESCENTS[0] == ("default", 1, 19)
    cone = DATA["critic-cone"][0].extra["filter_active"]
    assert cone.sum() > 10
    residual = DATA["critic"][0].residual
    assert 50 < np.flatnonzero(~np.isnan(residual))[0] < len(residual) - 50
    assert len(DATA["paper-critic"][0].observations) < len(DATA["critic"][0].observations)
    assert {d.problem for d in DATA["critic"]} != {DATA["critic"][0].problem}
    assert set(VARIANTS) <= set(DATA)


def test_take_put_concat_on_nested_batches() -> None:
    """take / put / concat select and replace rows of every field, nested batches included,
    and leave the batch they read unchanged."""
    law = make_law("critic-cone")
    descents = DATA["critic-cone"]
    problems = ProblemBatch.of([d.problem for d in descents])
    obs = ObservationBatch.of([d.observations[0] for d in descents])
    state = law.reset_many(problems, obs)
    state, _, _ = law.step_many(state, obs, problems)
    later = ObservationBatch.of([d.observations[1] for d in descents])
    stepped, _, _ = law.step_many(state, later, problems)
    idx = np.array([2, 0])
    mixed = put(state, idx, take(stepped, idx))
    assert np.array_equal(mixed.inner.adaptive.eta1[idx], stepped.inner.adaptive.eta1[idx])
    assert np.array_equal(
        mixed.inner.previous.t_s, [later.t_s[0], obs.t_s[1], later.t_s[2], obs.t_s[3]]
    )
    assert np.array_equal(state.inner.previous.t_s, obs.t_s)  # unchanged
    joined = concat([take(stepped, np.array([3])), take(stepped, np.array([0, 1]))])
    assert np.array_equal(joined.last_force_n, stepped.last_force_n[[3, 0, 1]])
    assert len(take(problems, np.array([1, 1, 2]))) == 3
    assert take(problems, np.array([1])).row(0) == descents[1].problem
    assert later.row(2).t_s == descents[2].observations[1].t_s


@pytest.mark.parametrize("name", [n for n in _laws() if n != "convex"])
def test_a_vehicle_with_absurd_states_leaves_the_others_alone(name: str) -> None:
    """One more vehicle in the batch sees NaN, infinite and absurd states (the service's
    input checks would reject them; the law must still not let them reach other rows)."""
    descents = DATA[name]
    law = law_of(name)
    rng = np.random.default_rng(3)
    problems = ProblemBatch.of([d.problem for d in descents] + [descents[0].problem])
    steps = min(len(d.observations) for d in descents)
    firsts = [d.observations[0] for d in descents]
    state = law.reset_many(problems, ObservationBatch.of([*firsts, firsts[0]]))
    forces = []
    for k in range(steps):
        rogue = descents[0].observations[k]
        bad = rng.choice([np.nan, np.inf, -np.inf, 1e300, -1e300, 0.0])
        r, v = rogue.r_m.copy(), rogue.v_m_s.copy()
        (r if k % 2 else v)[k % 2] = bad
        mass = rogue.mass_kg if k % 3 else float(bad)
        obs = ObservationBatch.of(
            [d.observations[k] for d in descents]
            + [type(rogue)(rogue.t_s if k % 5 else float(bad), r, v, mass)]
        )
        with np.errstate(all="ignore"):
            state, force, _ = law.step_many(state, obs, problems)
        forces.append(force[:-1])
    got = np.array(forces)
    for j, d in enumerate(descents):
        assert np.array_equal(got[:, j], d.force_n[:steps])
