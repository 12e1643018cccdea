"""The documented thrust normalisation: sub-UAV thrust T (N) -> PX4 collective thrust t.

SET_ATTITUDE_TARGET carries a collective thrust normalised to [0, 1]. PX4's mixer turns
it into motor commands; with ``THR_MDL_FAC`` matched to the motors, the thrust PX4
produces is proportional to t. What is left is modelled as a quadratic through the
origin:

    T(t) = T_max (k t^2 + (1 - k) t),   t in [0, 1],   k in [-1, 1]

(k = 0: linear, T = T_max t; |k| <= 1 keeps T monotone on [0, 1]). Its inverse is
evaluated in the cancellation-free form

    t(T) = 2 r / ((1 - k) + sqrt((1 - k)^2 + 4 k r)),   r = T / T_max.

Calibration, per sub-UAV, from the scenario's spec:
- T_max is ``thrust_max_n`` (the thrust at t = 1);
- k is 0 unless a hover point is given: PX4's normalised hover thrust ``t_h`` of the
  sub-UAV flying alone (its ``MPC_THR_HOVER``, or the hover-thrust estimate in its log)
  at its weight ``T_h = m_i g``. The quadratic through (0, 0), (t_h, T_h), (1, T_max) has
  k = (t_h - T_h/T_max) / (t_h (1 - t_h)).
The commanded thrust is first clipped to [thrust_min_n, thrust_max_n], the range the
simulator's plant saturates to.

PX4 (multicopter) fills its body-frame thrust setpoint from the collective value as
``thrust_body = (0, 0, -t)`` (FRD: thrust along -z), which :meth:`ThrustMap.thrust_body`
gives for links whose dialect carries SET_ATTITUDE_TARGET's ``thrust_body`` extension.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from iap.px4.mavlink import Px4Error


@dataclass(frozen=True)
class ThrustMap:
    """T (N) <-> PX4 normalised collective thrust t in [0, 1] for one sub-UAV."""

    thrust_max_n: float  # T at t = 1
    curvature: float = 0.0  # k of T(t) = T_max (k t^2 + (1 - k) t)
    thrust_min_n: float = 0.0  # commands below are clipped up to this

    def __post_init__(self) -> None:
        if not (np.isfinite(self.thrust_max_n) and self.thrust_max_n > 0.0):
            raise Px4Error("thrust_max_n", "a positive thrust in N", self.thrust_max_n)
        if not -1.0 <= self.curvature <= 1.0:
            raise Px4Error("thrust map curvature", "k in [-1, 1] (T monotone in t)", self.curvature)
        if not 0.0 <= self.thrust_min_n <= self.thrust_max_n:
            raise Px4Error(
                "thrust_min_n", f"in [0, thrust_max_n = {self.thrust_max_n}]", self.thrust_min_n
            )

    @classmethod
    def from_spec(
        cls,
        sub_uav,
        gravity_mps2: float,
        hover_throttle: float | None = None,
        hover_thrust_n: float | None = None,
    ) -> ThrustMap:
        """Map of one :class:`iap.scenario.schema.SubUavSpec` (see the module docstring).

        ``hover_throttle``: PX4's normalised hover thrust of this sub-UAV flying alone;
        ``hover_thrust_n``: the thrust at that point (default its weight m_i g).
        """
        t_max = float(sub_uav.thrust_max_n)
        t_min = float(sub_uav.thrust_min_n)
        if hover_throttle is None:
            return cls(t_max, 0.0, t_min)
        t_h = float(hover_throttle)
        if not 0.0 < t_h < 1.0:
            raise Px4Error("hover_throttle", "a normalised thrust in (0, 1)", hover_throttle)
        T_h = float(sub_uav.mass_kg * gravity_mps2 if hover_thrust_n is None else hover_thrust_n)
        if not 0.0 < T_h < t_max:
            raise Px4Error(
                "hover thrust", f"a thrust in (0, thrust_max_n = {t_max}) N", hover_thrust_n
            )
        k = (t_h - T_h / t_max) / (t_h * (1.0 - t_h))
        if not -1.0 <= k <= 1.0:
            raise Px4Error(
                "hover_throttle",
                f"a hover point that gives a monotone map (|k| <= 1) with T_h = {T_h:.3g} N "
                f"and thrust_max_n = {t_max:.3g} N, i.e. t_h in "
                f"[{_t_of_r(T_h / t_max, -1.0):.3f}, {_t_of_r(T_h / t_max, 1.0):.3f}]",
                f"{t_h} (k = {k:.3f})",
            )
        return cls(t_max, k, t_min)

    def clip_n(self, thrust_n) -> np.ndarray:
        """The commanded thrust clipped to [thrust_min_n, thrust_max_n] (N)."""
        return np.clip(np.asarray(thrust_n, dtype=float), self.thrust_min_n, self.thrust_max_n)

    def normalised(self, thrust_n) -> np.ndarray:
        """t(T) in [0, 1] for a thrust in N (clipped to the sub-UAV's range first)."""
        return _t_of_r(self.clip_n(thrust_n) / self.thrust_max_n, self.curvature)

    def thrust_n(self, normalised) -> np.ndarray:
        """T(t) in N: the forward model, t clipped to [0, 1]."""
        t = np.clip(np.asarray(normalised, dtype=float), 0.0, 1.0)
        k = self.curvature
        return self.thrust_max_n * (k * t * t + (1.0 - k) * t)

    @staticmethod
    def thrust_body(normalised: float) -> tuple[float, float, float]:
        """PX4's multicopter body-frame thrust setpoint (FRD) for a collective t."""
        return (0.0, 0.0, -float(normalised))


def _t_of_r(r, k: float) -> np.ndarray:
    """Root in [0, 1] of k t^2 + (1 - k) t = r for r in [0, 1] (no cancellation)."""
    r = np.clip(np.asarray(r, dtype=float), 0.0, 1.0)
    denom = (1.0 - k) + np.sqrt((1.0 - k) ** 2 + 4.0 * k * r)  # 0 only at r = 0, k = 1
    return np.divide(2.0 * r, denom, out=np.zeros_like(r), where=denom > 0.0)
