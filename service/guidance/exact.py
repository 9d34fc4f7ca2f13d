"""Element-wise array forms of the scalar operations the laws are defined with.

The laws step N vehicles at once and each row must equal the law flown alone, to the last bit:
behind the cone filter the estimate d_hat feeds every command back into the next, which turns a
difference in the last bit of one command into a visibly different descent. numpy's array
operations are IEEE operations per element, whatever the array's length, except for a few that
these helpers pin down:

* ``x ** k`` of a float is libm's ``pow``; numpy's ``power`` squares instead for k = 2 (which
  differs in the last bit for about one value in a thousand); ``float_power`` calls ``pow``.
* ``np.dot`` of two vectors and ``A @ x`` are BLAS calls (ddot, dgemv), which may fuse
  multiply-adds; stacked ``matmul`` makes the same call per row.
* Python's ``max(x, c)`` returns ``x`` on a tie, so ``max(-0.0, 0.0)`` is ``-0.0``, where
  ``np.maximum`` gives ``0.0``; ``np.sign(-0.0)`` is ``0.0``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.guidance.problem import Array

Like = Any
"""A float or an array: the helpers work on either, element by element."""


def pow_(x: Like, k: float) -> Any:
    """``x ** k`` as for Python floats: libm's pow per element."""
    return np.float_power(x, k)


def max_(x: Like, c: Like) -> Any:
    """Python's ``max(x, c)``: ``c`` only where ``c > x`` (a NaN ``x`` stays)."""
    return np.where(c > x, c, x)


def min_(x: Like, c: Like) -> Any:
    """Python's ``min(x, c)``: ``c`` only where ``c < x`` (a NaN ``x`` stays)."""
    return np.where(c < x, c, x)


def clip_symmetric(value: Like, limit: Like) -> Any:
    """``-limit if value < -limit else (limit if value > limit else value)`` (NaN stays)."""
    return np.where(value < -limit, -limit, np.where(value > limit, limit, value))


def sign(y: Like) -> Any:
    """1, -1, or ``y * 0.0`` (a zero keeps its sign, a NaN stays NaN)."""
    return np.where(y > 0.0, 1.0, np.where(y < 0.0, -1.0, y * 0.0))


def dot(a: Array, b: Array) -> Array:
    """``np.dot(a[i], b[i])`` for each row i of (..., n) arrays: one BLAS ddot per row, on
    contiguous rows as the laws' own vectors are."""
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    out: Array = np.matmul(a[..., None, :], b[..., :, None])[..., 0, 0]
    return out


def matvec(matrix: Array, x: Array) -> Array:
    """``matrix[i] @ x[i]`` for each row i of (..., m, n) and (..., n): one BLAS dgemv per
    row, with the strides of ``matrix`` (a transposed view stays a transposed product) and
    ``x`` contiguous."""
    out: Array = np.matmul(matrix, np.ascontiguousarray(x)[..., :, None])[..., 0]
    return out
