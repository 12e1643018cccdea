"""The optimal control problem (8) on SO(3) x R^3, as CasADi expressions.

One source for every solver that uses it (the acados controller, the IPOPT reference
and the benchmarks). The problem separates into two channels:

- rotational: x = (R0 row-major (9), w0 (3), tau_a (3)), u = tau0 (N m, body);
- translational: x = (p0 (3), v0 (3), F_a (3), world NED), u = F = R0 F0 (N, world);
  tau_a and F_a are the applied wrench of the identified actuator lag (the paper's
  model, without them, is kept for the certification and the benchmarks).

With U read in the world frame (the default) the two are fully decoupled: the
dynamics, the costs N_r, N_t, V_r, V_t and every constraint involve one channel only.
With U in the body frame the force bound couples them through R0; the
translational problem then takes the rotational solution's predicted R0 per stage as
a parameter (rotation first, then translation: the rotation's cost and dynamics do
not depend on the force, so this is exact for the planned attitude).

Dynamics, one step of dt (discrete, on the manifold, no local coordinates):
    w+ = RK4 of M_t w' = tau - w x M_t w                  (eq. 1, rotational part)
    R+ = R cay(dt (w + w+)/2)                             (cay: Cayley map, in SO(3))
    v+ = v + dt a, p+ = p + dt v + dt^2/2 a, a = g e3 + F/m_t   (exact for constant F)
Cayley keeps R+ exactly orthogonal for any step; its angle differs from exp's by
|phi|^3/12 (1e-5 rad at 1 rad/s and 50 ms).

Costs (Propositions 1-2), with R_e = R_d^T R0, e_R = 1/2 (R_e - R_e^T)^vee,
w_d = -k1 e_R + R_e^T w_ref (9), v_d = v_ref - k3 p_e (13):
    stage  q_att tr(I - R_e) + q11 |e_R|^2 + q12 |w - w_d|^2 + r1 |tau|^2
           + q21 |p_e|^2 + q22 |v - v_d|^2 + r21 |F + m_t g e3 - m_t a_ref|^2
    V_r  = c_r (1/2 tr(I - R_e) + 1/2 h11 |w - w_d|^2)
    V_t  = c_t (1/2 h21 |p_e|^2 + 1/2 h22 |v - v_d|^2)
tr(I - R_e) = 1/2 ||R0 - R_d||_F^2 on SO(3), so every term is a least-squares residual
(linear in R0's entries): Gauss-Newton gives the exact Hessian at the reference.
c_r, c_t scale the paper's V so that dV/dt + N <= 0 holds on the terminal set
(computed and certified in :mod:`iap.control.gmpc.terminal`).

Constraints. Round bounds are inscribed polytopes (:mod:`iap.control.gmpc.polytope`),
linear in (x, u), so every SQP-RTI step enforces them exactly:
    hard: ||tau|| <= tau_m (N_TORQUE_FACETS facets), the horizontal-force disc of U
          (N_FORCE_SIDES sides; world frame) and the vertical bound (box);
    soft: ||v|| <= v_max (N_SPEED_FACETS facets), tilt e3^T R0 e3 >= cos(tilt_max),
          |w0_x|, |w0_y| <= the tilt-rate bound (plan.tilt_rate_bound_radps),
          1 - |p - c_j|^2 / rho_j^2 <= 0 per sphere obstacle (rho_j = radius + margin;
          its linearisation is a half-space outside the sphere, so each QP is safe),
          terminal sqrt(V / eps) <= 1 for each channel (Omega_r, Omega_t).
In the body frame the force bounds are nonlinear in (R0, F) and stay as h(x, u, p).
    hard: the producible set's force polytope F_in (iap.model.producible_set) in the
          body frame, A_F R_k^T F <= b_F, with R_k the attitude the rotational channel
          planned for stage k (the measured one at stage 0), set per stage at run time.
Soft constraints carry an exact (L1) penalty, so the OCP always has a solution, equal
to the hard-constrained one whenever that exists. The square root makes the terminal
penalty grow like a distance, so from far away it pulls toward Omega without
outweighing the state constraints.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
import numpy.typing as npt

from iap.control.gmpc.layout import ParamLayout
from iap.model.types import FloatArray

if TYPE_CHECKING:
    from iap.control.gmpc.settings import GmpcWeights

NX_ROT, NU_ROT, NX_TRANS, NU_TRANS = 12, 3, 6, 3
NX_TRANS_LAG = 9  # (p0, v0, F_a): with the actuator lag
NX_ROT_LAG = 15  # (R0, w0, tau_a): with the actuator lag
N_LEAD_ROWS = 6  # +-(F - F_a) <= lead per world axis; +-(tau - tau_a) <= lead per body axis
N_TORQUE_FACETS, N_SPEED_FACETS, N_FORCE_SIDES = 42, 32, 16
TILT_STATE_INDEX = 8  # R0[2, 2] = e3^T R0 e3 in the row-major state
TILT_RATE_STATE_INDICES = (9, 10)  # w0's roll and pitch components (body, rad/s)
# the terminal rows are sqrt(|z|^2 + floor) <= 1 (|z|^2 = V / eps): the floor keeps the
# square root differentiable at the set's centre
TERMINAL_ROW_FLOOR = 1e-12


def hat_sx(v: ca.SX) -> ca.SX:
    return ca.vertcat(
        ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0)
    )


def vee_sx(M: ca.SX) -> ca.SX:
    return ca.vertcat(M[2, 1], M[0, 2], M[1, 0])


def cayley_sx(phi: ca.SX) -> ca.SX:
    """cay(phi) = I + 4/(4 + |phi|^2) (phi^ + phi^2/2), exactly in SO(3)."""
    P = hat_sx(phi)
    return ca.SX.eye(3) + (4.0 / (4.0 + ca.dot(phi, phi))) * (P + ca.mtimes(P, P) / 2.0)


def rot_from_state(x: ca.SX) -> ca.SX:
    """R0 from the first 9 state entries (row-major)."""
    return ca.reshape(x[0:9], 3, 3).T


def row_major(M: ca.SX) -> ca.SX:
    return ca.reshape(M.T, 9, 1)


@dataclass
class ChannelOcp:
    """One channel's OCP in the form every solver back end consumes.

    ``y``/``y_e`` are least-squares residuals (cost = 1/2 y^T W y per stage, W set
    numerically), ``h``/``h_e`` nonlinear constraints with ``h_soft``/``h_e_soft`` the
    indices of the softened ones. ``bx_idx`` are state-bound indices (soft) on stages
    1..N. ``ng``/``ng_e`` linear constraints C x + D u <= ug (numbers set at run
    time), the first ``ng_soft``/``ng_e`` of them soft.
    """

    name: str
    x: ca.SX
    u: ca.SX
    p: ca.SX
    layout: ParamLayout
    x_next: ca.SX
    y: ca.SX
    y_e: ca.SX
    h: ca.SX
    h_soft: list[int]
    h_e: ca.SX
    h_e_soft: list[int]
    bx_idx: list[int] = field(default_factory=list)
    ng: int = 0
    ng_soft: int = 0
    ng_e: int = 0
    # The terminal row's curvature for a one-QP-per-step solver (acados' SQP-RTI):
    # least-squares rows of weight 1 appended to y_e (:func:`terminal_curvature_rows`;
    # zero when their parameter curv_lam is). A solver that converges leaves them out.
    # z_e: the row's whitened residual (h_e[0] = sqrt(|z_e|^2 + TERMINAL_ROW_FLOOR)).
    y_e_curvature: ca.SX = field(default_factory=lambda: ca.SX(0, 1))
    z_e: ca.SX = field(default_factory=lambda: ca.SX(0, 1))
    # numerical functions built lazily
    _fns: dict[str, ca.Function] = field(default_factory=dict)

    def evaluator(self, name: str) -> FunctionCall:
        """:meth:`fn` ``name`` as a :class:`FunctionCall` (the controller's per-step
        evaluations)."""
        return FunctionCall(self.fn(name))

    def fn(self, name: str) -> ca.Function:
        """CasADi Function of (x, u, p) for 'x_next', 'y', 'h'; (x, p) for 'y_e', 'h_e',
        'z_e'."""
        if name not in self._fns:
            expr = getattr(self, name)
            args = [self.x, self.p] if name.endswith("_e") else [self.x, self.u, self.p]
            self._fns[name] = ca.Function(f"{self.name}_{name}", args, [expr])
        return self._fns[name]


class FunctionCall:
    """A CasADi Function of dense vectors evaluated through its buffer interface: the
    arguments are copied into arrays bound once. About 1 us a call, where the call
    with numpy arguments costs about 50 us (their conversion)."""

    def __init__(self, fn: ca.Function):
        self._args = [np.zeros(fn.numel_in(i)) for i in range(fn.n_in())]
        self._res = np.zeros(fn.numel_out(0))
        self._buffer, self._eval = fn.buffer()
        # casadi's stubs name the buffer's size too; its binding takes it from the buffer
        for i, a in enumerate(self._args):
            self._buffer.set_arg(i, a.data)  # type: ignore[call-arg]
        self._buffer.set_res(0, self._res.data)  # type: ignore[call-arg]

    def __call__(self, *args: npt.ArrayLike) -> FloatArray:
        """The first output (flat) at ``args`` (each flattened column-major, as CasADi
        takes them)."""
        for a, v in zip(self._args, args, strict=True):
            a[:] = np.ravel(v, order="F")
        self._eval()
        return self._res.copy()


def terminal_curvature_rows(z: ca.SX, lam: ca.SX, z_bar: ca.SX) -> ca.SX:
    """Least-squares rows r (weight 1) that put the terminal row's curvature into a
    Gauss-Newton QP: the row is g(z) = sqrt(|z|^2 + f) <= 1 (f = TERMINAL_ROW_FLOOR),
    z affine in the state, linearised at z_bar with multiplier lam (its value at the
    last solution). Gauss-Newton sees only g's tangent plane there: where the row binds
    with its slack active (the approach to the target), the QP moves the terminal
    state along that plane for free, the next step linearises at the moved state, and
    the plan's tail alternates between two solutions from step to step (measured:
    paper-flight solved 27 steps twice for rows this alternation left out; docs/gmpc.md,
    "Sixth pass"). The Lagrangian's term lam * grad^2 g (sequential convex QP, the
    Hessian term acados adds for its convex-over-nonlinear constraints) removes it:

        grad^2 g(z_bar) = (I - z_bar z_bar^T / g^2) / g,   g = g(z_bar)
        r = sqrt(lam / g) (dz - kappa z_bar (z_bar^T dz)),  dz = z - z_bar,
        kappa = 1 / (g (g + sqrt f))

    so that r^T r = lam dz^T grad^2 g dz (kappa solves (I - kappa z_bar z_bar^T)^2 =
    I - z_bar z_bar^T / g^2). r and its gradient vanish at z_bar: the QP's gradient
    and every fixed point of the iteration are unchanged; only the step's curvature
    is. g is convex, so the term is positive semidefinite."""
    g = ca.sqrt(ca.dot(z_bar, z_bar) + TERMINAL_ROW_FLOOR)
    kappa = 1.0 / (g * (g + np.sqrt(TERMINAL_ROW_FLOOR)))
    dz = z - z_bar
    rows: ca.SX = ca.sqrt(lam / g) * (dz - kappa * z_bar * ca.dot(z_bar, dz))
    return rows


def rotational_ocp(disturbance: bool = True, lag: bool = True) -> ChannelOcp:
    """The attitude channel: x = (R0, w0[, tau_a]), u = tau0 (commanded); parameters per
    stage.

    ``disturbance``: the model carries the observer's body torque estimate d_tau
    (M_t w' = tau_a + d_tau - w x M_t w); ``lag``: the state carries the applied torque
    tau_a, which follows the command through the identified first-order lag per body
    axis (:mod:`iap.control.actuator_lag`), exactly for tau held over dt:
        tau_a(s) = tau + (tau_a - tau) exp(-s / tau_T),   tau_a+ = tau_a(dt)
    (RK4 reads it at s = 0, dt/2, dt). Rows, numbers set at run time: the command in
    U's torque polytope (D u), the applied torque in the same polytope (C x, stages
    1..N-1) and N_LEAD_ROWS rows |tau - tau_a|_inf <= lead. Both False give the paper's
    nominal model (the terminal-set certification and the benchmark formulations use
    it): the torque acts at once and only the command rows exist.
    """
    lay = (
        ParamLayout()
        .add("R_ref", 9)  # desired attitude, row-major
        .add("w_ref", 3)  # desired body rate of the reference (rad/s)
        .add("M", 9)  # M_t (kg m^2)
        .add("M_inv", 9)
        .add("dt", 1)
        .add("k1", 1)
        .add("h11", 1)
        .add("eps_r", 1)
    )
    if disturbance:
        lay.add("d_tau", 3)  # the observer's torque estimate (body, N m)
    if lag:
        lay.add("tau_T", 3)  # lag time constants per body axis (s)
    x = ca.SX.sym("x_rot", NX_ROT_LAG if lag else NX_ROT)
    u = ca.SX.sym("tau", NU_ROT)
    p = ca.SX.sym("p_rot", lay.size)
    P = lay.split(p)
    R = rot_from_state(x)
    w = x[9:12]
    M = ca.reshape(P["M"], 3, 3).T
    M_inv = ca.reshape(P["M_inv"], 3, 3).T
    R_ref = ca.reshape(P["R_ref"], 3, 3).T
    dt, k1, h11 = P["dt"], P["k1"], P["h11"]
    d_tau = P["d_tau"] if disturbance else ca.DM.zeros(3)
    if lag:
        gap = x[12:15] - u
        applied = [u + gap * ca.exp(-s / P["tau_T"]) for s in (0.0, dt / 2, dt)]
    else:
        applied = [u, u, u]

    def wdot(wv: ca.SX, tau_a: ca.SX) -> ca.SX:
        return ca.mtimes(M_inv, tau_a + d_tau - ca.cross(wv, ca.mtimes(M, wv)))

    k_1 = wdot(w, applied[0])
    k_2 = wdot(w + dt / 2 * k_1, applied[1])
    k_3 = wdot(w + dt / 2 * k_2, applied[1])
    k_4 = wdot(w + dt * k_3, applied[2])
    w_next = w + dt / 6 * (k_1 + 2 * k_2 + 2 * k_3 + k_4)
    R_next = ca.mtimes(R, cayley_sx(dt * (w + w_next) / 2))
    x_next = ca.vertcat(row_major(R_next), w_next, *([applied[2]] if lag else []))

    R_e = ca.mtimes(R_ref.T, R)
    e_R = 0.5 * vee_sx(R_e - R_e.T)
    w_d = -k1 * e_R + ca.mtimes(R_e.T, P["w_ref"])
    w_e = w - w_d
    dR = row_major(R - R_ref)
    y = ca.vertcat(dR, e_R, w_e, u)
    y_e = ca.vertcat(dR, w_e)
    V_r = 0.25 * ca.dot(dR, dR) + 0.5 * h11 * ca.dot(w_e, w_e)
    h_e = ca.vertcat(ca.sqrt(V_r / P["eps_r"] + TERMINAL_ROW_FLOOR))
    return ChannelOcp(
        "rot",
        x,
        u,
        p,
        lay,
        x_next,
        y,
        y_e,
        ca.SX(0, 1),
        [],
        h_e,
        [0],
        bx_idx=[TILT_STATE_INDEX, *TILT_RATE_STATE_INDICES],
        ng=N_TORQUE_FACETS * (2 if lag else 1) + (N_LEAD_ROWS if lag else 0),
    )


def translational_ocp(
    n_obstacles: int,
    force_frame: str,
    n_producible_facets: int = 0,
    lag: bool = True,
    terminal_curvature: bool = True,
) -> ChannelOcp:
    """The position channel: x = (p0, v0, F_a) world, u = F (commanded) world.

    ``lag`` (default): the state carries the applied force F_a, which follows the
    command through the identified first-order lag per axis
    (:mod:`iap.control.actuator_lag`), and the dynamics carry the observer's force
    estimate d_F; one step, exact for F held over dt (e = exp(-dt / tau_F)):
        F_a+ = F + (F_a - F) e
        v+   = v + dt (g e3 + d_F / m) + (F dt + (F_a - F) tau (1 - e)) / m
        p+   = p + dt v + dt^2/2 (g e3 + d_F / m)
               + (F dt^2 / 2 + (F_a - F) tau (dt - tau (1 - e))) / m
    and N_LEAD_ROWS soft rows |F - F_a|_inf <= lead (numbers set at run time) bound
    how far the command may run ahead of the applied force (soft: when the MP turns
    fast, F_in turns with it faster than the lead allows, and the producible rows,
    which are the hardware's, must win). ``lag=False``: the
    paper's x = (p0, v0) with the force applied at once (the benchmark formulations).
    ``n_obstacles`` spheres; ``n_producible_facets`` hard rows A_F R_k^T F <= b_F keep
    the force in the producible set's F_in (matrix set per stage from the planned
    attitude). ``terminal_curvature`` (default): the terminal row's curvature rows and
    their parameters (:func:`terminal_curvature_rows`; gmpc's SQP-RTI needs them, the
    benchmark formulations leave them out)."""
    lay = (
        ParamLayout()
        .add("p_ref", 3)
        .add("v_ref", 3)
        .add("a_ref", 3)
        .add("m", 1)
        .add("g", 1)
        .add("dt", 1)
        .add("k3", 1)
        .add("h21", 1)
        .add("h22", 1)
        .add("eps_t", 1)
        .add("F_prev", 3)  # the force applied at the previous step (world, N)
    )
    if force_frame == "body":
        lay.add("F_h_max", 1).add("F_z_max", 1)
        lay.add("R_body", 9)  # predicted attitude at this stage (row-major)
    for j in range(n_obstacles):
        lay.add(f"obstacle{j}", 4)  # centre (3), keep-out radius rho_j (m)
    if lag:
        lay.add("tau_F", 3)  # lag time constants per world axis (s)
        lay.add("d_F", 3)  # the observer's force estimate (world, N)
    if terminal_curvature:  # terminal_curvature_rows' (0 at stages 0..N-1): the row's
        # multiplier at the last solution and its whitened residual z where linearised
        lay.add("curv_lam", 1).add("curv_z", 6)
    x = ca.SX.sym("x_trans", NX_TRANS_LAG if lag else NX_TRANS)
    u = ca.SX.sym("F", NU_TRANS)
    p = ca.SX.sym("p_trans", lay.size)
    P = lay.split(p)
    pos, vel = x[0:3], x[3:6]
    m, g, dt, k3 = P["m"], P["g"], P["dt"], P["k3"]
    e3 = ca.DM([0.0, 0.0, 1.0])
    if lag:
        F_a, tau, d_F = x[6:9], P["tau_F"], P["d_F"]
        e = ca.exp(-dt / tau)
        a0 = g * e3 + d_F / m  # the acceleration without the sub-UAVs
        gap = F_a - u
        I1 = u * dt + gap * tau * (1 - e)
        I2 = u * dt**2 / 2 + gap * tau * (dt - tau * (1 - e))
        x_next = ca.vertcat(
            pos + dt * vel + dt**2 / 2 * a0 + I2 / m, vel + dt * a0 + I1 / m, u + gap * e
        )
        equilibrium = u + d_F  # the force that balances with the disturbance
    else:
        a = g * e3 + u / m
        x_next = ca.vertcat(pos + dt * vel + dt**2 / 2 * a, vel + dt * a)
        equilibrium = u
    p_e = pos - P["p_ref"]
    v_e = vel - P["v_ref"] + k3 * p_e
    dF = equilibrium + m * g * e3 - m * P["a_ref"]
    # rows 9-11: the change of force from the previous step, weighted at stage 0 only:
    # it smooths the command the sub-UAVs must follow (their attitude loops lag).
    y = ca.vertcat(p_e, v_e, dF, u - P["F_prev"])
    y_e = ca.vertcat(p_e, v_e)
    V_t = 0.5 * P["h21"] * ca.dot(p_e, p_e) + 0.5 * P["h22"] * ca.dot(v_e, v_e)

    obstacles = []
    for j in range(n_obstacles):
        o = P[f"obstacle{j}"]
        d = pos - o[0:3]
        obstacles.append(1.0 - ca.dot(d, d) / o[3] ** 2)
    force = []
    if force_frame == "body":
        Rb = ca.reshape(P["R_body"], 3, 3).T
        Fb = ca.mtimes(Rb.T, u)
        force = [
            (Fb[0] ** 2 + Fb[1] ** 2) / P["F_h_max"] ** 2,
            ((Fb[2] + m * g) / P["F_z_max"]) ** 2,
        ]
    h = ca.vertcat(*force, *obstacles) if force or obstacles else ca.SX(0, 1)
    h_e = ca.vertcat(ca.sqrt(V_t / P["eps_t"] + TERMINAL_ROW_FLOOR), *obstacles)
    # V_t / eps_t = |z_e|^2
    z_e = ca.vertcat(
        ca.sqrt(0.5 * P["h21"] / P["eps_t"]) * p_e, ca.sqrt(0.5 * P["h22"] / P["eps_t"]) * v_e
    )
    return ChannelOcp(
        "trans",
        x,
        u,
        p,
        lay,
        x_next,
        y,
        y_e,
        h,
        list(range(len(force), len(force) + n_obstacles)),
        h_e,
        list(range(1 + n_obstacles)),
        ng=N_SPEED_FACETS
        + (N_FORCE_SIDES if force_frame == "world" else 0)
        + n_producible_facets
        + (N_LEAD_ROWS if lag else 0),
        ng_soft=N_SPEED_FACETS + (N_LEAD_ROWS if lag else 0),
        ng_e=N_SPEED_FACETS,
        y_e_curvature=(
            terminal_curvature_rows(z_e, P["curv_lam"], P["curv_z"])
            if terminal_curvature
            else ca.SX(0, 1)
        ),
        z_e=z_e,
    )


def rotational_weights(w: GmpcWeights, dt: float, c_r: float) -> tuple[FloatArray, FloatArray]:
    """W (stage, includes dt) and W_e for the residuals of :func:`rotational_ocp`."""
    stage = np.concatenate(
        [np.full(9, w.q_attitude / 2), np.full(3, w.q11), np.full(3, w.q12), np.full(3, w.r1)]
    )
    terminal = c_r * np.concatenate([np.full(9, 0.25), np.full(3, 0.5 * w.h11)])
    return np.diag(2 * dt * stage), np.diag(2 * terminal)


def translational_weights(
    w: GmpcWeights, dt: float, c_t: float, rate_weight: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """W of stage 0, W of stages 1..N-1 (both include dt) and W_e for the residuals of
    :func:`translational_ocp`; ``rate_weight`` (1/N^2) acts on stage 0 only."""
    stage = np.concatenate([np.full(3, w.q21), np.full(3, w.q22), np.full(3, w.r21)])
    W0 = np.concatenate([stage, np.full(3, rate_weight)])
    W = np.concatenate([stage, np.zeros(3)])
    terminal = c_t * np.concatenate([np.full(3, 0.5 * w.h21), np.full(3, 0.5 * w.h22)])
    return np.diag(2 * dt * W0), np.diag(2 * dt * W), np.diag(2 * terminal)
