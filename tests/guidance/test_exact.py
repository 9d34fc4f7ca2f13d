"""What the vectorised laws' bit identity rests on: the array forms of ``service.guidance.exact``
and the numpy functions the laws call give, element by element, what the scalar operations give,
whatever the array's length, a row's position in it, or its stride."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.guidance.exact import clip_symmetric, dot, matvec, max_, min_, pow_, sign

RNG = np.random.default_rng(7)
N = 4000

SPECIAL = [0.0, -0.0, 1.0, -1.0, math.inf, -math.inf, math.nan, 1e-310, -1e-310, 1e308]


def _values(scale: float = 6.0) -> np.ndarray:
    x = RNG.normal(size=N) * 10.0 ** RNG.uniform(-scale, scale, size=N)
    x[: len(SPECIAL)] = SPECIAL
    return x


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal bit for bit (NaN to NaN, and the sign of a zero)."""
    return bool(np.array_equal(np.signbit(a), np.signbit(b)) and np.array_equal(a, b, True))


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_power_is_python_float_power() -> None:
    x = np.abs(_values())
    x = x[~(x > 1e70)]  # Python raises OverflowError where the array form gives inf
    for k in (2, 3, 4):
        assert _same(pow_(x, k), np.array([v**k for v in x.tolist()]))
    t = RNG.uniform(0.05, 60.0, size=20000)
    assert not np.array_equal(t**2, pow_(t, 2))  # why numpy's own squaring is not used


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_python_max_min_clip_and_sign() -> None:
    x = _values()
    for c in (0.0, -0.0, 1e-3, -0.25):
        assert _same(max_(x, c), np.array([max(v, c) for v in x.tolist()]))
        assert _same(min_(x, c), np.array([min(v, c) for v in x.tolist()]))
    for limit in (2.0, 1.0):
        expected = [-limit if v < -limit else (limit if v > limit else v) for v in x.tolist()]
        assert _same(clip_symmetric(x, limit), np.array(expected))
    expected = [1.0 if v > 0 else (-1.0 if v < 0 else v * 0.0) for v in x.tolist()]
    assert _same(sign(x), np.array(expected))


def test_dot_and_matvec_are_numpys_per_row() -> None:
    for n in (2, 4, 8):
        a = RNG.normal(size=(N // 4, n)) * 10.0 ** RNG.uniform(-6, 6, size=(N // 4, n))
        b = RNG.normal(size=(N // 4, n)) * 10.0 ** RNG.uniform(-6, 6, size=(N // 4, n))
        assert _same(dot(a, b), np.array([np.dot(x, y) for x, y in zip(a, b, strict=True)]))
        assert _same(dot(a.T.copy().T, b), dot(a, b))  # a strided copy gives the same
    m = RNG.normal(size=(500, 4, 4))
    m[:, 0, 1] = 0.0
    x = RNG.normal(size=(500, 4))
    assert _same(matvec(m, x), np.array([mi @ xi for mi, xi in zip(m, x, strict=True)]))
    mt = np.swapaxes(m, -1, -2)
    assert _same(matvec(mt, x), np.array([mi.T @ xi for mi, xi in zip(m, x, strict=True)]))
    rows = np.swapaxes(RNG.normal(size=(500, 8, 4))[:, :, 2:], -1, -2)
    w = RNG.normal(size=(500, 8))
    assert _same(matvec(rows, w), np.array([r @ wi for r, wi in zip(rows, w, strict=True)]))


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize(
    "fn",
    [np.tanh, np.arctanh, np.log1p, np.sinh, np.exp, np.log, np.sqrt, np.sin, np.cos, np.tan],
)
def test_transcendentals_do_not_depend_on_length_position_or_stride(fn: np.ufunc) -> None:
    x = _values(2.0)
    if fn is np.arctanh:
        x = np.tanh(x)
    whole = fn(x)
    assert _same(np.concatenate([fn(x[i : i + 2]) for i in range(0, N, 2)]), whole)
    assert _same(np.array([fn(np.float64(v)) for v in x]), whole)
    assert _same(fn(x[1:]), whole[1:])
    assert _same(fn(np.stack([x, x], axis=-1)[:, 1]), whole)
    assert _same(fn(np.stack([x, x])), np.stack([whole, whole]))


def test_eigh_of_a_stack_is_eigh_of_each_matrix() -> None:
    v = RNG.normal(size=(300, 4, 3)) * 10.0 ** RNG.uniform(-8, 8, size=(300, 1, 1))
    psd = v @ np.swapaxes(v, -1, -2)  # rank 3 of 4, extreme scales
    psd[:10] = 0.0
    lam, vec = np.linalg.eigh(psd)
    for i in range(len(psd)):
        one_lam, one_vec = np.linalg.eigh(psd[i].copy())
        assert _same(lam[i], one_lam)
        assert _same(vec[i], one_vec)


@settings(max_examples=200, deadline=None)
@given(values=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=9))
def test_row_sums_of_two_are_the_scalar_sum(values: list[float]) -> None:
    """np.sum over the last axis of (N, 2) is the sum of each pair, as on one (2,) array."""
    pairs = np.array(values + values[:1])[: 2 * (len(values) // 2 or 1)].reshape(-1, 2)
    with np.errstate(all="ignore"):
        assert _same(np.sum(pairs, axis=-1), np.array([np.sum(p) for p in pairs]))
