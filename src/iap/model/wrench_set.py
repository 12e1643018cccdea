"""The admissible wrench set U of eq. (6).

U = {||tau0|| <= tau_m} x {F_x^2 + F_y^2 <= F_h^2, |F_z + m_t g| <= F_z,m}.

u0 = (F0, tau0) is always expressed in the body frame {F1}. The force bounds are read
in the frame ``force_frame`` names (PAPER-NOTES):
- "world" (default): F = R0 F0 is bounded, horizontal = world x-y, vertical = world z,
  centred on hover (F_z = -m_t g in NED);
- "body": F0 itself is bounded in the body frame, centred on (0, 0, -m_t g).
Both are products of a ball, a disc and an interval in an orthonormal frame, so the
Euclidean projection onto U is the product of the three projections.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from iap.model.types import FloatArray

if TYPE_CHECKING:
    from iap.scenario.schema import Limits


@dataclass(frozen=True)
class WrenchBounds:
    torque_norm_max_nm: float  # tau_m
    force_horizontal_max_n: float  # F_m,h
    force_vertical_max_n: float  # F_m,z
    hover_force_n: float  # m_t g
    force_frame: str = "world"  # "world" | "body"

    @classmethod
    def from_limits(cls, limits: Limits, mass_total_kg: float, gravity_mps2: float) -> WrenchBounds:
        return cls(
            torque_norm_max_nm=limits.torque_norm_max_nm,
            force_horizontal_max_n=limits.force_horizontal_max_n,
            force_vertical_max_n=limits.force_vertical_max_n,
            hover_force_n=mass_total_kg * gravity_mps2,
            force_frame=limits.force_frame,
        )

    def _force_in_bound_frame(self, F0_body: FloatArray, R0: FloatArray) -> FloatArray:
        return R0 @ F0_body if self.force_frame == "world" else np.asarray(F0_body)

    def hover_wrench_body(self, R0: FloatArray) -> FloatArray:
        """Centre of U: the wrench that holds the platform still against gravity."""
        F_bound = np.array([0.0, 0.0, -self.hover_force_n])
        F0 = R0.T @ F_bound if self.force_frame == "world" else F_bound
        return np.concatenate([F0, np.zeros(3)])

    def excess(self, u0_body: FloatArray, R0: FloatArray) -> FloatArray:
        """(3,) excess over the torque, horizontal and vertical bounds (<= 0 inside)."""
        F = self._force_in_bound_frame(u0_body[:3], R0)
        return np.array(
            [
                np.linalg.norm(u0_body[3:]) - self.torque_norm_max_nm,
                np.hypot(F[0], F[1]) - self.force_horizontal_max_n,
                abs(F[2] + self.hover_force_n) - self.force_vertical_max_n,
            ]
        )

    def violation(self, u0_body: FloatArray, R0: FloatArray) -> float:
        """Largest excess of u0 over any bound of U; 0 when u0 is in U."""
        return float(max(0.0, self.excess(u0_body, R0).max()))

    def project(self, u0_body: FloatArray, R0: FloatArray) -> FloatArray:
        """Euclidean projection of u0 onto U (exact: U is a product set)."""
        u = np.array(u0_body, dtype=float)
        tau = u[3:]
        tn = np.linalg.norm(tau)
        if tn > self.torque_norm_max_nm:
            u[3:] = tau * (self.torque_norm_max_nm / tn)
        F = self._force_in_bound_frame(u[:3], R0).copy()
        h = np.hypot(F[0], F[1])
        if h > self.force_horizontal_max_n:
            F[:2] *= self.force_horizontal_max_n / h
        lo = -self.hover_force_n - self.force_vertical_max_n
        hi = -self.hover_force_n + self.force_vertical_max_n
        F[2] = min(max(F[2], lo), hi)  # np.clip of one number (NaN stays NaN)
        u[:3] = R0.T @ F if self.force_frame == "world" else F
        return u
