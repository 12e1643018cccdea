"""Compiled (numba) inner kernel of the full simulator: equations of motion + RKMK4 step.

The physics is the one documented in :mod:`iap.dynamics.full_plant`; this module holds
only its hot path, written with explicit loops so numba can compile it (a numpy version
spent ~0.75 ms per 1 ms physics step on array overhead; this one ~10 us).

Integrator: Runge-Kutta-Munthe-Kaas of order 4 on SO(3)^(n+1) x R^k. Rotations are
propagated as R <- R exp(theta^) with theta from classical RK4 applied to
theta' = Jr^-1(theta) omega_body; the truncated Jr^-1(theta) ~ I + theta^/2 +
theta^ theta^/12 keeps order 4 (Munthe-Kaas 1998: terms up to theta^(p-2) for order
p). Every update is a product of rotation matrices; round-off drift is removed each
step by one Newton step of the polar decomposition, R <- R (3 I - R^T R) / 2.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

KernelParams = namedtuple(
    "KernelParams",
    "m_t g k_limit c_limit cone_rad arm M_t M_t_inv M_i M_i_inv inv_tau",
)

# Below this angle Rodrigues' coefficients use their Taylor series (exact to double
# precision there: the first dropped term is ~ t^6 / 5040).
_SMALL_ANGLE_RAD = 1e-4


@njit(cache=True)
def exp_so3_into(phi, out):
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


@njit(cache=True)
def _cross(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@njit(cache=True)
def contact_torques(R, x, n, cone_rad, k_limit, c_limit, tau_c):
    """Torque (MP frame) of each joint's cone limit on its sub-UAV; zero inside the cone.

    One-sided spring-damper about the swing axis e3 x d_i, d_i = R0^T R_i e3.
    """
    R0T = np.ascontiguousarray(R[0].T)
    w0 = x[6:9]
    axis = np.empty(3)
    w_body = np.empty(3)
    for i in range(n):
        Ri = R[i + 1]
        d = R0T @ np.ascontiguousarray(Ri[:, 2])
        tau_c[i, :] = 0.0
        cos_a = min(1.0, max(-1.0, d[2]))
        ang = np.arccos(cos_a)
        pen = ang - cone_rad[i]
        if pen <= 0.0:
            continue
        axis[0], axis[1], axis[2] = -d[1], d[0], 0.0  # e3 x d
        s = np.sqrt(axis[0] ** 2 + axis[1] ** 2)
        if s < 1e-12:
            axis[0], axis[1], s = 1.0, 0.0, 1.0
        axis /= s
        w_body[:] = x[9 + 3 * i : 12 + 3 * i]
        w_rel = R0T @ (Ri @ w_body) - w0
        mag = k_limit * pen + c_limit * (
            axis[0] * w_rel[0] + axis[1] * w_rel[1] + axis[2] * w_rel[2]
        )
        if mag > 0.0:
            tau_c[i, :] = -mag * axis


@njit(cache=True)
def derivatives(R, x, n, p, sub_torque, dist, T_target, omegas, xdot):
    """Equations of motion, see full_plant's docstring. p packs the constant parameters."""
    m_t, g, k_limit, c_limit = p.m_t, p.g, p.k_limit, p.c_limit
    R0 = R[0]
    R0T = np.ascontiguousarray(R0.T)
    w0 = x[6:9]
    tau_c = np.empty((n, 3))
    contact_torques(R, x, n, p.cone_rad, k_limit, c_limit, tau_c)
    F0 = dist[0:3].copy()
    tau0 = dist[3:6].copy()
    f = np.empty(3)
    c = np.empty(3)
    for i in range(n):
        Ti = x[9 + 3 * n + i]
        d = R0T @ np.ascontiguousarray(R[i + 1][:, 2])
        f[:] = -Ti * d  # eq. (4): f_i = -gamma_i
        F0 += f
        _cross(p.arm[i], f, c)
        tau0 += c - tau_c[i]
    # (1), (2): translation of the system COM (world) and rotation of the MP (body)
    a = R0 @ F0 / m_t
    xdot[0:3] = x[3:6]
    xdot[3] = a[0]
    xdot[4] = a[1]
    xdot[5] = a[2] + g
    Mw = p.M_t @ w0
    _cross(w0, Mw, c)
    xdot[6:9] = p.M_t_inv @ (tau0 - c)
    omegas[0, :] = w0
    # (3): each sub-UAV's own attitude dynamics, with the joint-limit torque in its body
    for i in range(n):
        wi = x[9 + 3 * i : 12 + 3 * i].copy()
        tci = R[i + 1].T @ (R0 @ tau_c[i])  # R_i^T R0 tau_c: into sub-UAV i's body
        Mw = p.M_i[i] @ wi
        _cross(wi, Mw, c)
        xdot[9 + 3 * i : 12 + 3 * i] = p.M_i_inv[i] @ (sub_torque[i] + tci - c)
        omegas[i + 1, :] = wi
        j = 9 + 3 * n + i
        xdot[j] = (T_target[i] - x[j]) * p.inv_tau[i]


@njit(cache=True)
def _jr_inv(theta, w, out):
    c1 = np.empty(3)
    c2 = np.empty(3)
    _cross(theta, w, c1)
    _cross(theta, c1, c2)
    out[:] = w + 0.5 * c1 + c2 / 12.0


@njit(cache=True)
def _rotate_all(R, theta, out, E):
    for b in range(R.shape[0]):
        exp_so3_into(theta[b], E)
        out[b] = R[b] @ E


@njit(cache=True)
def rkmk4_step(R, x, n, p, sub_torque, dist, T_target, dt):
    """One RKMK4 step of the full plant; returns new (R, x)."""
    m = n + 1
    k = x.shape[0]
    w1 = np.empty((m, 3))
    w2 = np.empty((m, 3))
    w3 = np.empty((m, 3))
    w4 = np.empty((m, 3))
    k1 = np.empty(k)
    k2 = np.empty(k)
    k3 = np.empty(k)
    k4 = np.empty(k)
    K2 = np.empty((m, 3))
    K3 = np.empty((m, 3))
    K4 = np.empty((m, 3))
    Rs = np.empty_like(R)
    E = np.empty((3, 3))
    derivatives(R, x, n, p, sub_torque, dist, T_target, w1, k1)
    th = 0.5 * dt * w1
    _rotate_all(R, th, Rs, E)
    derivatives(Rs, x + 0.5 * dt * k1, n, p, sub_torque, dist, T_target, w2, k2)
    for b in range(m):
        _jr_inv(th[b], w2[b], K2[b])
    th = 0.5 * dt * K2
    _rotate_all(R, th, Rs, E)
    derivatives(Rs, x + 0.5 * dt * k2, n, p, sub_torque, dist, T_target, w3, k3)
    for b in range(m):
        _jr_inv(th[b], w3[b], K3[b])
    th = dt * K3
    _rotate_all(R, th, Rs, E)
    derivatives(Rs, x + dt * k3, n, p, sub_torque, dist, T_target, w4, k4)
    for b in range(m):
        _jr_inv(th[b], w4[b], K4[b])
    theta = (dt / 6.0) * (w1 + 2.0 * K2 + 2.0 * K3 + K4)
    R_new = np.empty_like(R)
    _rotate_all(R, theta, R_new, E)
    eye3 = np.eye(3)
    for b in range(m):  # one Newton step of the polar decomposition
        Rb = R_new[b].copy()
        R_new[b] = 0.5 * Rb @ (3.0 * eye3 - Rb.T @ Rb)
    x_new = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return R_new, x_new
