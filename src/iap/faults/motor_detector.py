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

import functools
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
        self.detections: list[MotorFaultDetection] = []
        self._failed = np.zeros(self.n, dtype=bool)
        self._due = np.zeros(self.n, dtype=bool)
        self._thrust_range = np.array([self.t_min, self.t_max])
        # rows: the time over the threshold (s), then the two margins (peak_ratio,
        # peak_over_s)
        self._state = np.zeros((3, self.n))
        self._limits = np.array(  # the kernel's thresholds, in its order
            [
                cfg.thrust_residual_n,
                cfg.thrust_residual_fraction,
                cfg.release_fraction,
                cfg.persistence_s - 1e-9,
            ]
        )
        compile_kernel()  # now, not at the first loop instant

    @property
    def peak_ratio(self) -> np.ndarray:
        """Largest |r| / threshold of each sub-UAV while not failed (the margin to a
        false alarm; > 1 only for as long as the persistence allows)."""
        return self._state[1]

    @property
    def peak_over_s(self) -> np.ndarray:
        """Longest time over the threshold of each sub-UAV while not failed (s)."""
        return self._state[2]

    def update(
        self, t_s: float, thrust_measured_n, thrust_setpoint_n, ignore=()
    ) -> list[MotorFaultDetection]:
        """One loop instant: compare the measurement at ``t_s`` with the model, then
        hold ``thrust_setpoint_n`` until the next call. ``ignore``: sub-UAV indices not
        checked (already excluded for another reason). Returns the new detections."""
        meas = np.asarray(thrust_measured_n, dtype=float)
        sp = np.asarray(thrust_setpoint_n, dtype=float)
        if self._t is None:  # start from the measurement (the trim)
            self.expected_n = meas.copy()
            self._t = t_s
            np.clip(sp, self.t_min, self.t_max, out=self._setpoint)
            return []
        skip = self._failed
        if len(ignore):
            skip = skip.copy()
            skip[list(ignore)] = True
        n_due = _detector_step(
            self._state,
            self.expected_n,
            self._setpoint,
            self.tau_s,
            self._thrust_range,
            self._limits,
            meas,
            sp,
            skip,
            t_s - self._t,
            self.compare,
            self._due,
        )
        self._t = t_s
        if n_due == 0:
            return []
        return [self._declare(int(i), t_s, meas) for i in np.flatnonzero(self._due)]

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


@functools.cache
def compile_kernel() -> None:
    """Compile (or load from numba's cache) :func:`_detector_step` once per process,
    for the array types :meth:`MotorFaultDetector.update` passes: one instant on
    scratch arrays."""
    v, flags = np.zeros(1), np.zeros(1, dtype=bool)
    _detector_step(
        np.zeros((3, 1)), v, v, v, np.zeros((2, 1)), np.ones(4), v, v, flags, 0.0, True, flags
    )


@njit(cache=True)
def _detector_step(
    state,
    expected,
    setpoint,
    tau,
    thrust_range,
    limits,
    meas,
    new_setpoint,
    skip,
    h,
    compare,
    due,
):
    """One instant of :meth:`MotorFaultDetector.update`, in place.

    The expected thrusts advanced by h (s) through the lag (exact for the held
    ``setpoint``); then (``compare``) the residual's persistence with hysteresis
    (``state[0]``, s) and the margins (``state[1:]``) of the sub-UAVs not in ``skip``;
    then ``new_setpoint`` held, clipped to ``thrust_range`` (rows min, max; N) as np.clip
    clips. ``limits``: thrust_residual_n, thrust_residual_fraction, release_fraction and
    the persistence (s). ``due`` (n,) bool, out: whose persistence is reached now (not in
    ``skip``; the caller declares them). Returns how many."""
    thr_abs, thr_frac, release, persistence = limits[0], limits[1], limits[2], limits[3]
    n_due = 0
    for i in range(expected.shape[0]):
        e = math.exp(-h / tau[i]) if tau[i] > 0 else 0.0  # no lag: the setpoint at once
        expected[i] = setpoint[i] + (expected[i] - setpoint[i]) * e
        sp = new_setpoint[i]  # NaN stays NaN, as in np.clip
        if sp < thrust_range[0, i]:
            sp = thrust_range[0, i]
        if sp > thrust_range[1, i]:
            sp = thrust_range[1, i]
        setpoint[i] = sp
        due[i] = False
        if not compare:
            continue
        ratio = abs(meas[i] - expected[i]) / (thr_abs + thr_frac * abs(expected[i]))
        if ratio > 1.0:
            state[0, i] += h
        elif ratio < release:
            state[0, i] = 0.0
        if skip[i]:
            continue
        state[1, i] = _nan_max(state[1, i], ratio)
        state[2, i] = _nan_max(state[2, i], state[0, i])
        if state[0, i] >= persistence:
            due[i] = True
            n_due += 1
    return n_due


@njit(cache=True)
def _nan_max(a, b):
    """np.maximum of two floats: NaN if either is NaN."""
    if math.isnan(a) or math.isnan(b):
        return math.nan
    return a if a >= b else b
