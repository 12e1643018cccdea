"""The scenario's target as a function of time: pose and derivatives for the controllers.

A constant target (no ``[target.trajectory]``) has exactly zero derivatives. A
trajectory (waypoints or a figure-eight, see ``TargetTrajectory``) gives the MP
centre's pose (p(t), R(t)); the controllers track the system's centre of mass, at
p + R w_c, so velocity, acceleration, body rate and its derivative are taken of that
point by central differences (step 1e-4 s; errors ~1e-7 of the values here).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

from iap.control.base import Reference
from iap.so3 import exp_so3, matrix_from_rotvec, vee

_H = 1e-4  # s, finite-difference step


def _quintic_ramp(t: float, ramp_s: float) -> float:
    """s(t) rising smoothly from 0 to 1 over ramp_s (zero slope and curvature at ends)."""
    if ramp_s <= 0 or t >= ramp_s:
        return 1.0
    x = max(t, 0.0) / ramp_s
    return x**3 * (10 - 15 * x + 6 * x * x)


class ReferenceTrajectory:
    """``pose(t)`` of the MP centre; ``at(t)`` the COM reference with derivatives."""

    def __init__(self, scenario, com_in_mp_m: np.ndarray):
        tgt = scenario.target
        self.p0 = np.array(tgt.position_m, dtype=float)
        self.R0 = matrix_from_rotvec(tgt.attitude_rotvec_rad)
        self.w_c = np.asarray(com_in_mp_m, dtype=float)
        self.spec = tgt.trajectory
        self.is_constant = self.spec is None
        self._memo: dict[int, Reference] = {}
        if self.spec is not None and self.spec.kind == "waypoints":
            wps = self.spec.waypoints
            t = np.array([w.t_s for w in wps])
            self._t_span = (t[0], t[-1])
            self._pos = CubicSpline(t, np.array([w.position_m for w in wps]), bc_type="clamped")
            rots = Rotation.from_matrix(
                np.array([self.R0 @ matrix_from_rotvec(w.attitude_rotvec_rad) for w in wps])
            )
            self._rot = RotationSpline(t, rots)

    def pose(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(p, R) of the MP centre at t_s: world NED position, world-from-body attitude."""
        sp = self.spec
        if sp is None:
            return self.p0, self.R0
        if sp.kind == "waypoints":
            tc = min(max(t_s, self._t_span[0]), self._t_span[1])
            return self.p0 + self._pos(tc), self._rot(tc).as_matrix()
        s = _quintic_ramp(t_s, sp.ramp_s)
        w = 2 * math.pi / sp.period_s
        ax, ay = sp.amplitude_m
        p = self.p0 + s * np.array([ax * math.sin(w * t_s), ay * math.sin(2 * w * t_s), 0.0])
        R = self.R0
        for axis, amp_deg, period in zip(
            np.eye(3), sp.attitude_amplitude_deg, sp.attitude_period_s, strict=True
        ):
            angle = s * math.radians(amp_deg) * math.sin(2 * math.pi * t_s / period)
            R = R @ exp_so3(angle * axis)
        return p, R

    def _com(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        p, R = self.pose(t_s)
        return p + R @ self.w_c, R

    def _body_rate(self, t_s: float) -> np.ndarray:
        R_m, R_p = self.pose(t_s - _H)[1], self.pose(t_s + _H)[1]
        R = self.pose(t_s)[1]
        return vee(R.T @ (R_p - R_m)) / (2 * _H)

    def at(self, t_s: float) -> Reference:
        """The COM reference (p, R, v, a, body rate, its derivative) at t_s.

        Memoised on t_s rounded to 1 us: an MPC asks for every horizon node at several
        consecutive steps."""
        key = round(t_s * 1e6)
        ref = self._memo.get(key)
        if ref is None:
            if len(self._memo) > 20000:
                self._memo.clear()
            ref = self._memo[key] = self._at(t_s)
        return ref

    def _at(self, t_s: float) -> Reference:
        c, R = self._com(t_s)
        if self.is_constant:
            return Reference(p_m=c, R=R)
        cm, cp = self._com(t_s - _H)[0], self._com(t_s + _H)[0]
        w_m, w_p = self._body_rate(t_s - _H), self._body_rate(t_s + _H)
        return Reference(
            p_m=c,
            R=R,
            v_mps=(cp - cm) / (2 * _H),
            a_mps2=(cp - 2 * c + cm) / (_H * _H),
            w_radps=self._body_rate(t_s),
            dw_radps2=(w_p - w_m) / (2 * _H),
        )

    def samples(self, duration_s: float, n: int = 400) -> list[Reference]:
        """References at n instants over [0, duration_s] (for terminal-set bounds)."""
        if self.is_constant:
            return [self.at(0.0)]
        return [self.at(t) for t in np.linspace(0.0, duration_s, n)]
