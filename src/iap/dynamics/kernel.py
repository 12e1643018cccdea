"""Compiled (numba) inner kernel of the full simulator: equations of motion + RKMK4 step.

The physics is the one documented in :mod:`iap.dynamics.full_plant`; this module holds
only its hot path, written with explicit scalar loops so numba can compile it to tight
code: every 3x3 product is spelled out (``mv3``, ``mtv3``, ``mm3``, ...) instead of
``@`` (which would call BLAS on 3x3 arrays), and all work arrays are allocated once per
:func:`rkmk4_advance` call, not per step or per stage. A numpy version spent ~0.75 ms
per 1 ms physics step on array overhead; the first numba version (``@`` and small
temporaries) ~30 us for 3 sub-UAVs; this one ~3 us (~4.5 us for 6).

Integrator: Runge-Kutta-Munthe-Kaas of order 4 on SO(3)^(n+1) x R^k. Rotations are
propagated as R <- R exp(theta^) with theta from classical RK4 applied to
theta' = Jr^-1(theta) omega_body; the truncated Jr^-1(theta) ~ I + theta^/2 +
theta^ theta^/12 keeps order 4 (Munthe-Kaas 1998: terms up to theta^(p-2) for order
p). Every update is a product of rotation matrices; round-off drift is removed each
step by one Newton step of the polar decomposition, R <- R (3 I - R^T R) / 2.
"""

from __future__ import annotations

import logging
from collections import namedtuple

import numpy as np
from numba import njit
from numba.core import event as numba_event

log = logging.getLogger(__name__)

KernelParams = namedtuple(
    "KernelParams",
    "m_t g k_limit c_limit cone_rad arm M_t M_t_inv M_i M_i_inv inv_tau",
)

# Below this angle Rodrigues' coefficients use their Taylor series (exact to double
# precision there: the first dropped term is ~ t^6 / 5040).
_SMALL_ANGLE_RAD = 1e-4


# ---- 3-vector / 3x3 helpers (write into preallocated outputs; no allocation) -----------
# Sums are evaluated left to right, (a0 b0 + a1 b1) + a2 b2, as a plain dot product.


@njit(cache=True)
def mv3(A, v, out):
    """out = A v (out must not alias v)."""
    for i in range(3):
        out[i] = A[i, 0] * v[0] + A[i, 1] * v[1] + A[i, 2] * v[2]


@njit(cache=True)
def mtv3(A, v, out):
    """out = A^T v (out must not alias v)."""
    for i in range(3):
        out[i] = A[0, i] * v[0] + A[1, i] * v[1] + A[2, i] * v[2]


@njit(cache=True)
def mm3(A, B, out):
    """out = A B (out must not alias A or B)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True)
def mtm3(A, B, out):
    """out = A^T B (out must not alias A or B)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[0, i] * B[0, j] + A[1, i] * B[1, j] + A[2, i] * B[2, j]


@njit(cache=True)
def _cross(a, b, out):
    """out = a x b (out must not alias a or b)."""
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@njit(cache=True)
def exp_so3_into(phi, out):
    """out = exp(phi^) by Rodrigues' formula (Taylor coefficients near the identity)."""
    t2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    if t2 < _SMALL_ANGLE_RAD * _SMALL_ANGLE_RAD:
        a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
    else:
        t = np.sqrt(t2)
        a = np.sin(t) / t
        b = (1.0 - np.cos(t)) / t2
    x, y, z = phi[0], phi[1], phi[2]
    # I + a K + b K^2, K = hat(phi); K^2 = phi phi^T - t2 I
    out[0, 0] = 1.0 + b * (x * x - t2)
    out[1, 1] = 1.0 + b * (y * y - t2)
    out[2, 2] = 1.0 + b * (z * z - t2)
    out[0, 1] = -a * z + b * x * y
    out[1, 0] = a * z + b * x * y
    out[0, 2] = a * y + b * x * z
    out[2, 0] = -a * y + b * x * z
    out[1, 2] = -a * x + b * y * z
    out[2, 1] = a * x + b * y * z


# ---- equations of motion ---------------------------------------------------------------


@njit(cache=True)
def contact_torques(R, x, n, cone_rad, k_limit, c_limit, tau_c):
    """Torque (MP frame) of each joint's cone limit on its sub-UAV; zero inside the cone.

    One-sided spring-damper about the swing axis e3 x d_i, d_i = R0^T R_i e3.
    """
    R0 = R[0]
    for i in range(n):
        Ri = R[i + 1]
        tau_c[i, 0] = 0.0
        tau_c[i, 1] = 0.0
        tau_c[i, 2] = 0.0
        # d = R0^T (R_i e3): sub-UAV i's thrust axis in the MP frame
        d0 = R0[0, 0] * Ri[0, 2] + R0[1, 0] * Ri[1, 2] + R0[2, 0] * Ri[2, 2]
        d1 = R0[0, 1] * Ri[0, 2] + R0[1, 1] * Ri[1, 2] + R0[2, 1] * Ri[2, 2]
        d2 = R0[0, 2] * Ri[0, 2] + R0[1, 2] * Ri[1, 2] + R0[2, 2] * Ri[2, 2]
        cos_a = min(1.0, max(-1.0, d2))
        pen = np.arccos(cos_a) - cone_rad[i]  # penetration past the cone half-angle
        if pen <= 0.0:
            continue
        # unit swing axis e3 x d = (-d1, d0, 0) / |.| (any horizontal axis if d = +-e3)
        ax0, ax1 = -d1, d0
        s = np.sqrt(ax0 * ax0 + ax1 * ax1)
        if s < 1e-12:
            ax0, ax1, s = 1.0, 0.0, 1.0
        ax0 /= s
        ax1 /= s
        # relative angular velocity in the MP frame: w_rel = R0^T R_i w_i - w0
        j = 9 + 3 * i
        wi0, wi1, wi2 = x[j], x[j + 1], x[j + 2]
        u0 = Ri[0, 0] * wi0 + Ri[0, 1] * wi1 + Ri[0, 2] * wi2  # u = R_i w_i (world)
        u1 = Ri[1, 0] * wi0 + Ri[1, 1] * wi1 + Ri[1, 2] * wi2
        u2 = Ri[2, 0] * wi0 + Ri[2, 1] * wi1 + Ri[2, 2] * wi2
        wr0 = (R0[0, 0] * u0 + R0[1, 0] * u1 + R0[2, 0] * u2) - x[6]
        wr1 = (R0[0, 1] * u0 + R0[1, 1] * u1 + R0[2, 1] * u2) - x[7]
        # (the axis has no e3 component, so w_rel[2] does not enter)
        mag = k_limit * pen + c_limit * (ax0 * wr0 + ax1 * wr1)
        if mag > 0.0:  # one-sided: the limit only pushes back
            tau_c[i, 0] = -mag * ax0
            tau_c[i, 1] = -mag * ax1


@njit(cache=True)
def _derivatives_into(R, x, n, p, sub_torque, dist, T_target, omegas, xdot, tau_c, v3):
    """Body of :func:`derivatives` with its work arrays passed in.

    tau_c: (n, 3) receives the contact torques; v3: (4, 3) scratch vectors.
    """
    m_t, g = p.m_t, p.g
    R0 = R[0]
    M_t, M_t_inv, M_i, M_i_inv, arm = p.M_t, p.M_t_inv, p.M_i, p.M_i_inv, p.arm
    contact_torques(R, x, n, p.cone_rad, p.k_limit, p.c_limit, tau_c)
    F0 = v3[0]  # total force on the MP (body)
    tau0 = v3[1]  # total torque on the MP (body)
    f = v3[2]
    c = v3[3]
    for r in range(3):
        F0[r] = dist[r]
        tau0[r] = dist[3 + r]
    for i in range(n):
        Ri = R[i + 1]
        Ti = x[9 + 3 * n + i]
        # eq. (4): f_i = -gamma_i = -T_i d_i, d_i = R0^T R_i e3 (MP frame)
        for r in range(3):
            d_r = R0[0, r] * Ri[0, 2] + R0[1, r] * Ri[1, 2] + R0[2, r] * Ri[2, 2]
            f[r] = -Ti * d_r
        _cross(arm[i], f, c)
        for r in range(3):
            F0[r] += f[r]
            tau0[r] += c[r] - tau_c[i, r]  # reaction of the joint-limit torque
    # (1), (2): translation of the system COM (world) and rotation of the MP (body)
    xdot[0] = x[3]
    xdot[1] = x[4]
    xdot[2] = x[5]
    xdot[3] = (R0[0, 0] * F0[0] + R0[0, 1] * F0[1] + R0[0, 2] * F0[2]) / m_t
    xdot[4] = (R0[1, 0] * F0[0] + R0[1, 1] * F0[1] + R0[1, 2] * F0[2]) / m_t
    xdot[5] = (R0[2, 0] * F0[0] + R0[2, 1] * F0[1] + R0[2, 2] * F0[2]) / m_t + g
    w0 = x[6:9]
    mv3(M_t, w0, f)  # f <- M_t w0
    _cross(w0, f, c)  # c <- w0 x M_t w0
    for r in range(3):
        tau0[r] -= c[r]
    mv3(M_t_inv, tau0, xdot[6:9])
    for r in range(3):
        omegas[0, r] = x[6 + r]
    # (3): each sub-UAV's own attitude dynamics, with the joint-limit torque in its body
    for i in range(n):
        Ri = R[i + 1]
        j = 9 + 3 * i
        wi = x[j : j + 3]
        # tci = R_i^T (R0 tau_c_i): into sub-UAV i's body; stored in F0 (free now)
        mv3(R0, tau_c[i], f)
        mtv3(Ri, f, F0)
        mv3(M_i[i], wi, f)  # f <- M_i w_i
        _cross(wi, f, c)  # c <- w_i x M_i w_i
        for r in range(3):
            tau0[r] = sub_torque[i, r] + F0[r] - c[r]
        mv3(M_i_inv[i], tau0, xdot[j : j + 3])
        for r in range(3):
            omegas[i + 1, r] = x[j + r]
        jt = 9 + 3 * n + i
        xdot[jt] = (T_target[i] - x[jt]) * p.inv_tau[i]


@njit(cache=True)
def derivatives(R, x, n, p, sub_torque, dist, T_target, omegas, xdot):
    """Equations of motion, see full_plant's docstring. p packs the constant parameters."""
    _derivatives_into(
        R, x, n, p, sub_torque, dist, T_target, omegas, xdot, np.empty((n, 3)), np.empty((4, 3))
    )


# ---- RKMK4 -----------------------------------------------------------------------------


@njit(cache=True)
def _jr_inv(theta, w, out, c1, c2):
    """out = Jr^-1(theta) w ~ w + theta x w / 2 + theta x (theta x w) / 12 (c1, c2: scratch)."""
    _cross(theta, w, c1)
    _cross(theta, c1, c2)
    for r in range(3):
        out[r] = w[r] + 0.5 * c1[r] + c2[r] / 12.0


@njit(cache=True)
def _rotate_all(R, theta, out, E):
    """out[b] = R[b] exp(theta[b]^) for every body (E: 3x3 scratch)."""
    for b in range(R.shape[0]):
        exp_so3_into(theta[b], E)
        mm3(R[b], E, out[b])


@njit(cache=True)
def _alloc_work(m, k, n):
    """Work arrays of one RKMK4 step (m = n + 1 bodies, k = len(x)); see _step_into."""
    return (
        np.empty((4, m, 3)),  # W: body rates at the four stages (omegas of derivatives)
        np.empty((4, k)),  # KX: x' at the four stages
        np.empty((3, m, 3)),  # KT: Jr^-1-corrected theta' at stages 2..4
        np.empty((m, 3)),  # th: stage rotation vectors, then the final one
        np.empty(k),  # xs: stage Euclidean state
        np.empty((m, 3, 3)),  # Rs: stage rotations
        np.empty((3, 3)),  # E: exp scratch
        np.empty((3, 3)),  # S: polar-step scratch
        np.empty((n, 3)),  # tau_c
        np.empty((4, 3)),  # v3: vector scratch
    )


@njit(cache=True)
def _step_into(R, x, n, p, sub_torque, dist, T_target, dt, work, R_out, x_out):
    """One RKMK4 step from (R, x) into (R_out, x_out), which must not alias R, x."""
    W, KX, KT, th, xs, Rs, E, S, tau_c, v3 = work
    m = R.shape[0]
    k = x.shape[0]
    h = 0.5 * dt
    # stage 1: at (R, x)
    _derivatives_into(R, x, n, p, sub_torque, dist, T_target, W[0], KX[0], tau_c, v3)
    # stages 2..4: at (R exp(c_s dt K_{s-1}), x + c_s dt k_{s-1}), c = (1/2, 1/2, 1)
    # (K_1 = omega_1: Jr^-1(0) = I)
    for s in range(1, 4):
        cs = dt if s == 3 else h
        Kprev = W[0] if s == 1 else KT[s - 2]
        for b in range(m):
            for r in range(3):
                th[b, r] = cs * Kprev[b, r]
        _rotate_all(R, th, Rs, E)
        kp = KX[s - 1]
        for q in range(k):
            xs[q] = x[q] + cs * kp[q]
        _derivatives_into(Rs, xs, n, p, sub_torque, dist, T_target, W[s], KX[s], tau_c, v3)
        for b in range(m):
            _jr_inv(th[b], W[s, b], KT[s - 1, b], v3[0], v3[1])
    # combination: theta = dt/6 (K1 + 2 K2 + 2 K3 + K4), likewise for x
    h6 = dt / 6.0
    for b in range(m):
        for r in range(3):
            th[b, r] = h6 * (W[0, b, r] + 2.0 * KT[0, b, r] + 2.0 * KT[1, b, r] + KT[2, b, r])
    _rotate_all(R, th, R_out, E)
    # one Newton step of the polar decomposition: R <- (R / 2) (3 I - R^T R)
    for b in range(m):
        Rb = R_out[b]
        mtm3(Rb, Rb, S)  # S <- R^T R
        for i in range(3):
            for j in range(3):
                S[i, j] = (3.0 if i == j else 0.0) - S[i, j]
        for i in range(3):
            E[i, 0] = 0.5 * Rb[i, 0]
            E[i, 1] = 0.5 * Rb[i, 1]
            E[i, 2] = 0.5 * Rb[i, 2]
        mm3(E, S, Rb)
    for q in range(k):
        x_out[q] = x[q] + h6 * (KX[0, q] + 2.0 * KX[1, q] + 2.0 * KX[2, q] + KX[3, q])


@njit(cache=True)
def rkmk4_step(R, x, n, p, sub_torque, dist, T_target, dt):
    """One RKMK4 step of the full plant; returns new (R, x)."""
    work = _alloc_work(R.shape[0], x.shape[0], n)
    R_new = np.empty((R.shape[0], 3, 3))
    x_new = np.empty(x.shape[0])
    _step_into(R, x, n, p, sub_torque, dist, T_target, dt, work, R_new, x_new)
    return R_new, x_new


@njit(cache=True)
def rkmk4_advance(R, x, n, p, sub_torque, dist, T_target, dt, n_steps):
    """n_steps RKMK4 steps with inputs held (open-loop stretches, long-run checks).

    Returns new arrays; the inputs R, x are not modified.
    """
    m = R.shape[0]
    k = x.shape[0]
    work = _alloc_work(m, k, n)
    # two state buffers, stepped alternately into each other
    Ra = np.empty((m, 3, 3))
    xa = np.empty(k)
    Rb = np.empty((m, 3, 3))
    xb = np.empty(k)
    if n_steps <= 0:
        Ra[:] = R
        xa[:] = x
        return Ra, xa
    _step_into(R, x, n, p, sub_torque, dist, T_target, dt, work, Ra, xa)
    for s in range(1, n_steps):
        if s % 2 == 1:
            _step_into(Ra, xa, n, p, sub_torque, dist, T_target, dt, work, Rb, xb)
        else:
            _step_into(Rb, xb, n, p, sub_torque, dist, T_target, dt, work, Ra, xa)
    if n_steps % 2 == 0:
        return Rb, xb
    return Ra, xa


class _CompileNotice(numba_event.Listener):
    """Logs once when numba really compiles this kernel or the period kernel next to it
    (a cache miss, not a cache load): the first run on a machine waits ~15 s for it, and
    should say why (logger "iap")."""

    said = False

    def on_start(self, event) -> None:
        disp = (event.data or {}).get("dispatcher")
        if not self.said and getattr(disp, "py_func", None) is not None:
            if disp.py_func.__module__ in (__name__, "iap.dynamics.period_kernel"):
                type(self).said = True
                log.info("compiling the physics kernel (numba), once: ~15 s; cached afterwards")

    def on_end(self, event) -> None:
        pass


numba_event.register("numba:compile", _CompileNotice())
