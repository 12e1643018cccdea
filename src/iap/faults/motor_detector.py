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

from dataclasses import dataclass

import numpy as np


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
            lag = self.tau_s > 0  # no lag: the thrust is the setpoint
            e = np.where(lag, np.exp(-h / np.where(lag, self.tau_s, 1.0)), 0.0)
            self.expected_n = self._setpoint + (self.expected_n - self._setpoint) * e
            if self.compare:
                new = self._compare(t_s, h, meas, ignore)
        self._t = t_s
        self._setpoint = np.clip(np.asarray(thrust_setpoint_n, dtype=float), self.t_min, self.t_max)
        return new

    def _compare(self, t_s, h, meas, ignore) -> list[MotorFaultDetection]:
        r = meas - self.expected_n
        thr = self.cfg.thrust_residual_n + self.cfg.thrust_residual_fraction * np.abs(
            self.expected_n
        )
        ratio = np.abs(r) / thr
        over = ratio > 1.0
        release = ratio < self.cfg.release_fraction
        self._over_s = np.where(over, self._over_s + h, np.where(release, 0.0, self._over_s))
        skip = self._failed.copy()
        skip[list(ignore)] = True
        self.peak_ratio = np.where(skip, self.peak_ratio, np.maximum(self.peak_ratio, ratio))
        self.peak_over_s = np.where(
            skip, self.peak_over_s, np.maximum(self.peak_over_s, self._over_s)
        )
        new = []
        for i in np.flatnonzero(~skip & (self._over_s >= self.cfg.persistence_s - 1e-9)):
            d = MotorFaultDetection(
                int(i),
                float(t_s),
                float(meas[i]),
                float(self.expected_n[i]),
                "thrust_lost" if meas[i] < LOST_BELOW_N else "thrust_stuck",
            )
            self._failed[i] = True
            self.detections.append(d)
            new.append(d)
        return new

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
