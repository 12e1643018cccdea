"""Motor-fault detection from the platform's own motion (no thrust telemetry).

For when the sub-UAVs do not report their thrust (``[fault_detection] source =
"motion"``, or "both"). Over each outer period T, the wrench the platform really felt
is read from its measured motion (eqs. 1-2, the reduced model the controllers use):

    F_meas = m_t ((v_k - v_k-1) / T - g e3)                  (world)
    tau_meas = M_t (w_k - w_k-1) / T + w_m x M_t w_m           (body, w_m the mean rate)

and compared with the wrench the sub-UAVs should have applied: each one's expected
thrust (its setpoint through the known motor lag, :class:`MotorFaultDetector`) along
its measured thrust axis (attitude telemetry), u_exp = sum_i B_i (-T_exp,i d_i),
averaged over the period (trapezoid over the loop instants). A sub-UAV i whose
thrust falls short by delta_i changes the residual du = u_meas - u_exp by
delta_i b_i, b_i = B_i d_i (body frame: d_i its thrust axis in the MP frame). Isolation
by least squares over those columns: for each i, delta_i = b_i . du / |b_i|^2 and the
fit's remainder rho_i = |du - delta_i b_i|; the candidate is the i with the smallest
rho_i. It counts as over the threshold when |delta_i| exceeds the thrust threshold
of :mod:`iap.faults.motor_detector` (the same thresholds) AND the fit explains the
residual (rho_i <= ISOLATION_RATIO |du|): a disturbance, a mass or thrust-gain error
spreads over every column and is not one sub-UAV's. Persistence and hysteresis as in
the telemetry detector, per outer period.

What it cannot tell: an unmodelled disturbance shaped like one sub-UAV's column
(a force along its thrust axis with the matching torque) larger than the threshold.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from iap.faults.motor_detector import LOST_BELOW_N, MotorFaultDetection

if TYPE_CHECKING:
    from iap.model.platform import PlatformModel
    from iap.scenario.schema import FaultDetection

#: The one-sub-UAV fit must leave at most this share of the residual unexplained.
ISOLATION_RATIO = 0.3


class MotionResidual:
    """``model``: the controller side's platform model; ``cfg``: [fault_detection]."""

    def __init__(self, model: PlatformModel, cfg: FaultDetection) -> None:
        self.cfg, self.model, self.n = cfg, model, model.n
        self.m = model.mass_total_kg
        self.g = model.gravity_mps2
        self.M = model.inertia_total_kgm2
        self.B = model.allocation_matrix
        self._acc: list[tuple[float, np.ndarray, np.ndarray]] = []  # (t, u_exp, T_exp)
        self._last = None  # (t, v, w) at the previous outer step
        self._over_s = np.zeros(self.n)
        self._failed = np.zeros(self.n, dtype=bool)
        self.detections: list[MotorFaultDetection] = []
        self.peak_ratio = np.zeros(self.n)  # largest |delta| / threshold while isolated
        self.peak_over_s = np.zeros(self.n)
        self.peak_residual = 0.0  # largest |du| seen (N, N m)

    def expected_wrench(self, R0, R_sub, thrust_expected_n) -> np.ndarray:
        """u_exp (body) from the expected thrusts along the measured thrust axes."""
        d = np.einsum("ij,njk->nik", R0.T, R_sub)[:, :, 2]  # thrust axes in the MP frame
        f = -np.asarray(thrust_expected_n)[:, None] * d
        return self.B @ f.ravel()

    def sample(self, t_s: float, R0, R_sub, thrust_expected_n) -> None:
        """Every loop instant: the expected wrench now (for the period's mean)."""
        T = np.array(thrust_expected_n, dtype=float)  # kept: the detector updates its own
        self._acc.append((t_s, self.expected_wrench(R0, R_sub, T), T))

    def update(self, t_s: float, v_mps, w_radps, R0, R_sub, ignore=()) -> list[MotorFaultDetection]:
        """Every outer step, after :meth:`sample` at this instant: COM velocity (world),
        body rate, the MP's and the sub-UAVs' attitudes (world from body)."""
        v, w = np.asarray(v_mps, float), np.asarray(w_radps, float)
        new: list[MotorFaultDetection] = []
        if self._last is not None and len(self._acc) >= 2 and t_s > self._last[0]:
            t0, v0, w0, R_prev = self._last
            h = t_s - t0
            ts = np.array([a[0] for a in self._acc])
            us = np.array([a[1] for a in self._acc])
            dt = np.diff(ts)[:, None]  # trapezoid mean over the period
            u_exp = np.sum(0.5 * (us[1:] + us[:-1]) * dt, axis=0) / (ts[-1] - ts[0])
            T_exp = self._acc[-1][2]
            R_mid = R0 if R_prev is None else R_prev
            F_meas_world = self.m * ((v - v0) / h - self.g * np.array([0.0, 0.0, 1.0]))
            F_meas = 0.5 * (R0.T + R_mid.T) @ F_meas_world
            w_m = 0.5 * (w + w0)
            tau_meas = self.M @ ((w - w0) / h) + np.cross(w_m, self.M @ w_m)
            du = np.concatenate([F_meas, tau_meas]) - u_exp
            self.peak_residual = max(self.peak_residual, float(np.linalg.norm(du)))
            axes = np.einsum("ij,njk->nik", R0.T, R_sub)[:, :, 2]  # thrust axes, MP frame
            new = self._isolate(t_s, h, du, axes, T_exp, ignore)
        self._last = (t_s, v.copy(), w.copy(), np.array(R0, dtype=float))
        self._acc = self._acc[-1:]  # this instant starts the next period
        return new

    def _isolate(self, t_s, h, du, axes, T_exp, ignore) -> list[MotorFaultDetection]:
        skip = self._failed.copy()
        skip[list(ignore)] = True
        delta = np.zeros(self.n)
        rho = np.full(self.n, np.inf)
        for i in np.flatnonzero(~skip):
            b = self.B[:, 3 * i : 3 * i + 3] @ axes[i]
            bb = float(b @ b)
            if bb <= 1e-12:
                continue
            delta[i] = float(b @ du) / bb
            rho[i] = float(np.linalg.norm(du - delta[i] * b))
        thr = self.cfg.thrust_residual_n + self.cfg.thrust_residual_fraction * np.abs(T_exp)
        ratio = np.abs(delta) / thr
        best = int(np.argmin(rho)) if np.isfinite(rho).any() else -1
        isolated = np.zeros(self.n, dtype=bool)
        norm = float(np.linalg.norm(du))
        if best >= 0 and rho[best] <= ISOLATION_RATIO * max(norm, 1e-12):
            isolated[best] = True
        over = isolated & (ratio > 1.0)
        release = ~isolated | (ratio < self.cfg.release_fraction)
        self._over_s = np.where(over, self._over_s + h, np.where(release, 0.0, self._over_s))
        shown = np.where(isolated & ~skip, ratio, 0.0)
        self.peak_ratio = np.maximum(self.peak_ratio, shown)
        self.peak_over_s = np.where(
            skip, self.peak_over_s, np.maximum(self.peak_over_s, self._over_s)
        )
        new = []
        for i in np.flatnonzero(~skip & (self._over_s >= self.cfg.persistence_s - 1e-9)):
            T_left = float(T_exp[i] - delta[i])  # what it seems to push
            d = MotorFaultDetection(
                int(i),
                float(t_s),
                T_left,
                float(T_exp[i]),
                "thrust_lost" if T_left < LOST_BELOW_N else "thrust_stuck",
            )
            self._failed[i] = True
            self.detections.append(d)
            new.append(d)
        return new

    def summary(self) -> dict:
        return {
            "isolation_ratio": ISOLATION_RATIO,
            "detected": [
                {"sub_uav": d.index + 1, "t_s": d.t_s, "kind": d.kind} for d in self.detections
            ],
            "peak_shortfall_over_threshold": self.peak_ratio.tolist(),
            "peak_time_over_threshold_s": self.peak_over_s.tolist(),
            "peak_residual_norm": self.peak_residual,
        }
