"""Each sub-UAV's own attitude loop: geometric tracking on SO(3) (Lee et al. 2010).

For a commanded attitude R_d with zero commanded rate (the allocation gives a new R_d at
the outer rate), per sub-UAV with inertia J:
    e_R = 1/2 (R_d^T R - R^T R_d)^vee,   e_w = w
    tau = J (-k_R e_R - k_w e_w) + w x J w
which is exponentially stable for rotation errors below 90 deg (Lee, Leok, McClamroch
2010), as the paper's cascade argument assumes (Remark 1). Gains are written as a
natural frequency and damping ratio: k_R = w_n^2, k_w = 2 zeta w_n (per unit inertia).
Torque saturates per body axis at the sub-UAV's ``torque_max_nm``. Vectorised over
the n sub-UAVs. Its compiled twin, for whole outer periods in one call (iap.sim.loop):
:func:`iap.dynamics.period_kernel.attitude_torque_into`.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from iap.dynamics.period_kernel import AttitudeParams
from iap.model.types import FloatArray


class SubUavAttitudeController:
    def __init__(
        self,
        inertia_kgm2: npt.ArrayLike,
        torque_max_nm: npt.ArrayLike,
        natural_frequency_radps: float,
        damping_ratio: float,
    ) -> None:
        self.J = np.asarray(inertia_kgm2, dtype=float)  # (n, 3, 3)
        self.torque_max_nm = np.asarray(torque_max_nm, dtype=float)[:, None]
        self.k_R = natural_frequency_radps**2
        self.k_w = 2.0 * damping_ratio * natural_frequency_radps

    def compiled_params(self) -> AttitudeParams:
        """The law's constants for its compiled twin
        (:func:`iap.dynamics.period_kernel.attitude_torque_into`, same arithmetic)."""
        return AttitudeParams(
            J=np.ascontiguousarray(self.J, dtype=float),
            k_R=float(self.k_R),
            k_w=float(self.k_w),
            torque_max=np.ascontiguousarray(self.torque_max_nm[:, 0], dtype=float),
        )

    def torque(self, R: FloatArray, w: FloatArray, R_d: FloatArray) -> FloatArray:
        """(n, 3) body torques for attitudes R (n,3,3), rates w (n,3), commands R_d."""
        E = np.einsum("nji,njk->nik", R_d, R)  # R_d^T R
        e_R = 0.5 * np.stack(
            [E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]], axis=1
        )
        Jw = np.einsum("nij,nj->ni", self.J, w)
        tau: FloatArray = np.einsum(
            "nij,nj->ni", self.J, -self.k_R * e_R - self.k_w * w
        ) + np.cross(w, Jw)
        return np.clip(tau, -self.torque_max_nm, self.torque_max_nm)
