"""Terminal ingredients of the MPC (Propositions 1-2): weights, levels, certificates.

The paper's levels epsilon_r, epsilon_t depend on constants L1, L2 it never defines
(PAPER-NOTES). Here they are computed for the scenario as the largest sublevel sets of
V_r, V_t on which the terminal laws (10), (14) keep the input in U and the state
inside its bounds (speed, tilt, roll and pitch rate, obstacles), and then certified on samples:

- translational (linear closed loop): exact. Per axis the closed loop of (13)-(14) is
  d/dt (p_e, v_e) = (v_e - k3 p_e, -k4 v_e) with dF = m_t (k3^2 p_e - (k3 + k4) v_e),
  so maxima over the ellipsoid {V_t <= eps} are closed-form and the decrease
  condition is a 2x2 generalised eigenvalue problem;
- rotational (nonlinear): by bisection on eps with the torque law evaluated on random
  samples of the sublevel set (its boundary included), then the decrease condition
  checked on fresh samples.

The decrease condition dV/dt + N <= 0 fixes how large V must be against the stage
cost N: V = c V_paper with c the smallest scale (times ``CERT_MARGIN``) for which it
holds, in continuous time (the paper's condition) and for one zero-order-hold MPC step
(what the discrete OCP needs).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import eigh
from scipy.spatial.transform import Rotation

from iap.control.geometric import attitude_terminal_law
from iap.model.types import FloatArray

if TYPE_CHECKING:
    import casadi as ca

    from iap.control.gmpc.settings import GmpcWeights

CERT_MARGIN = 1.25
N_SAMPLES = 4000


@dataclass(frozen=True)
class TerminalSet:
    """One channel's terminal ingredients and how they were certified."""

    channel: str  # "rotational" | "translational"
    level: float  # eps: Omega = {V_paper <= eps}
    weight_scale: float  # c: the terminal cost is c V_paper
    limited_by: str  # which bound sets eps
    max_input_excess: float  # largest excess of the terminal law over U on Omega (<= 0)
    max_decrease: float  # max of c dV/dt + N on the samples (<= 0 certifies)
    max_decrease_discrete: float  # max of c (V+ - V) + dt N for one ZOH step (<= 0)
    n_samples: int

    @property
    def certified(self) -> bool:
        return (
            self.level > 0
            and self.max_input_excess <= 1e-9
            and self.max_decrease <= 1e-12
            and self.max_decrease_discrete <= 1e-12
        )

    def describe(self) -> str:
        ok = "certified" if self.certified else "NOT certified"
        how = f"on {self.n_samples} samples" if self.n_samples else "exactly (closed form)"
        return (
            f"{self.channel}: eps = {self.level:.4g} (limited by {self.limited_by}), "
            f"terminal weight c = {self.weight_scale:.4g}; {ok} {how} "
            f"(max input excess {self.max_input_excess:.2e}, max c dV/dt + N = "
            f"{self.max_decrease:.2e}, discrete {self.max_decrease_discrete:.2e})"
        )


def _gen_eig_max(N: FloatArray, D: FloatArray) -> float:
    """Largest lambda with N - lambda D singular, D positive definite."""
    return float(eigh(N, D, eigvals_only=True).max())


def translational_terminal_set(
    m: float,
    g: float,
    k3: float,
    k4: float,
    weights: GmpcWeights,
    dt: float,
    force_h_max_n: float,
    force_z_max_n: float,
    force_frame: str,
    tilt_bound_rad: float,
    speed_max_mps: float,
    ref_speed_max_mps: float = 0.0,
    ref_accel_h_max: float = 0.0,
    ref_accel_z_max: float = 0.0,
    obstacle_distances_m: tuple[float, ...] = (),
) -> TerminalSet:
    """Omega_t of Proposition 2, computed in closed form (see the module docstring).

    ``tilt_bound_rad``: the largest tilt the attitude has while the set holds (U in the
    body frame is read there; the caller's is Omega_r's around the references,
    :func:`iap.control.gmpc.plan.terminal_tilt_rad`). ``obstacle_distances_m``: for
    each obstacle, the smallest distance from the reference path to its keep-out sphere
    (centre distance minus radius and margin).
    """
    h21, h22 = weights.h21, weights.h22
    # max over {1/2 (h21 |p|^2 + h22 |v_e|^2) <= eps} of |a p + b v_e| = sqrt(2 eps) s
    s_force = m * math.sqrt(k3**4 / h21 + (k3 + k4) ** 2 / h22)
    s_speed = math.sqrt(k3**2 / h21 + 1.0 / h22)
    s_pos = math.sqrt(1.0 / h21)
    if force_frame == "body":  # hover itself is off-centre in a tilted body frame
        margin_h = force_h_max_n - m * g * math.sin(tilt_bound_rad) - m * ref_accel_h_max
        margin_z = force_z_max_n - m * g * (1 - math.cos(tilt_bound_rad)) - m * ref_accel_z_max
        margin_h = min(margin_h, margin_z)  # body axes mix the two under tilt
        margin_z = margin_h
    else:
        margin_h = force_h_max_n - m * ref_accel_h_max
        margin_z = force_z_max_n - m * ref_accel_z_max
    candidates = {
        "horizontal force": margin_h / s_force,
        "vertical force": margin_z / s_force,
        "speed": (speed_max_mps - ref_speed_max_mps) / s_speed,
    }
    for j, d in enumerate(obstacle_distances_m):
        candidates[f"obstacle {j}"] = d / s_pos
    limited_by = min(candidates, key=candidates.__getitem__)
    r = max(candidates[limited_by], 0.0)  # sqrt(2 eps)
    eps = 0.5 * r * r

    # Decrease condition per axis, quadratic forms in z = (p_e, v_e).
    minus_Vdot = np.array([[h21 * k3, -h21 / 2], [-h21 / 2, h22 * k4]])
    a, b = m * k3**2, -m * (k3 + k4)
    Nmat = np.diag([weights.q21, weights.q22]) + weights.r21 * np.outer([a, b], [a, b])
    c_cont = _gen_eig_max(Nmat, minus_Vdot)
    # one zero-order-hold step of the MPC model in z: p_e+ = p_e + dt v + dt^2/2 dF/m,
    # v+ = v + dt dF/m, with v = v_e - k3 p_e and dF = a p_e + b v_e.
    to_pv = np.array([[1.0, 0.0], [-k3, 1.0]])  # (p_e, v_rel) from z
    K = np.array([[a / m, b / m]])
    Phi_pv = np.array([[1.0, dt], [0.0, 1.0]]) @ to_pv + np.array([[dt**2 / 2], [dt]]) @ K
    Phi = np.linalg.inv(to_pv) @ Phi_pv  # z+ = Phi z
    Vmat = 0.5 * np.diag([h21, h22])
    drop = Vmat - Phi.T @ Vmat @ Phi
    c_disc = _gen_eig_max(dt * Nmat, drop) if np.all(np.linalg.eigvalsh(drop) > 0) else math.inf
    c = CERT_MARGIN * max(c_cont, c_disc, 1e-9)
    max_dec = float(np.linalg.eigvalsh(Nmat - c * minus_Vdot).max())
    max_dec_d = float(np.linalg.eigvalsh(dt * Nmat - c * drop).max())
    return TerminalSet(
        "translational",
        eps,
        c,
        limited_by,
        max_input_excess=r * s_force - min(margin_h, margin_z) if eps > 0 else math.inf,
        max_decrease=max_dec,
        max_decrease_discrete=max_dec_d,
        n_samples=0,
    )


def _rot_sample(
    rng: np.random.Generator, n: int, eps: float, h11: float, boundary: bool
) -> tuple[FloatArray, FloatArray]:
    """Samples (phi, w_e) of {V_r <= eps}: 1 - cos|phi| = beta s eps, h11/2 |w_e|^2 = ..."""
    s = np.ones(n) if boundary else rng.uniform(0, 1, n) ** (1 / 3)
    beta = rng.uniform(0, 1, n)
    c = np.clip(1 - beta * s * eps, -1.0, 1.0)
    theta = np.arccos(c)
    d1 = rng.normal(size=(n, 3))
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    d2 = rng.normal(size=(n, 3))
    d2 /= np.linalg.norm(d2, axis=1, keepdims=True)
    w_e = d2 * np.sqrt(2 * (1 - beta) * s * eps / h11)[:, None]
    return d1 * theta[:, None], w_e


def _rot_states(
    phi: FloatArray, w_e: FloatArray, k1: float, w_ref: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    R_e: FloatArray = Rotation.from_rotvec(phi).as_matrix()
    e_R = 0.5 * np.stack(
        [R_e[:, 2, 1] - R_e[:, 1, 2], R_e[:, 0, 2] - R_e[:, 2, 0], R_e[:, 1, 0] - R_e[:, 0, 1]],
        axis=1,
    )
    w = w_e - k1 * e_R + np.einsum("nji,j->ni", R_e, w_ref)
    return R_e, e_R, w


def _torques(
    R_e: FloatArray,
    w: FloatArray,
    M: FloatArray,
    k1: float,
    k2: float,
    w_ref: FloatArray,
    dw_ref: FloatArray,
) -> FloatArray:
    return attitude_terminal_law(R_e, w, np.eye(3), M, k1, k2, w_ref, dw_ref)


def rotational_terminal_set(
    M: FloatArray,
    k1: float,
    k2: float,
    weights: GmpcWeights,
    dt: float,
    torque_max_nm: float,
    tilt_max_rad: float,
    ref_tilt_max_rad: float,
    ref_rates: Sequence[tuple[FloatArray, FloatArray]] | None = None,
    x_next: ca.Function | None = None,
    seed: int = 0,
    tilt_rate_max_radps: float = math.inf,
    ref_rate_max_radps: tuple[float, float] = (0.0, 0.0),
) -> TerminalSet:
    """Omega_r of Proposition 1, by bisection on sampled torques, then certified.

    ``ref_rates``: (w_ref, dw_ref) pairs sampled along the reference (constant
    reference: None). ``x_next``: the MPC's discrete rotational model (CasADi Function
    of (x, u, p) -> x+), for the zero-order-hold decrease check.
    ``tilt_rate_max_radps``: the plan's bound on |w_x|, |w_y| (:func:`rate_level`);
    ``ref_rate_max_radps``: the reference's largest |w_ref| and |(w_ref,x, w_ref,y)|
    over the whole run (not only the samples in ``ref_rates``).
    """
    rng = np.random.default_rng(seed)
    ref_rates = ref_rates or [(np.zeros(3), np.zeros(3))]
    h11 = weights.h11
    # the tilt bound: |phi| <= tilt_max - tilt of the reference (tilt is 1-Lipschitz)
    theta_max = tilt_max_rad - ref_tilt_max_rad
    eps_tilt = 1 - math.cos(min(max(theta_max, 0.0), math.pi))
    eps_rate = rate_level(tilt_rate_max_radps, k1, h11, *ref_rate_max_radps)

    def excess(eps: float, n: int) -> float:
        worst = -math.inf
        for w_ref, dw_ref in ref_rates:
            for boundary in (True, False):
                phi, w_e = _rot_sample(rng, n, eps, h11, boundary)
                R_e, _, w = _rot_states(phi, w_e, k1, w_ref)
                tau = _torques(R_e, w, M, k1, k2, w_ref, dw_ref)
                worst = max(worst, float(np.linalg.norm(tau, axis=1).max() - torque_max_nm))
        return worst

    n_bisect = max(200, N_SAMPLES // (4 * len(ref_rates)))
    lo, hi = 0.0, min(eps_tilt, eps_rate)
    limited_by = "tilt" if eps_tilt <= eps_rate else "tilt rate"
    if excess(hi, n_bisect) > -0.02 * torque_max_nm:
        limited_by = "torque"
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if excess(mid, n_bisect) <= -0.02 * torque_max_nm:  # 2 % safety for sampling
                lo = mid
            else:
                hi = mid
        eps = lo
    else:
        eps = hi

    # certification on fresh samples (interior and boundary)
    n = N_SAMPLES
    phi = np.concatenate([_rot_sample(rng, n // 2, eps, h11, b)[0] for b in (True, False)])
    rng2 = np.random.default_rng(seed + 1)
    w_e = np.concatenate([_rot_sample(rng2, n // 2, eps, h11, b)[1] for b in (True, False)])
    max_exc = excess(eps, n // 2)
    w0 = np.zeros(3)
    R_e, e_R, w = _rot_states(phi, w_e, k1, w0)
    tau = _torques(R_e, w, M, k1, k2, w0, w0)
    one_minus_cos = 1 - np.cos(np.linalg.norm(phi, axis=1))
    minus_vdot = k1 * np.sum(e_R**2, 1) - np.sum(e_R * w_e, 1) + h11 * k2 * np.sum(w_e**2, 1)
    N_r = (
        weights.q_attitude * 2 * one_minus_cos
        + weights.q11 * np.sum(e_R**2, 1)
        + weights.q12 * np.sum(w_e**2, 1)
        + weights.r1 * np.sum(tau**2, 1)
    )
    keep = minus_vdot > 1e-12
    if not np.all(keep | (N_r < 1e-12)):
        c_cont = math.inf
    else:
        c_cont = float(np.max(N_r[keep] / minus_vdot[keep])) if keep.any() else 0.0

    c_disc = 0.0
    drop = None
    if x_next is not None:
        V0 = one_minus_cos + 0.5 * h11 * np.sum(w_e**2, 1)
        V1 = _discrete_V_next(x_next, R_e, w, tau, M, k1, h11, dt)
        drop = V0 - V1
        ok = drop > 1e-14
        c_disc = float(np.max(dt * N_r[ok] / drop[ok])) if ok.any() else 0.0
        if not np.all(ok | (N_r < 1e-12)):
            c_disc = math.inf
    c = CERT_MARGIN * max(c_cont, c_disc, 1e-9)
    max_dec = float(np.max(N_r - c * minus_vdot))
    max_dec_d = float(np.max(dt * N_r - c * drop)) if drop is not None else -math.inf
    return TerminalSet("rotational", eps, c, limited_by, max_exc, max_dec, max_dec_d, n_samples=n)


def rate_level(
    rate_max_radps: float, k1: float, h11: float, w_ref_max: float, w_ref_tilt_max: float
) -> float:
    """The largest level eps of Omega_r = {1 - cos(phi) + h11/2 |w - w_d|^2 <= eps}
    on which the roll and pitch rates |(w_x, w_y)| stay within ``rate_max_radps``
    (inf: no bound), for references turning at most at ``w_ref_max`` (rad/s, |w_ref|)
    with at most ``w_ref_tilt_max`` in roll and pitch.

    On Omega_r, w = w_d + w_e with w_d = -k1 e_R + R_e^T w_ref (9), |e_R| = sin(phi),
    R_e^T w_ref = w_ref - sin(phi) a x w_ref + (1 - cos(phi)) a x (a x w_ref) (a the
    axis), 1 - cos(phi) <= eps and h11/2 |w_e|^2 <= eps, so
        |(w_x, w_y)| <= (k1 + |w_ref|) sin(phi) + |w_ref| eps + sqrt(2 eps / h11)
                        + |(w_ref,x, w_ref,y)|
    with sin(phi) <= sqrt(eps (2 - eps)) (1 beyond eps = 1): increasing in eps, solved
    by bisection. 0 when the reference itself turns as fast as the bound.
    """
    if not math.isfinite(rate_max_radps):
        return math.inf
    if w_ref_tilt_max >= rate_max_radps:
        return 0.0

    def sup_rate(eps: float) -> float:
        sin_phi = math.sqrt(eps * (2.0 - eps)) if eps < 1.0 else 1.0
        return (
            (k1 + w_ref_max) * sin_phi
            + w_ref_max * eps
            + math.sqrt(2.0 * eps / h11)
            + w_ref_tilt_max
        )

    lo, hi = 0.0, 2.0
    if sup_rate(hi) <= rate_max_radps:
        return math.inf
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if sup_rate(mid) <= rate_max_radps else (lo, mid)
    return lo


def _discrete_V_next(
    x_next: ca.Function,
    R_e: FloatArray,
    w: FloatArray,
    tau: FloatArray,
    M: FloatArray,
    k1: float,
    h11: float,
    dt: float,
) -> FloatArray:
    """V_r after one MPC step with tau held, reference R_d = I (attitudes are R_e)."""
    from iap.control.gmpc.problem import rotational_ocp

    lay = rotational_ocp(disturbance=False, lag=False).layout
    p = lay.pack(
        R_ref=np.eye(3),
        w_ref=np.zeros(3),
        M=M,
        M_inv=np.linalg.inv(M),
        dt=dt,
        k1=k1,
        h11=h11,
        eps_r=1.0,
    )
    n = len(w)
    X = np.concatenate([R_e.reshape(n, 9), w], axis=1).T
    F = x_next.map(n)
    Xn = np.asarray(F(X, tau.T, np.repeat(p[:, None], n, axis=1)))
    Rn = Xn[0:9].T.reshape(n, 3, 3)
    wn = Xn[9:12].T
    e_R = 0.5 * np.stack(
        [Rn[:, 2, 1] - Rn[:, 1, 2], Rn[:, 0, 2] - Rn[:, 2, 0], Rn[:, 1, 0] - Rn[:, 0, 1]], axis=1
    )
    w_e = wn + k1 * e_R
    V: FloatArray = 0.5 * (3 - np.trace(Rn, axis1=1, axis2=2)) + 0.5 * h11 * np.sum(w_e**2, 1)
    return V
