"""The platform's rigid-body model, eqs. (1)-(5).

Frames: {F2} is fixed to the MP at its centre of mass; {F1} is parallel to {F2} with
its origin at the whole system's centre of mass, w_c in {F2}. The sub-UAVs enter the
platform's motion as point masses at their joints, because each joint sits at a
sub-UAV's centre of mass and passes no torque (see docs/conventions.md).

Force convention (PAPER-NOTES): f_i is the force of sub-UAV i on the MP in {F1},
f_i = -gamma_i = -T_i R0^T R_i e3, and u0 = (F0, tau0) = B f.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from iap.errors import ModelError
from iap.model.types import FloatArray
from iap.so3 import hat

if TYPE_CHECKING:
    from iap.scenario.schema import PlatformSpec, Scenario, SubUavSpec

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True)
class PlatformModel:
    """Everything eqs. (1)-(5) need, derived once from the specs.

    Array shapes: n sub-UAVs; per-sub-UAV arrays have leading dimension n.
    """

    mp_mass_kg: float  # m_0
    mp_inertia_kgm2: FloatArray  # M_0 about the MP's centre of mass, {F2}
    sub_mass_kg: FloatArray  # (n,) m_i
    sub_inertia_kgm2: FloatArray  # (n, 3, 3) M_i, sub-UAV body frame
    joint_in_mp_m: FloatArray  # (n, 3) w_i in {F2}
    thrust_min_n: FloatArray  # (n,)
    thrust_max_n: FloatArray  # (n,)
    joint_cone_rad: FloatArray  # (n,) half-angle of each joint's cone
    motor_time_constant_s: FloatArray  # (n,)
    sub_torque_max_nm: FloatArray  # (n,) per axis
    gravity_mps2: float = GRAVITY_MPS2

    # ---- derived quantities (eqs. 1, 5) -------------------------------------------
    @property
    def n(self) -> int:
        return len(self.sub_mass_kg)

    @cached_property
    def mass_total_kg(self) -> float:
        """m_t = sum_{i=0}^n m_i (eq. 1)."""
        return float(self.mp_mass_kg + self.sub_mass_kg.sum())

    @cached_property
    def com_in_mp_m(self) -> FloatArray:
        """w_c: the whole system's centre of mass in {F2} (MP centre at the origin)."""
        moment: FloatArray = (self.sub_mass_kg[:, None] * self.joint_in_mp_m).sum(axis=0)
        return moment / self.mass_total_kg

    @cached_property
    def arm_m(self) -> FloatArray:
        """(n, 3) l_i = w_i - w_c: joint positions in {F1} (eq. 5)."""
        return self.joint_in_mp_m - self.com_in_mp_m

    @cached_property
    def inertia_total_kgm2(self) -> FloatArray:
        """M_t = M_0 - sum m_i w_i^ (w_i^ - w_c^) (eq. 1), about the system's COM."""
        wc_hat = hat(self.com_in_mp_m)
        M = self.mp_inertia_kgm2.copy()
        for m, w in zip(self.sub_mass_kg, self.joint_in_mp_m, strict=True):
            w_hat = hat(w)
            M -= m * w_hat @ (w_hat - wc_hat)
        return 0.5 * (M + M.T)  # exact symmetry; the sum is symmetric in exact arithmetic

    @cached_property
    def allocation_matrix(self) -> FloatArray:
        """B = [I ... I; l_1^ ... l_n^] (6 x 3n, eq. 5): u0 = B f."""
        return np.vstack([np.hstack([np.eye(3)] * self.n), np.hstack([hat(l) for l in self.arm_m])])

    @cached_property
    def allocation_pinv(self) -> FloatArray:
        """B^T (B B^T)^-1 (3n x 6, eq. 7): the minimum-norm right inverse of B."""
        B = self.allocation_matrix
        return B.T @ np.linalg.inv(B @ B.T)

    @property
    def hover_thrust_total_n(self) -> float:
        return self.mass_total_kg * self.gravity_mps2

    # ---- construction --------------------------------------------------------------
    def __post_init__(self) -> None:
        _check_joints_not_collinear(self.joint_in_mp_m)

    @classmethod
    def from_specs(
        cls,
        platform: PlatformSpec,
        sub_uavs: Sequence[SubUavSpec],
        gravity_mps2: float = GRAVITY_MPS2,
    ) -> PlatformModel:
        """Build from :class:`iap.scenario.schema.PlatformSpec` and ``SubUavSpec`` list."""

        def col(attr: str) -> FloatArray:
            return np.array([getattr(s, attr) for s in sub_uavs], dtype=float)

        return cls(
            mp_mass_kg=float(platform.mass_kg),
            mp_inertia_kgm2=np.array(platform.inertia_kgm2, dtype=float),
            sub_mass_kg=col("mass_kg"),
            sub_inertia_kgm2=np.array([s.inertia_kgm2 for s in sub_uavs], dtype=float),
            joint_in_mp_m=np.array([s.position_m for s in sub_uavs], dtype=float),
            thrust_min_n=col("thrust_min_n"),
            thrust_max_n=col("thrust_max_n"),
            joint_cone_rad=np.radians(col("joint_cone_deg")),
            motor_time_constant_s=col("motor_time_constant_s"),
            sub_torque_max_nm=col("torque_max_nm"),
            gravity_mps2=gravity_mps2,
        )

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> PlatformModel:
        return cls.from_specs(scenario.platform, scenario.sub_uav, scenario.simulation.gravity_mps2)


def _check_joints_not_collinear(joints_m: FloatArray, tol_m: float = 1e-6) -> None:
    """B has rank 6 iff at least three joints are not collinear (PAPER-NOTES)."""
    n = len(joints_m)
    if n < 3:
        raise ModelError("sub_uav", "at least 3 sub-UAVs", n)
    d = joints_m - joints_m.mean(axis=0)
    # Collinear points: the centred cloud has rank <= 1.
    sv = np.linalg.svd(d, compute_uv=False)
    if sv.shape[0] < 2 or sv[1] <= tol_m:
        raise ModelError(
            "sub_uav[*].position_m",
            "at least three non-collinear joints (rank(B) = 6)",
            f"collinear joints, singular values {np.round(sv, 9).tolist()} m",
        )
