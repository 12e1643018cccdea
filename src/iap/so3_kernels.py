"""Compiled (numba) SO(3) conversions for the simulation's hot path.

Imported on first use by :mod:`iap.so3`, so importing the rotation tools does not pull
in numba. Each kernel is the arithmetic of the scipy call it replaces (see its
docstring); scipy's per-call overhead (validation, orthogonality checks: about 150 us
for a handful of matrices) was a fifth of an outer step's Python in the closed loop.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def quats_wxyz_into(R, out):
    """out (k, 4) = unit quaternions (w, x, y, z), w >= 0, of R (k, 3, 3).

    Markley's method, as ``scipy.spatial.transform.Rotation.from_matrix`` applies it to
    a rotation matrix: the largest of (R00, R11, R22, tr R) picks the component computed
    from the diagonal (no cancellation), the others from sums and differences of the
    off-diagonal entries, then one normalisation. For a matrix off SO(3) this is the
    quaternion of Markley's nearest-rotation estimate (scipy orthogonalises first; the
    two agree to the matrix's error).
    """
    q = np.empty(4)  # x, y, z, w as scipy orders it
    for b in range(R.shape[0]):
        r = R[b]
        tr = r[0, 0] + r[1, 1] + r[2, 2]
        choice = 3
        best = tr
        for i in range(3):
            if r[i, i] > best:
                best = r[i, i]
                choice = i
        if choice != 3:
            i = choice
            j = (i + 1) % 3
            k = (j + 1) % 3
            q[i] = 1.0 - tr + 2.0 * r[i, i]
            q[j] = r[j, i] + r[i, j]
            q[k] = r[k, i] + r[i, k]
            q[3] = r[k, j] - r[j, k]
        else:
            q[0] = r[2, 1] - r[1, 2]
            q[1] = r[0, 2] - r[2, 0]
            q[2] = r[1, 0] - r[0, 1]
            q[3] = 1.0 + tr
        norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        sign = 1.0 if q[3] >= 0.0 else -1.0
        out[b, 0] = sign * q[3] / norm
        out[b, 1] = sign * q[0] / norm
        out[b, 2] = sign * q[1] / norm
        out[b, 3] = sign * q[2] / norm


@njit(cache=True)
def minimal_rotations_from_e3_into(d, out):
    """out (k, 3, 3) = for each unit vector d[b] (k, 3), the rotation of least angle that
    maps e3 to it (no twist about d): exp of the axis e3 x d / |e3 x d| times the angle
    atan2(|e3 x d|, d_z), by Rodrigues' formula with that unit axis. At d = -e3
    (|e3 x d| < 1e-12) the x axis is used (diag(1, -1, -1)), at d = e3 the identity."""
    for b in range(d.shape[0]):
        ax, ay = -d[b, 1], d[b, 0]  # e3 x d
        s = math.sqrt(ax * ax + ay * ay)
        c = min(max(d[b, 2], -1.0), 1.0)
        R = out[b]
        if s < 1e-12:
            R[:] = 0.0
            R[0, 0] = 1.0
            R[1, 1] = 1.0 if c > 0 else -1.0
            R[2, 2] = 1.0 if c > 0 else -1.0
            continue
        angle = math.atan2(s, c)
        kx, ky = ax / s, ay / s  # the unit axis (no z part)
        sn, cs = math.sin(angle), math.cos(angle)
        v = 1.0 - cs
        # Rodrigues with the unit axis (kx, ky, 0): I + sin K + (1 - cos) K^2
        R[0, 0] = 1.0 - v * ky * ky
        R[0, 1] = v * kx * ky
        R[0, 2] = sn * ky
        R[1, 0] = v * kx * ky
        R[1, 1] = 1.0 - v * kx * kx
        R[1, 2] = -sn * kx
        R[2, 0] = -sn * ky
        R[2, 1] = sn * kx
        R[2, 2] = 1.0 - v
