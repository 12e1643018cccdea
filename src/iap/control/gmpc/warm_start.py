"""The warm start of a receding horizon: the previous solution shifted in time."""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from iap.model.types import FloatArray


def shifted_rows(A: FloatArray, s: float) -> FloatArray:
    """Rows of A (one per node) sampled at fractional indices i + s, by linear
    interpolation between nodes, the last row held beyond the end: the previous
    solution shifted by s nodes (s = the time since it was computed / dt; the control
    period need not be a multiple of dt). One compiled call (:func:`_shifted_into`)."""
    A = np.ascontiguousarray(A, dtype=float)
    out = np.empty_like(A)
    _shifted_into(out, A, float(s))
    return out


@functools.cache
def compile_kernel() -> None:
    """Compile (or load) :func:`_shifted_into` once per process, before the first step
    needs it (the controller calls this when it is built)."""
    shifted_rows(np.zeros((2, 1)), 0.5)


@njit(cache=True)
def _shifted_into(out: FloatArray, A: FloatArray, s: float) -> None:
    """out[i] = (1 - f) A[lo] + f A[lo + 1] at i + s = lo + f (f in [0, 1)), indices
    clipped to the rows, A's last row from i + s >= its index on."""
    n = A.shape[0]
    for i in range(n):
        x = i + s
        if x >= n - 1:
            out[i] = A[n - 1]
            continue
        fl = math.floor(x)
        lo = min(max(int(fl), 0), n - 1)
        hi = min(max(lo + 1, 0), n - 1)
        f = x - fl
        for j in range(A.shape[1]):
            out[i, j] = (1 - f) * A[lo, j] + f * A[hi, j]
