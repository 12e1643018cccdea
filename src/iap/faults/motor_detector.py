"""Motor-fault detection from telemetry: measured thrust against the known motor model.

Each sub-UAV reports its thrust (telemetry: rotor speed through its thrust map; in
the simulation the plant's thrust state, the same number the bus's TELEMETRY frame
carries). What it should produce is known on the controller side: the thrust setpoint
it applies, saturated to [thrust_min_n, thrust_max_n], through the first-order motor
lag of time constant tau (exact for a setpoint held between loop instants):

    T_exp(t + h) = T_sp + (T_exp(t) - T_sp) exp(-h / tau)

The residual r_i = T_meas,i - T_exp,i is compared with the threshold

    thr_i = thrust_residual_n + thrust_residual_fraction |T_exp,i|

(the relative part covers an actuator-gain error: campaigns vary the plant's thrust
by +-10 % of the command, which the controller does not know). Persistence with
hysteresis: the time over the threshold grows while |r_i| > thr_i, is kept while
|r_i| is between release_fraction x thr_i and thr_i, and is reset below that; a
sub-UAV is declared failed when it reaches persistence_s. A declared fault is final
(a motor that failed once is not trusted again). The injected fault is never read
here: only setpoints and measurements.

What the detector cannot see: a motor stuck at the thrust it is commanded anyway
produces no residual until the command moves away from it (and until then it does no
harm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True)
class MotorFaultDetection:
    """A declared motor fault."""

    index: int  # sub-UAV index from 0
    t_s: float  # when it was declared
    thrust_measured_n: float  # its measured thrust then
    thrust_expected_n: float  # what its setpoint should have given
    kind: str  # "thrust_lost" (measured below LOST_BELOW_N) or "thrust_stuck"


#: A failed motor measured below this thrust (N) is called lost, else stuck.
LOST_BELOW_N = 1.0


class MotorFaultDetector:
    """``model``: the controller side's platform model; ``cfg``: [fault_detection]."""

    def __init__(self, model, cfg, compare: bool = True):
        """``compare``: False keeps only the expected thrusts (for the motion residual,
        when the thrust telemetry is not used)."""
        self.cfg, self.compare = cfg, compare
        self.n = model.n
        self.tau_s = np.asarray(model.motor_time_constant_s, dtype=float)
        self.t_min = np.asarray(model.thrust_min_n, dtype=float)
        self.t_max = np.asarray(model.thrust_max_n, dtype=float)
        self._t: float | None = None
        self.expected_n = np.zeros(self.n)
        self._setpoint = np.zeros(self.n)
        self._over_s = np.zeros(self.n)
        self.detections: list[MotorFaultDetection] = []
        self._failed = np.zeros(self.n, dtype=bool)
        # largest |r| / threshold of each sub-UAV while not failed (the margin to a false
        # alarm; > 1 only for as long as the persistence allows)
        self.peak_ratio = np.zeros(self.n)
        self.peak_over_s = np.zeros(self.n)

    def update(
        self, t_s: float, thrust_measured_n, thrust_setpoint_n, ignore=()
    ) -> list[MotorFaultDetection]:
        """One loop instant: compare the measurement at ``t_s`` with the model, then
        hold ``thrust_setpoint_n`` until the next call. ``ignore``: sub-UAV indices not
        checked (already excluded for another reason). Returns the new detections."""
        meas = np.asarray(thrust_measured_n, dtype=float)
        new: list[MotorFaultDetection] = []
        if self._t is None:  # start from the measurement (the trim)
            self.expected_n = meas.copy()
        else:
            h = t_s - self._t
            skip = self._failed.copy()
            skip[list(ignore)] = True
            c = self.cfg
            due = _detector_step(
                self.expected_n,
                self._setpoint,
                self._over_s,
                self.peak_ratio,
                self.peak_over_s,
                self.tau_s,
                meas,
                skip,
                h,
                self.compare,
                c.thrust_residual_n,
                c.thrust_residual_fraction,
                c.release_fraction,
                c.persistence_s - 1e-9,
            )
            new = [self._declare(int(i), t_s, meas) for i in np.flatnonzero(due)]
        self._t = t_s
        sp = np.asarray(thrust_setpoint_n, dtype=float)
        np.clip(sp, self.t_min, self.t_max, out=self._setpoint)
        return new

    def _declare(self, i: int, t_s: float, meas) -> MotorFaultDetection:
        d = MotorFaultDetection(
            i,
            float(t_s),
            float(meas[i]),
            float(self.expected_n[i]),
            "thrust_lost" if meas[i] < LOST_BELOW_N else "thrust_stuck",
        )
        self._failed[i] = True
        self.detections.append(d)
        return d

    def summary(self) -> dict:
        """summary.json "fault_detection": thresholds, detections, margins."""
        c = self.cfg
        return {
            "thrust_residual_n": c.thrust_residual_n,
            "thrust_residual_fraction": c.thrust_residual_fraction,
            "release_fraction": c.release_fraction,
            "persistence_s": c.persistence_s,
            "detected": [
                {
                    "sub_uav": d.index + 1,
                    "t_s": d.t_s,
                    "kind": d.kind,
                    "thrust_measured_n": d.thrust_measured_n,
                    "thrust_expected_n": d.thrust_expected_n,
                }
                for d in self.detections
            ],
            "peak_residual_over_threshold": self.peak_ratio.tolist(),
            "peak_time_over_threshold_s": self.peak_over_s.tolist(),
        }


@njit(cache=True)
def _detector_step(
    expected,
    setpoint,
    over_s,
    peak_ratio,
    peak_over_s,
    tau,
    meas,
    skip,
    h,
    compare,
    thr_abs,
    thr_frac,
    release,
    persistence,
):
    """One instant of :meth:`MotorFaultDetector.update`, in place: the expected thrusts
    advanced by h through the lag (exact for the held ``setpoint``), then (``compare``)
    the residual's persistence with hysteresis and the margins of the sub-UAVs not in
    ``skip``. Returns (n,) bool: the sub-UAVs whose persistence is reached now (not in
    ``skip``; the caller declares them)."""
    n = expected.shape[0]
    due = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        e = math.exp(-h / tau[i]) if tau[i] > 0 else 0.0  # no lag: the setpoint at once
        expected[i] = setpoint[i] + (expected[i] - setpoint[i]) * e
        if not compare:
            continue
        ratio = abs(meas[i] - expected[i]) / (thr_abs + thr_frac * abs(expected[i]))
        if ratio > 1.0:
            over_s[i] += h
        elif ratio < release:
            over_s[i] = 0.0
        if skip[i]:
            continue
        peak_ratio[i] = _nan_max(peak_ratio[i], ratio)
        peak_over_s[i] = _nan_max(peak_over_s[i], over_s[i])
        due[i] = over_s[i] >= persistence
    return due


@njit(cache=True)
def _nan_max(a, b):
    """np.maximum of two floats: NaN if either is NaN."""
    if math.isnan(a) or math.isnan(b):
        return math.nan
    return a if a >= b else b
