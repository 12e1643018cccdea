"""The warm start of a receding horizon: the previous solution shifted in time."""

from __future__ import annotations

import numpy as np

from iap.model.types import FloatArray


def shifted_rows(A: FloatArray, s: float) -> FloatArray:
    """Rows of A (one per node) sampled at fractional indices i + s, by linear
    interpolation between nodes, the last row held beyond the end: the previous
    solution shifted by s nodes (s = the time since it was computed / dt; the control
    period need not be a multiple of dt)."""
    idx = np.arange(A.shape[0]) + s
    lo = np.clip(np.floor(idx).astype(int), 0, A.shape[0] - 1)
    hi = np.clip(lo + 1, 0, A.shape[0] - 1)
    f = (idx - np.floor(idx))[:, None]
    out: FloatArray = (1 - f) * A[lo] + f * A[hi]
    out[idx >= A.shape[0] - 1] = A[-1]
    return out
