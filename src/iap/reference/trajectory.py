"""The scenario's target as a reference source: constant, waypoints or a figure-eight.

A constant target (no ``[target.trajectory]``) has exactly zero derivatives. A
trajectory (waypoints or a figure-eight, see the scenario's ``TargetTrajectory``) gives
the MP centre's pose (p(t), R(t)), world NED and world from body FRD; the controllers
track the system's centre of mass, at p + R w_c (w_c in the MP body frame, m), so
velocity, acceleration, body rate and its derivative are taken of that point by central
differences (step 1e-4 s; errors ~1e-7 of the values here).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

from iap.model.types import FloatArray
from iap.reference.base import Reference, ReferenceSource
from iap.so3 import exp_so3, matrix_from_rotvec, vee

if TYPE_CHECKING:
    from iap.scenario.schema import Scenario, TargetTrajectory, Waypoint

_H = 1e-4  # s, finite-difference step


def reference_from_scenario(scenario: Scenario, com_in_mp_m: npt.ArrayLike) -> ReferenceSource:
    """The scenario's ``[target]`` (with its ``[target.trajectory]``, if any) as a
    source of the COM reference; ``com_in_mp_m``: w_c, the system's COM in the MP body
    frame (m). The one place the scenario's target is turned into a reference."""
    tgt = scenario.target
    p0 = np.array(tgt.position_m, dtype=float)
    R0 = matrix_from_rotvec(tgt.attitude_rotvec_rad)
    w_c = np.asarray(com_in_mp_m, dtype=float)
    spec = tgt.trajectory
    if spec is None:
        return Constant(Reference(p_m=p0 + R0 @ w_c, R=R0))
    if spec.kind == "waypoints":
        return Waypoints(p0, R0, w_c, spec.waypoints)
    return FigureEight(p0, R0, w_c, spec)


class Constant:
    """One reference for every t."""

    is_constant = True

    def __init__(self, ref: Reference) -> None:
        self.ref = ref

    def at(self, t_s: float) -> Reference:
        return self.ref

    def preview(self, t_s: float, ahead_s: Sequence[float]) -> list[Reference]:
        return [self.ref] * len(ahead_s)


class _MovingTarget:
    """An MP-centre pose ``pose(t)`` (subclasses) around (p0, R0); ``at(t)`` the COM
    reference with derivatives."""

    is_constant = False

    def __init__(self, p0: FloatArray, R0: FloatArray, com_in_mp_m: FloatArray) -> None:
        self.p0, self.R0, self.w_c = p0, R0, com_in_mp_m
        self._memo: dict[int, Reference] = {}

    def pose(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """(p, R) of the MP centre at t_s: world NED position (m), world-from-body attitude."""
        raise NotImplementedError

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

    def preview(self, t_s: float, ahead_s: Sequence[float]) -> list[Reference]:
        return [self.at(t_s + a) for a in ahead_s]

    def _com(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        p, R = self.pose(t_s)
        return p + R @ self.w_c, R

    def _body_rate(self, t_s: float) -> FloatArray:
        R_m, R_p = self.pose(t_s - _H)[1], self.pose(t_s + _H)[1]
        R = self.pose(t_s)[1]
        w: FloatArray = vee(R.T @ (R_p - R_m)) / (2 * _H)
        return w

    def _at(self, t_s: float) -> Reference:
        c, R = self._com(t_s)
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


class Waypoints(_MovingTarget):
    """Position by a clamped cubic spline through the waypoints' offsets from p0,
    attitude R0 exp(rotvec^) by a rotation spline; held before the first and after the
    last. ``waypoints``: items with t_s (s), position_m (m, NED), attitude_rotvec_rad."""

    def __init__(
        self,
        p0: FloatArray,
        R0: FloatArray,
        com_in_mp_m: FloatArray,
        waypoints: Sequence[Waypoint],
    ) -> None:
        super().__init__(p0, R0, com_in_mp_m)
        t = np.array([w.t_s for w in waypoints])
        self._t_span = (t[0], t[-1])
        self._pos = CubicSpline(t, np.array([w.position_m for w in waypoints]), bc_type="clamped")
        rots = Rotation.from_matrix(
            np.array([R0 @ matrix_from_rotvec(w.attitude_rotvec_rad) for w in waypoints])
        )
        self._rot = RotationSpline(t, rots)

    def pose(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        tc = min(max(t_s, self._t_span[0]), self._t_span[1])
        return self.p0 + self._pos(tc), self._rot(tc).as_matrix()


class FigureEight(_MovingTarget):
    """A horizontal lemniscate of Gerono around p0 and an attitude schedule on R0,
    amplitudes ramped in (quintic) over ramp_s. ``spec``: amplitude_m (m), period_s,
    attitude_amplitude_deg, attitude_period_s (s), ramp_s (s) -- the scenario's
    ``[target.trajectory]`` of kind figure_eight."""

    def __init__(
        self, p0: FloatArray, R0: FloatArray, com_in_mp_m: FloatArray, spec: TargetTrajectory
    ) -> None:
        super().__init__(p0, R0, com_in_mp_m)
        self.spec = spec

    def pose(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        sp = self.spec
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


def _quintic_ramp(t: float, ramp_s: float) -> float:
    """s(t) rising smoothly from 0 to 1 over ramp_s (zero slope and curvature at ends)."""
    if ramp_s <= 0 or t >= ramp_s:
        return 1.0
    x = max(t, 0.0) / ramp_s
    return x**3 * (10 - 15 * x + 6 * x * x)
