"""Attitude arrays from the trajectory's scalar-first quaternion columns (no plotting)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def rotations_wxyz(q_wxyz: np.ndarray) -> tuple[Rotation, np.ndarray]:
    """Rotations from an (N, 4) scalar-first quaternion array, and the mask of valid rows.

    Rows that are not finite or have zero norm (a diverged or failed run) become the
    identity in the Rotation and False in the mask, so callers can blank them.
    """
    q = np.asarray(q_wxyz, dtype=float).reshape(-1, 4)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(q).all(axis=1) & (np.linalg.norm(q, axis=1) > 1e-12)
    q = np.where(valid[:, None], q, [1.0, 0.0, 0.0, 0.0])
    return Rotation.from_quat(q[:, [1, 2, 3, 0]]), valid  # scipy wants scalar last


def attitude_error_deg(q_wxyz: np.ndarray, qd_wxyz: np.ndarray) -> np.ndarray:
    """Geodesic angle of R_d^T R in deg (the attitude error of section 3.2.1, as an angle)."""
    (rot, ok), (rot_d, ok_d) = rotations_wxyz(q_wxyz), rotations_wxyz(qd_wxyz)
    return np.where(ok & ok_d, np.degrees((rot_d.inv() * rot).magnitude()), np.nan)
