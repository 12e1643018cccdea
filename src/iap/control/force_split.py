"""The disturbance force in three parts: a thrust-to-mass error, a world-fixed and a
body-fixed force (a Kalman filter).

What the translational model misses is, for the plant the simulator flies, a thrust
gain k and a mass m_p other than the model's m_t, and a disturbance force fixed in the
MP's body (:mod:`iap.dynamics.disturbance`); in general also a world-fixed force. With
the applied force F_a (world) the platform's acceleration is
a = g e3 + (k F_a + R d_b,p) / m_p, so the force the model misses is

    z = m_t (a - g e3) - F_a = gamma F_a + d_w + R d_b,   gamma = k m_t / m_p - 1,

with d_b = (m_t / m_p) d_b,p. A world-frame estimate held constant over the horizon
predicts this wrongly twice over: the body-fixed part turns with the MP, and gamma F_a
moves with the command (at the top speed's braking, by gamma times the braking force).
This filter keeps x = (gamma, d_w, d_b), each a random walk, and corrects them from each
step's measured z (world N, :class:`iap.control.disturbance_observer.WrenchEstimator`)
with the step's mean applied force F_a as gamma's regressor:

    P <- P + Q T,  H = [F_a, I, R],  S = H P H^T + r I,  K = P H^T S^-1,
    x <- x + K (z - H x),  P <- P - K S K^T.

At a fixed attitude and force the sum moves as the first-order observer with time
constant tau_obs: every part's random walk adds the same variance q T per step (gamma's
scaled by 1 / |m_t g|^2), and 3 q T / r = L^2 / (1 - L), L = 1 - exp(-T / tau_obs).
The parts are told apart as the attitude and the force change. The MPC plans with the
mass m_t / (1 + gamma) and the force (d_w + R_k d_b) / (1 + gamma) at each stage's
planned attitude R_k: the same accelerations as z for any command.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from iap.model.types import FloatArray

GAMMA_LIMIT = 0.5  # |gamma| beyond this is not a thrust or mass error but a failure


class ForceSplitFilter:
    def __init__(
        self,
        period_s: float,
        time_constant_s: float,
        noise_n: float,
        prior_n: float,
        gain_prior: float,
        weight_n: float,
    ):
        """``period_s``: the update interval the gain is tuned for; ``noise_n``: the
        measured force's noise (std, per axis); ``prior_n``: the world and body parts'
        prior std per axis; ``gain_prior``: gamma's prior std (mass and thrust-gain
        tolerance); ``weight_n``: m_t g, the force that scales gamma's random walk."""
        gain = 1.0 - np.exp(-period_s / time_constant_s)
        self.r = noise_n**2
        self.q_per_s = self.r * gain**2 / (3.0 * (1.0 - gain)) / period_s
        self._q_diag = np.diag([1.0 / weight_n**2] + [1.0] * 6)  # Q / q, built once
        self.prior_var = np.diag([gain_prior**2] + [prior_n**2] * 6)
        self._H = np.zeros((3, 7))
        self._H[:, 1:4] = np.eye(3)
        _kalman_update(np.zeros(7), np.eye(7), self._H, np.zeros(3), 1.0)  # compiled now
        self.reset(None, None, None)

    def reset(
        self, total_world_n: FloatArray | None, R: FloatArray | None, F_world_n: FloatArray | None
    ) -> None:
        """``total_world_n`` seen at attitude ``R`` and applied force ``F_world_n``
        (exactly: the hover trim's fixed point), split under the prior; None: nothing
        known (every part zero)."""
        self.x = np.zeros(7)
        self.P = self.prior_var.copy()
        if total_world_n is not None and R is not None and F_world_n is not None:
            self._condition(np.asarray(total_world_n, dtype=float), R, F_world_n, 0.0)

    @property
    def gamma(self) -> float:
        """Thrust-to-mass error k m_t / m_p - 1 (0: the model's), clipped to +-0.5."""
        return min(max(float(self.x[0]), -GAMMA_LIMIT), GAMMA_LIMIT)  # np.clip's, in floats

    @property
    def world_part(self) -> FloatArray:
        return self.x[1:4]

    @property
    def body_part(self) -> FloatArray:
        return self.x[4:7]

    def total(self, R: FloatArray, F_world_n: FloatArray) -> FloatArray:
        """z's estimate gamma F + d_w + R d_b at attitude ``R`` and applied force ``F``."""
        return self.gamma * np.asarray(F_world_n) + self.force_world(R)

    def force_world(self, R: FloatArray) -> FloatArray:
        """d_w + R d_b at attitude ``R`` (3, 3); or (K, 3) for R (K, 3, 3)."""
        return self.world_part + np.asarray(R) @ self.body_part

    def update(
        self, z_world_n: FloatArray, R: FloatArray, F_world_n: FloatArray, dt_s: float
    ) -> None:
        """One measured force ``z_world_n`` over ``dt_s`` at attitude ``R`` with the
        mean applied force ``F_world_n``."""
        self.P = self.P + self.q_per_s * dt_s * self._q_diag
        self._condition(z_world_n, R, F_world_n, self.r)

    def _condition(self, z: FloatArray, R: FloatArray, F: FloatArray, noise_var: float) -> None:
        H = self._H  # [F | I | R]: the measurement's sensitivity to (gamma, d_w, d_b)
        H[:, 0] = F
        H[:, 4:7] = R
        self.x, self.P = _kalman_update(
            self.x, self.P, H, np.asarray(z, dtype=float), float(noise_var)
        )


@njit(cache=True)
def _kalman_update(
    x: FloatArray, P: FloatArray, H: FloatArray, z: FloatArray, noise_var: float
) -> tuple[FloatArray, FloatArray]:
    """The measurement update of the module docstring: S = H P H^T + r I,
    K = P H^T S^-1, x + K (z - H x) and P - K S K^T (symmetrised); new arrays. One
    compiled call: in numpy its dozen small products cost about 70 us a step."""
    PHt = P @ H.T
    S = H @ PHt + noise_var * np.eye(H.shape[0])
    K = np.linalg.solve(S, PHt.T).T  # S symmetric
    x_new = x + K @ (z - H @ x)
    P_new = P - K @ S @ K.T
    return x_new, 0.5 * (P_new + P_new.T)
