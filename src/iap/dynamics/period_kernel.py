"""Compiled (numba) outer period: the sub-UAVs' attitude loops and the plant, chunk by chunk.

Between two outer steps, with setpoints that reach the sub-UAVs at once and held
(:class:`iap.sim.link.IdealLink`), nothing the plant sees depends on Python: the
simulation loop (:mod:`iap.sim.loop`) hands one outer period to :func:`advance_period`
instead of stepping it chunk by chunk. Per chunk (the loop instants, every
``gcd(outer, inner)`` physics steps), in the per-chunk path's order:

- at inner instants, each sub-UAV's attitude torque from its state and its commanded
  attitude (:func:`attitude_torque_into`, the geometric law of
  :class:`iap.control.sub_uav_attitude.SubUavAttitudeController`, same arithmetic and
  clip: the sub-UAV's onboard loop, simulated with the plant), held until the next one;
- that chunk's physics steps (:func:`iap.dynamics.kernel._step_into`, RKMK4) with the
  chunk's disturbance row and the period's thrust targets.

It also returns what the Python side reads at every loop instant: the state at each
chunk start (thrust telemetry for the motor-fault detector, attitudes for the motion
residual) and whether a joint limit was in contact there. Same operations in the same
order as the per-chunk path, so the results are bit-identical.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from iap.dynamics.kernel import _alloc_work, _step_into, contact_torques, mtm3

#: The sub-UAV attitude law's constants: J (n, 3, 3) inertia kg m^2, k_R (1/s^2) and
#: k_w (1/s) per unit inertia, torque_max (n,) N m per body axis.
AttitudeParams = namedtuple("AttitudeParams", "J k_R k_w torque_max")


@njit(cache=True)
def _clip(v, lo, hi):
    """min(max(v, lo), hi) as np.clip computes it (NaN stays NaN)."""
    if v < lo:
        return lo
    if v > hi:
        return hi
    return v


@njit(cache=True)
def attitude_torque_into(R, x, n, a, R_cmd, out, E):
    """out (n, 3) = each sub-UAV's body torque (N m) towards its commanded attitude.

    R: (n + 1, 3, 3) the plant's rotations (R[i + 1] sub-UAV i, world from body); x: the
    plant's Euclidean state (w_i, own body, rad/s); a: :data:`AttitudeParams`; R_cmd:
    (n, 3, 3) commanded attitudes, world from body; E: 3x3 scratch. Lee et al.'s law
    e_R = (R_d^T R - R^T R_d)^vee / 2, tau = J (-k_R e_R - k_w w) + w x J w, clipped per
    axis: the arithmetic of :meth:`SubUavAttitudeController.torque`, sum for sum (R_d^T R
    as its einsum sums it, left to right; J v as its other einsum does, see below), so
    the torques are bit-identical (tests/test_compiled_period.py checks it).
    """
    nk_R = -a.k_R
    k_w = a.k_w
    for i in range(n):
        mtm3(R_cmd[i], R[i + 1], E)  # E <- R_d^T R
        j = 9 + 3 * i
        w0, w1, w2 = x[j], x[j + 1], x[j + 2]
        e0 = 0.5 * (E[2, 1] - E[1, 2])
        e1 = 0.5 * (E[0, 2] - E[2, 0])
        e2 = 0.5 * (E[1, 0] - E[0, 1])
        v0 = nk_R * e0 - k_w * w0
        v1 = nk_R * e1 - k_w * w1
        v2 = nk_R * e2 - k_w * w2
        J = a.J[i]
        # J v sums as numpy's einsum "nij,nj->ni" does (two lanes: (p0 + p2) + p1)
        Jw0 = (J[0, 0] * w0 + J[0, 2] * w2) + J[0, 1] * w1
        Jw1 = (J[1, 0] * w0 + J[1, 2] * w2) + J[1, 1] * w1
        Jw2 = (J[2, 0] * w0 + J[2, 2] * w2) + J[2, 1] * w1
        t0 = ((J[0, 0] * v0 + J[0, 2] * v2) + J[0, 1] * v1) + (w1 * Jw2 - w2 * Jw1)
        t1 = ((J[1, 0] * v0 + J[1, 2] * v2) + J[1, 1] * v1) + (w2 * Jw0 - w0 * Jw2)
        t2 = ((J[2, 0] * v0 + J[2, 2] * v2) + J[2, 1] * v1) + (w0 * Jw1 - w1 * Jw0)
        tm = a.torque_max[i]
        out[i, 0] = _clip(t0, -tm, tm)
        out[i, 1] = _clip(t1, -tm, tm)
        out[i, 2] = _clip(t2, -tm, tm)


@njit(cache=True)
def _in_contact(R, x, n, p, tau_c):
    """True when any joint limit pushes at this state (contact_torques not all zero)."""
    contact_torques(R, x, n, p.cone_rad, p.k_limit, p.c_limit, tau_c)
    for i in range(n):
        for r in range(3):
            if tau_c[i, r] != 0.0:
                return True
    return False


@njit(cache=True)
def _chunk_into(R, x, n, p, torque, dist, T_target, dt, n_steps, work, Rs, xs, R_out, x_out):
    """n_steps (>= 1) RKMK4 steps from (R, x) with the inputs held, into (R_out, x_out);
    Rs, xs: scratch state."""
    _step_into(R, x, n, p, torque, dist, T_target, dt, work, R_out, x_out)
    for _ in range(1, n_steps):
        Rs[:] = R_out
        xs[:] = x_out
        _step_into(Rs, xs, n, p, torque, dist, T_target, dt, work, R_out, x_out)


@njit(cache=True)
def advance_period(
    R, x, n, p, a, R_cmd, T_target, has_lag, torque_on, sub_torque, dist, steps, inner_due, dt
):
    """One outer period of the plant with its sub-UAVs' attitude loops, chunk by chunk.

    R, x: the plant's state at the period's start (not modified); p: the plant's
    KernelParams; a: :data:`AttitudeParams`; R_cmd: (n, 3, 3) delivered attitudes;
    T_target: (n,) thrust targets (N, saturated, failed motors' overrides in);
    has_lag: (n,) bool, False: that thrust follows its target at once; torque_on: (n,)
    bool, False: that attitude torque is lost; sub_torque: (n, 3) the torque held from
    the last inner instant (N m, body); dist: (c, 6) each chunk's disturbance (MP body,
    N and N m); steps: (c,) physics steps per chunk; inner_due: (c,) bool, an inner
    instant at the chunk's start; dt: physics step (s).

    Returns (R_hist (c + 1, n + 1, 3, 3), x_hist (c + 1, k), contact (c,) bool, held
    (n, 3)): the state at every chunk start and at the end, whether a joint limit was in
    contact at each chunk start, the torque held at the end.
    """
    c = steps.shape[0]
    m = R.shape[0]
    k = x.shape[0]
    work = _alloc_work(m, k, n)
    R_hist = np.empty((c + 1, m, 3, 3))
    x_hist = np.empty((c + 1, k))
    contact = np.zeros(c, dtype=np.bool_)
    held = sub_torque.copy()
    torque = np.empty((n, 3))
    tau_c = np.empty((n, 3))
    E = np.empty((3, 3))
    Rs = np.empty((m, 3, 3))
    xs = np.empty(k)
    x_in = np.empty(k)
    R_hist[0] = R
    x_hist[0] = x
    jT = 9 + 3 * n
    for s in range(c):
        Rc, xc = R_hist[s], x_hist[s]
        contact[s] = _in_contact(Rc, xc, n, p, tau_c)
        if inner_due[s]:
            attitude_torque_into(Rc, xc, n, a, R_cmd, held, E)
        for i in range(n):
            for r in range(3):
                torque[i, r] = held[i, r] if torque_on[i] else 0.0
        x_in[:] = xc
        for i in range(n):
            if not has_lag[i]:  # no lag: the thrust is its target (FullPlant.advance)
                x_in[jT + i] = T_target[i]
        _chunk_into(
            Rc,
            x_in,
            n,
            p,
            torque,
            dist[s],
            T_target,
            dt,
            steps[s],
            work,
            Rs,
            xs,
            R_hist[s + 1],
            x_hist[s + 1],
        )
    return R_hist, x_hist, contact, held
