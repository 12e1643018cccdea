"""The applied wrench (lag model) and a disturbance estimate, for offset-free control.

Each outer step the controller knows what it commanded and measures the platform's
velocity and body rate. :class:`WrenchEstimator` keeps

- the applied wrench of the lag model (:mod:`iap.control.actuator_lag`): between two
  calls the last command u_c is held and, per axis, F_a(t) = F_c + (F_a - F_c)
  exp(-t / tau), exactly; and
- a disturbance estimate (d_F world force, d_T body torque) that closes the gap
  between the measured motion and the model's (eqs. (1)-(2) with the applied wrench):

      v_k+1 = v_k + T g e3 + (int F_a dt + T d_F) / m_t
      w_k+1 = w_k + T M_t^-1 (mean tau_a + d_T - w_k x M_t w_k)

  after each step the innovation e = measured - predicted moves the estimate,
      d_F += L m_t e_v / T,   d_T += L M_t e_w / T,   L = 1 - exp(-T / tau_obs),
  a first-order observer with time constant tau_obs for a constant disturbance.
  With a :class:`iap.control.force_split.ForceSplitFilter` the force estimate is
  instead three parts (a thrust-to-mass error gamma, a world-fixed and a body-fixed
  force), corrected from the measured disturbance force z = d_F + m_t e_v / T; ``d_F``
  is then their sum at the latest attitude and applied force, and
  :meth:`WrenchEstimator.plan_force` and :meth:`WrenchEstimator.plan_mass` give what
  the MPC predicts with. The
  MPC adds the estimate to its prediction model and the terminal laws subtract it,
  so a constant disturbance leaves no steady offset (the estimate also absorbs what
  the models miss: the lag model's error, a mass or thrust mismatch).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from iap.control.actuator_lag import ActuatorLag
from iap.control.base import HoverTrim, PlatformState
from iap.control.force_split import ForceSplitFilter
from iap.model.types import FloatArray
from iap.so3 import E3, cross


class WrenchEstimator:
    def __init__(
        self,
        mass_kg: float,
        inertia_kgm2: npt.ArrayLike,
        gravity_mps2: float,
        lag: ActuatorLag,
        observer_time_constant_s: float | None,
        force_split: ForceSplitFilter | None = None,
    ):
        """``observer_time_constant_s`` None: no disturbance estimate (stays zero);
        ``force_split``: the force estimate as a thrust-to-mass error, a world-fixed and
        a body-fixed part (:mod:`iap.control.force_split`)."""
        self.m, self.M, self.g = mass_kg, np.asarray(inertia_kgm2), gravity_mps2
        self.M_inv = np.linalg.inv(self.M)
        self.tau_F = np.asarray(lag.force_s, dtype=float)
        self.tau_T = np.asarray(lag.torque_s, dtype=float)
        self._lag_F, self._lag_T = _LagStep(self.tau_F), _LagStep(self.tau_T)
        self.tau_obs = observer_time_constant_s
        self.split = force_split if observer_time_constant_s is not None else None
        self.reset()

    def reset(self, trim: HoverTrim | None = None) -> None:
        """Start of a run: the command ``trim`` held the platform at rest (None: the
        model's nominal hover, a cold start), so the lag model sits at it and the
        estimate is the fixed point of the update below at v' = w' = 0, w = 0:
        d_F = -m_t g e3 - F_trim, d_T = -tau_trim (mass, thrust-gain and
        constant-disturbance errors are in it from the start; 0 for the nominal hover)."""
        trim = trim or HoverTrim.nominal(self.m, self.g)
        self.F_a = np.array(trim.force_world_n, dtype=float)
        self.T_a = np.array(trim.torque_body_nm, dtype=float)
        if self.tau_obs is None:
            self.d_F, self.d_T = np.zeros(3), np.zeros(3)
        else:
            self.d_F, self.d_T = -self.m * self.g * E3 - self.F_a, -self.T_a
        self.F_c, self.T_c = self.F_a.copy(), self.T_a.copy()
        self._last: PlatformState | None = None

    def plan_force(self, R: FloatArray, mass_apart: bool) -> FloatArray:
        """The force the MPC adds at its planned attitudes ``R`` (K, 3, 3): (K, 3) world
        N. Without the split d_F at every stage; with it (d_w + R d_b) / (1 + gamma)
        when the MPC plans with :meth:`plan_mass` (``mass_apart``), else
        gamma F_a + d_w + R d_b with the applied force held."""
        if self.split is None:
            return np.tile(self.d_F, (len(R), 1))
        if mass_apart:
            return self.split.force_world(R) / (1.0 + self.split.gamma)
        force: FloatArray = self.split.gamma * self.F_a + self.split.force_world(R)
        return force

    def plan_mass(self) -> float:
        """The mass the MPC plans with: m_t / (1 + gamma) with the split (the thrust
        gain and mass errors as one ratio), else m_t."""
        return self.m if self.split is None else self.m / (1.0 + self.split.gamma)

    def commanded(self, F_world: npt.ArrayLike, tau_body: npt.ArrayLike) -> None:
        """The wrench just sent (world force, body torque), held until the next update."""
        self.F_c, self.T_c = np.array(F_world, dtype=float), np.array(tau_body, dtype=float)

    def update(self, state: PlatformState) -> None:
        """Advance the lag model to ``state.t_s`` and correct the disturbance estimate."""
        last = self._last
        self._last = state
        if last is None:
            if self.split is not None:  # the fixed point above, seen at the first attitude
                self.split.reset(self.d_F, state.R, self.F_a)
            return
        T = state.t_s - last.t_s
        if T <= 0:
            return
        F_mean, self.F_a = self._lag_F.step(self.F_a, self.F_c, T)
        T_mean, self.T_a = self._lag_T.step(self.T_a, self.T_c, T)
        if self.tau_obs is None:
            return
        v_pred = last.v_mps + T * (self.g * E3 + (F_mean + self.d_F) / self.m)
        w = last.w_radps
        w_pred = w + T * self.M_inv @ (T_mean + self.d_T - cross(w, self.M @ w))
        gain = 1.0 - math.exp(-T / self.tau_obs)
        if self.split is None:
            self.d_F = self.d_F + gain * self.m * (state.v_mps - v_pred) / T
        else:
            z = self.d_F + self.m * (state.v_mps - v_pred) / T
            self.split.update(z, last.R, F_mean, T)
            self.d_F = self.split.total(state.R, self.F_a)
        self.d_T = self.d_T + gain * self.M @ (state.w_radps - w_pred) / T


class _LagStep:
    """x' = (u - x) / tau per axis over a step T with u held; the step's factors are
    kept for the last T (the loop's period repeats)."""

    def __init__(self, tau: FloatArray):
        self.tau = tau
        self._T: float | None = None
        self._e = self._share = np.zeros_like(tau)

    def step(self, x: FloatArray, u: FloatArray, T: float) -> tuple[FloatArray, FloatArray]:
        """(mean over T, value after T)."""
        if T != self._T:
            tau = self.tau
            lag = tau > 0  # no lag: x follows u at once (no division by tau, T > 0 here)
            self._e = np.where(lag, np.exp(-T / np.where(lag, tau, 1.0)), 0.0)
            self._share = np.where(lag, tau * (1 - self._e) / T, 0.0)  # (1/T) int exp(-t/tau)
            self._T = T
        gap = x - u
        return u + gap * self._share, u + gap * self._e
