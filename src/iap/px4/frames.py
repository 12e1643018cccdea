"""Attitude conversions between iap and MAVLink -- no change of frame, only of form.

iap and PX4 use the same frames: world NED, bodies FRD, rotations world-from-body.
MAVLink's attitude quaternions (SET_ATTITUDE_TARGET.q, ATTITUDE_QUATERNION.q) are
Hamilton quaternions in (w, x, y, z) order that rotate FRD body vectors into NED
("from MAV_FRAME_LOCAL_NED to MAV_FRAME_BODY_FRD" in the message definitions), i.e.
exactly :func:`iap.so3.quat_wxyz_from_matrix` of iap's R. ATTITUDE carries Euler angles
(roll, pitch, yaw) in PX4's 3-2-1 convention: R = Rz(yaw) Ry(pitch) Rx(roll).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from iap.so3 import matrix_from_quat_wxyz, quat_wxyz_from_matrix


def mavlink_q_from_matrix(R_world_body: np.ndarray) -> list[float]:
    """MAVLink q = (w, x, y, z) of R (world NED from body FRD), sign chosen with w >= 0."""
    return [float(c) for c in quat_wxyz_from_matrix(R_world_body)]


def matrix_from_mavlink_q(q_wxyz) -> np.ndarray:
    """R (world NED from body FRD) of a MAVLink quaternion (w, x, y, z); normalised."""
    return matrix_from_quat_wxyz(q_wxyz)


def euler_321_from_matrix(R_world_body: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad with R = Rz(yaw) Ry(pitch) Rx(roll) (as ATTITUDE sends)."""
    yaw, pitch, roll = Rotation.from_matrix(R_world_body).as_euler("ZYX")
    return float(roll), float(pitch), float(yaw)


def matrix_from_euler_321(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll): the attitude an ATTITUDE message reports."""
    return Rotation.from_euler("ZYX", [yaw_rad, pitch_rad, roll_rad]).as_matrix()


def yaw_rad(R_world_body: np.ndarray) -> float:
    """Heading of R: the yaw of its 3-2-1 Euler angles (rad, in (-pi, pi])."""
    return euler_321_from_matrix(R_world_body)[2]


def with_yaw(R_world_body: np.ndarray, yaw_new_rad: float) -> np.ndarray:
    """R with its 3-2-1 yaw replaced and its roll and pitch (the tilt) kept."""
    roll, pitch, _ = euler_321_from_matrix(R_world_body)
    return matrix_from_euler_321(roll, pitch, yaw_new_rad)


def heading_matrix(yaw: float) -> np.ndarray:
    """Rz(yaw): world NED from the heading frame (x forward, y right, z down)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
