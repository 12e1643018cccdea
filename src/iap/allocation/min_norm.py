"""Control allocation (eq. 7): u0 -> f_i -> (R_i, T_i), minimum norm.

f = B^T (B B^T)^-1 u0 is the minimum-norm force set with B f = u0 (f_i: force of
sub-UAV i on the MP, body frame {F1}; the paper's Lambda = -f because gamma_i = -f_i).
Each f_i becomes a thrust T_i = |f_i| along the sub-UAV's -z axis, so its body z axis
in the MP frame is d_i = -f_i / |f_i|. The commanded attitude is the rotation of least
angle from the MP's attitude that takes e3 to d_i (zero twist: the yaw that keeps the
sub-UAV's rotation relative to the MP minimal), R_i = R0 exp(theta_i a_i^).

This allocation ignores the joint cones and the thrust ranges (PAPER-NOTES); it counts
how often the minimum-norm solution leaves them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from iap.model.platform import PlatformModel
from iap.so3 import rotation_minimal_from_e3

# Below this thrust (N) the direction of f_i is meaningless: keep the sub-UAV level.
_MIN_DIRECTION_THRUST_N = 1e-6


@dataclass(frozen=True)
class Allocation:
    force_body_n: np.ndarray  # (n, 3) f_i
    thrust_n: np.ndarray  # (n,) T_i commanded
    attitude_cmd: np.ndarray  # (n, 3, 3) R_i commanded, world from sub-UAV body
    joint_angle_rad: np.ndarray  # (n,) angle of d_i from the MP's z axis
    outside_cone: np.ndarray  # (n,) bool
    outside_thrust_range: np.ndarray  # (n,) bool


class MinNormAllocator:
    def __init__(self, model: PlatformModel):
        self.model = model
        self._B_pinv = model.allocation_pinv

    def forces(self, u0_body: np.ndarray) -> np.ndarray:
        """(n, 3) minimum-norm f with B f = u0 (eq. 7)."""
        return (self._B_pinv @ u0_body).reshape(self.model.n, 3)

    def allocate(self, u0_body: np.ndarray, R0: np.ndarray) -> Allocation:
        m = self.model
        f = self.forces(u0_body)
        T = np.linalg.norm(f, axis=1)
        R_cmd = np.empty((m.n, 3, 3))
        angle = np.zeros(m.n)
        for i in range(m.n):
            if T[i] < _MIN_DIRECTION_THRUST_N:
                R_cmd[i] = R0
                continue
            d = -f[i] / T[i]
            angle[i] = np.arccos(np.clip(d[2], -1.0, 1.0))
            R_cmd[i] = R0 @ rotation_minimal_from_e3(d)
        return Allocation(
            force_body_n=f,
            thrust_n=T,
            attitude_cmd=R_cmd,
            joint_angle_rad=angle,
            outside_cone=angle > m.joint_cone_rad,
            outside_thrust_range=(T < m.thrust_min_n) | (T > m.thrust_max_n),
        )
