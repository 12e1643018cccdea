"""Rotations on SO(3): hat/vee, exp/log, the attitude error of section 3.2.1.

Conventions: a rotation matrix ``R_world_body`` maps body coordinates to world
coordinates (NED world, FRD body). Quaternions name their component order:
``wxyz`` (scalar first) or ``xyzw`` (scalar last, as scipy uses).

Numerical hazards are handled where they arise:
- exp/log near the identity use Taylor series below ``_SMALL_ANGLE_RAD`` (the series
  terms dropped are below double precision there);
- log near pi, where sin(theta) -> 0 makes the skew part useless, recovers the axis
  from the symmetric part of R (R + I = 2 a a^T at exactly pi).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# Below this angle the truncated series of sin(t)/t and (1 - cos t)/t^2 are exact to
# double precision (the first dropped term is ~ t^6/5040 < 1e-27).
_SMALL_ANGLE_RAD = 1e-4
# Closer than this to pi, log uses the symmetric part of R for the axis.
_NEAR_PI_RAD = 1e-3

E3 = np.array([0.0, 0.0, 1.0])


def hat(a: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix a^ with a^ b = a x b (section 2 of the paper)."""
    x, y, z = a
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def vee(A: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat` (uses the antisymmetric part of A)."""
    return 0.5 * np.array([A[2, 1] - A[1, 2], A[0, 2] - A[2, 0], A[1, 0] - A[0, 1]])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (length 3): np.cross's arithmetic, operation for operation,
    without its axis handling (which costs more than the products for a few vectors)."""
    if a.ndim == 1 and b.ndim == 1:  # one pair: the same products on Python floats
        a0, a1, a2 = a.tolist()
        b0, b1, b2 = b.tolist()
        return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def exp_so3(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation matrix exp(phi^) of a rotation vector phi (rad)."""
    phi = np.asarray(phi, dtype=float)
    t2 = float(phi @ phi)
    t = np.sqrt(t2)
    if t < _SMALL_ANGLE_RAD:
        a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
    else:
        a = np.sin(t) / t
        b = (1.0 - np.cos(t)) / t2
    K = hat(phi)
    return np.eye(3) + a * K + b * (K @ K)


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector phi (rad, |phi| <= pi) with exp_so3(phi) == R."""
    R = np.asarray(R, dtype=float)
    cos_t = 0.5 * (np.trace(R) - 1.0)
    w = vee(R)  # = sin(t) * axis
    sin_t = float(np.linalg.norm(w))
    # atan2 keeps full precision at both ends, where arccos(cos t) loses half the digits
    t = float(np.arctan2(sin_t, cos_t))
    if t < _SMALL_ANGLE_RAD:
        # sin(t)/t ~ 1 - t^2/6: phi = w / (sin t / t)
        return w * (1.0 + t * t / 6.0)
    if np.pi - t > _NEAR_PI_RAD:
        return w * (t / sin_t)
    # Near pi: R = I + sin t K + (1 - cos t) K^2 with K = a^, so
    # (R + R^T)/2 - cos t I = (1 - cos t) a a^T; take the largest column for the axis.
    cos_t = max(cos_t, -1.0)
    S = 0.5 * (R + R.T) - cos_t * np.eye(3)
    k = int(np.argmax(np.diag(S)))
    axis = S[:, k] / np.linalg.norm(S[:, k])  # S[:, k] = (1 - cos t) a_k a
    # The sign of the axis comes from the (small but nonzero) skew part when present.
    if axis @ w < 0.0:
        axis = -axis
    return t * axis


def attitude_error(R_world_body: np.ndarray, R_world_body_d: np.ndarray) -> np.ndarray:
    """Attitude error e_R = 1/2 (R_e - R_e^T)^vee with R_e = R_d^T R (section 3.2.1).

    Expressed in the body frame; |e_R| = sin(angle of R_e).
    """
    R_e = R_world_body_d.T @ R_world_body
    return vee(R_e)  # vee takes the antisymmetric part: vee(A) = 1/2 (A - A^T)^vee


def attitude_error_angle_rad(R_world_body: np.ndarray, R_world_body_d: np.ndarray) -> float:
    """Geodesic distance (rad) between two attitudes: angle of R_d^T R in [0, pi]."""
    R_e = R_world_body_d.T @ R_world_body
    return float(np.arccos(np.clip(0.5 * (np.trace(R_e) - 1.0), -1.0, 1.0)))


def tilt_rad(R_world_body: np.ndarray) -> float:
    """Angle between the body z axis and the world z axis: arccos(e3^T R e3)."""
    return float(np.arccos(np.clip(R_world_body[2, 2], -1.0, 1.0)))


def orthonormality_error(R: np.ndarray) -> float:
    """max |R^T R - I|: how far R has drifted off SO(3)."""
    return float(np.max(np.abs(R.T @ R - np.eye(3))))


def rotation_minimal_from_e3(d: np.ndarray) -> np.ndarray:
    """Rotation of least angle that maps e3 to the unit vector d (no twist about d).

    Used to command each sub-UAV's attitude with the smallest rotation relative to the
    MP (section 3.1: yaw of each sub-UAV is free; we choose zero twist): exp of the
    axis e3 x d / |e3 x d| times the angle atan2(|e3 x d|, d_z). At d = -e3 the axis is
    undefined; the x axis is used. One row of :func:`rotations_minimal_from_e3`.
    """
    return rotations_minimal_from_e3(np.asarray(d, dtype=float)[None])[0]


def rotations_minimal_from_e3(d: np.ndarray) -> np.ndarray:
    """(k, 3, 3): :func:`rotation_minimal_from_e3` of each unit vector d (k, 3), in one
    compiled call (:func:`iap.so3_kernels.minimal_rotations_from_e3_into`)."""
    from iap.so3_kernels import minimal_rotations_from_e3_into  # numba, on first use

    d = np.ascontiguousarray(d, dtype=float)
    out = np.empty((d.shape[0], 3, 3))
    minimal_rotations_from_e3_into(d, out)
    return out


def matrix_from_rotvec(rotvec_rad) -> np.ndarray:
    """Rotation matrix (world from body) from a rotation vector in rad."""
    return exp_so3(np.asarray(rotvec_rad, dtype=float))


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix."""
    return quats_wxyz_from_matrices(np.asarray(R, dtype=float)[None])[0]


def quats_wxyz_from_matrices(R: np.ndarray) -> np.ndarray:
    """(k, 4) unit quaternions (w, x, y, z), w >= 0, of k rotation matrices (k, 3, 3):
    one compiled call (:func:`iap.so3_kernels.quats_wxyz_into`, scipy's Markley
    arithmetic), each row bit for bit what :func:`quat_wxyz_from_matrix` gives."""
    from iap.so3_kernels import quats_wxyz_into  # numba, loaded on first use

    R = np.ascontiguousarray(R, dtype=float)
    out = np.empty((R.shape[0], 4))
    quats_wxyz_into(R, out)
    return out


def matrix_from_quat_wxyz(q_wxyz) -> np.ndarray:
    """Rotation matrix of a quaternion (w, x, y, z); normalised first."""
    w, x, y, z = q_wxyz
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def quat_xyzw_from_wxyz(q_wxyz) -> np.ndarray:
    w, x, y, z = q_wxyz
    return np.array([x, y, z, w])


def quat_wxyz_from_xyzw(q_xyzw) -> np.ndarray:
    x, y, z, w = q_xyzw
    return np.array([w, x, y, z])
