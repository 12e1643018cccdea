"""A straightforward acados formulation of the OCP (8): the benchmark's first comparison.

What a user new to the geometric structure would write for the same problem as
``gmpc`` (:mod:`iap.control.gmpc`), in ONE acados OCP:

- x = (R0 row-major (9), w0 (3), p0 (3), v0 (3)) = 18 states, u = (F world (3) N,
  tau0 (3) N m); continuous dynamics R' = R hat(w), M_t w' = tau - w x M_t w, p' = v,
  v' = g e3 + F/m_t (NED), integrated by acados' ERK (RK4, one step per shooting
  interval): R leaves SO(3) between the nodes (no Cayley step, no projection);
- cost: NONLINEAR_LS with gmpc's own residuals (``rotational_ocp().y``,
  ``translational_ocp().y``, their terminal ``y_e``) and weights
  (``rotational_weights``, ``translational_weights``), evaluated on gmpc's packed
  parameter vectors; acados multiplies the stage cost (and its slack penalties) by
  the interval dt, so the stage weights are given divided by dt;
- constraints as nonlinear h with the *plan* limits (:class:`PlanLimits`): hard
  ||tau||^2 <= tau_m^2 and F_x^2 + F_y^2 <= F_h^2, a box on F_z (|F_z + m_t g| <= F_z);
  soft ||v||^2 <= v_max^2, tilt e3^T R e3 >= cos(tilt_max), |p - c_j|^2 >= rho_j^2 per
  obstacle, and at the last node V_r <= eps_r, V_t <= eps_t (gmpc's terminal sets).
  State constraints are soft (with a hard speed bound at the fixed initial node the
  QP returned NaN); the penalties are gmpc's slack weights (L1 and L2), per unit of
  these unnormalised quantities;
- SQP-RTI (Gauss-Newton, HPIPM partial condensing into N/4 blocks): one iteration per
  call, to convergence on the first call. The iterate is kept in place between calls.
  Parameters are set only when the reference changes; the stock ``AcadosOcpSolver``
  setters are used (no ctypes hot path).
What a careful acados user would try was measured on the benchmark's problem (N = 20,
docs/gmpc.md, "The naive formulation, given the care"): the interpolated shift of the
iterate raised the closed-loop cost (+34 % against +11 %, one QP failure), HPIPM's
"SPEED" mode failed the cold (converged) solves (status 3) so its closed loop never
settled, "ROBUST" was slower; partial condensing into 5 blocks was the one change that
helped. Solved to convergence at every step, this OCP's closed loop ends +12 % above
the reference, the real-time one +11 %: the gap is the problem's (no lag model), not
the solver's.
Gauss-Newton sees no curvature of the round bounds, so single RTI iterates can leave
them along their tangents (raw commands far outside U); the output is projected
into U. A failed solve (status not 0/2, or NaN) reuses the previous step's input and
is counted; the solver is then reset and the next call starts cold (to convergence).
The generated code is cached like gmpc's: one folder per shape (horizon, step,
obstacles, this module's source) under ``cache_root()``, built once under a file lock.
"""

from __future__ import annotations

import hashlib
import math
import time
from pathlib import Path

import casadi as ca
import numpy as np
import scipy.linalg

from iap.control.base import (
    ControlOutput,
    HoverTrim,
    OuterController,
    PlatformState,
)
from iap.control.gmpc.acados_env import acados_template
from iap.control.gmpc.acados_solver import load_or_build
from iap.control.gmpc.plan import PlanLimits, terminal_sets
from iap.control.gmpc.problem import (
    hat_sx,
    rot_from_state,
    rotational_ocp,
    rotational_weights,
    row_major,
    translational_ocp,
    translational_weights,
)
from iap.control.solver_stats import solve_time_stats
from iap.errors import ScenarioError
from iap.reference import Reference, ReferenceSource

_BIG = 1e6  # finite upper bounds of one-sided h (huge ones slow HPIPM down)


def _naive_ocp(n_obs: int, N: int, dt: float, name: str, export: Path):
    """The AcadosOcp; every number but N and dt is set at run time."""
    at = acados_template()
    rot = rotational_ocp(disturbance=False, lag=False)
    trans = translational_ocp(n_obs, "world", lag=False, terminal_curvature=False)
    nr = rot.p.shape[0]
    x, u = ca.SX.sym("x", 18), ca.SX.sym("u", 6)
    p = ca.SX.sym("p", nr + trans.p.shape[0])
    Pr, Pt = rot.layout.split(p[:nr]), trans.layout.split(p[nr:])
    R, w, pos, vel, F, tau = rot_from_state(x), x[9:12], x[12:15], x[15:18], u[0:3], u[3:6]
    M = ca.reshape(Pr["M"], 3, 3).T
    M_inv = ca.reshape(Pr["M_inv"], 3, 3).T
    f = ca.vertcat(
        row_major(ca.mtimes(R, hat_sx(w))),
        ca.mtimes(M_inv, tau - ca.cross(w, ca.mtimes(M, w))),
        vel,
        Pt["g"] * ca.DM([0, 0, 1]) + F / Pt["m"],
    )
    x_r, x_t = x[0:12], x[12:18]
    y = ca.vertcat(rot.fn("y")(x_r, tau, p[:nr]), trans.fn("y")(x_t, F, p[nr:]))
    ye_r, ye_t = rot.fn("y_e")(x_r, p[:nr]), trans.fn("y_e")(x_t, p[nr:])
    V_r = 0.25 * ca.sumsqr(ye_r[0:9]) + 0.5 * Pr["h11"] * ca.sumsqr(ye_r[9:12])
    V_t = 0.5 * Pt["h21"] * ca.sumsqr(ye_t[0:3]) + 0.5 * Pt["h22"] * ca.sumsqr(ye_t[3:6])
    obstacles = []
    for j in range(n_obs):
        o = Pt[f"obstacle{j}"]
        obstacles.append(ca.sumsqr(pos - o[0:3]) - o[3] ** 2)  # >= 0
    state_h = [ca.sumsqr(vel), x[8], *obstacles]

    model = at.AcadosModel()
    model.name = name
    model.x, model.u, model.p = x, u, p
    model.xdot = ca.SX.sym("xdot", 18)
    model.f_expl_expr = f
    model.f_impl_expr = model.xdot - f
    model.cost_y_expr, model.cost_y_expr_e = y, ca.vertcat(ye_r, ye_t)
    model.con_h_expr = ca.vertcat(ca.sumsqr(tau), ca.sumsqr(F[0:2]), *state_h)
    model.con_h_expr_e = ca.vertcat(V_r, V_t, *state_h)
    ocp = at.AcadosOcp()
    ocp.model = model
    ocp.dims.N = N
    ocp.parameter_values = np.zeros(p.shape[0])
    ocp.cost.cost_type = ocp.cost.cost_type_e = "NONLINEAR_LS"
    ocp.cost.W, ocp.cost.yref = np.eye(y.shape[0]), np.zeros(y.shape[0])
    ocp.cost.W_e, ocp.cost.yref_e = np.eye(18), np.zeros(18)
    c = ocp.constraints
    c.x0 = np.zeros(18)
    c.idxbu, c.lbu, c.ubu = np.array([2]), -np.ones(1), np.ones(1)
    nh, nh_e = model.con_h_expr.shape[0], model.con_h_expr_e.shape[0]
    c.lh, c.uh = -np.ones(nh), np.ones(nh)
    c.lh_e, c.uh_e = -np.ones(nh_e), np.ones(nh_e)
    c.idxsh, c.idxsh_e = np.arange(2, nh), np.arange(nh_e)
    ocp.cost.zl = ocp.cost.zu = ocp.cost.Zl = ocp.cost.Zu = np.ones(nh - 2)
    ocp.cost.zl_e = ocp.cost.zu_e = ocp.cost.Zl_e = ocp.cost.Zu_e = np.ones(nh_e)
    o = ocp.solver_options
    o.tf = N * dt
    o.integrator_type = "ERK"
    o.sim_method_num_stages, o.sim_method_num_steps = 4, 1
    o.hessian_approx = "GAUSS_NEWTON"
    o.nlp_solver_type = "SQP_RTI"
    o.qp_solver = "PARTIAL_CONDENSING_HPIPM"
    o.qp_solver_cond_N = max(1, N // 4)  # blocks of 4 stages: the faster tuning (docstring)
    o.print_level = 0
    ocp.code_export_directory = str(export / "c_generated_code")
    return ocp


def _load_solver(n_obs: int, N: int, dt: float):
    """The solver for this shape, generated and compiled once into gmpc's cache."""
    src = Path(__file__).read_bytes()
    name = "iap_naive_" + hashlib.sha256(src + f"{n_obs}|{N}|{dt!r}".encode()).hexdigest()[:12]
    solver, build_s, _ = load_or_build(name, lambda export: _naive_ocp(n_obs, N, dt, name, export))
    return solver, build_s


class NaiveAcadosMpc(OuterController):
    kind = "naive-acados"

    def __init__(self, model, bounds, scenario, target, horizon_steps=None, step_s=None):
        """``target``: the scenario's reference source (the terminal sets are made for
        it; each step's reference comes with ``compute``)."""
        cfg, lim = scenario.controller.gmpc, scenario.limits
        if lim.force_frame != "world":
            raise ScenarioError(
                "limits.force_frame", "'world' (benchmark controllers)", lim.force_frame
            )
        self.model, self.bounds, self.cfg = model, bounds, cfg
        self.N = int(horizon_steps or cfg.horizon_steps)
        self.dt = float(step_s or cfg.step_s)
        self.m, self.g = model.mass_total_kg, model.gravity_mps2
        plan = PlanLimits.from_scenario(scenario, model)
        term_r, term_t = terminal_sets(scenario, model, plan, target)
        self._rot = rotational_ocp(disturbance=False, lag=False)
        self._trans = translational_ocp(
            len(plan.obstacles), "world", lag=False, terminal_curvature=False
        )
        t0 = time.perf_counter()
        self._s, self.build_time_s = _load_solver(len(plan.obstacles), self.N, self.dt)
        gains, w = scenario.controller.geometric, cfg.weights
        self._fixed_rot = dict(
            M=model.inertia_total_kgm2,
            M_inv=np.linalg.inv(model.inertia_total_kgm2),
            dt=self.dt,
            k1=gains.k1_per_s,
            h11=w.h11,
            eps_r=term_r.level,
        )
        self._fixed_trans = dict(
            m=self.m, g=self.g, dt=self.dt, k3=gains.k3_per_s, h21=w.h21, h22=w.h22
        )
        self._fixed_trans["eps_t"] = term_t.level
        for j, (c, rho) in enumerate(plan.obstacles):
            self._fixed_trans[f"obstacle{j}"] = np.concatenate([c, [rho]])
        self._configure(plan, term_r, term_t, math.cos(math.radians(lim.tilt_max_deg)))
        self.setup_time_s = time.perf_counter() - t0
        self.reset()

    def _configure(self, plan: PlanLimits, term_r, term_t, cos_tilt: float) -> None:
        """Weights, bounds and slack penalties (fixed during a run)."""
        s, N, dt, cfg, n_obs = self._s, self.N, self.dt, self.cfg, len(plan.obstacles)
        W_r, W_r_e = rotational_weights(cfg.weights, dt, term_r.weight_scale)
        W_t0, W_t, W_t_e = translational_weights(
            cfg.weights, dt, term_t.weight_scale, cfg.weights.force_rate
        )
        rho2 = [rho**2 for _, rho in plan.obstacles]
        lh_state = np.array([-1.0, cos_tilt, *rho2])
        uh_state = np.array([plan.speed_mps**2, 2.0, *[_BIG] * n_obs])
        mg, Fz = self.m * self.g, plan.force_z_n
        ws, wt = cfg.state_slack_weight, cfg.terminal_slack_weight
        for i in range(N):
            s.cost_set(i, "W", scipy.linalg.block_diag(W_r, W_t0 if i == 0 else W_t) / dt)
            s.constraints_set(i, "lbu", np.array([-mg - Fz]))
            s.constraints_set(i, "ubu", np.array([-mg + Fz]))
            s.constraints_set(i, "lh", np.concatenate([[-1.0, -1.0], lh_state]))
            s.constraints_set(
                i, "uh", np.concatenate([[plan.torque_nm**2, plan.force_h_n**2], uh_state])
            )
            for f in ("zl", "zu", "Zl", "Zu"):
                s.cost_set(i, f, ws * np.ones(2 + n_obs))  # acados scales these by dt
        s.cost_set(N, "W", scipy.linalg.block_diag(W_r_e, W_t_e))
        s.constraints_set(N, "lh", np.concatenate([[-1.0, -1.0], lh_state]))
        s.constraints_set(N, "uh", np.concatenate([[term_r.level, term_t.level], uh_state]))
        for f in ("zl", "zu", "Zl", "Zu"):
            s.cost_set(N, f, np.concatenate([[wt, wt], ws * np.ones(2 + n_obs)]))

    def reset(self, trim: HoverTrim | None = None) -> None:
        """``trim``: the previous input starts at the held command (no estimator here)."""
        self._first, self._ref_key = True, None
        trim = trim or HoverTrim.nominal(self.m, self.g)
        self._u_prev = trim.as_input()  # (F world, tau body)
        self._times: list[float] = []
        self._failures = 0

    def _params(self, ref: Reference) -> np.ndarray:
        p_rot = self._rot.layout.pack(R_ref=ref.R, w_ref=ref.w_radps, **self._fixed_rot)
        p_trans = self._trans.layout.pack(
            p_ref=ref.p_m,
            v_ref=ref.v_mps,
            a_ref=ref.a_mps2,
            F_prev=self._u_prev[0:3],
            **self._fixed_trans,
        )
        return np.concatenate([p_rot, p_trans])

    def compute(self, state: PlatformState, reference: ReferenceSource) -> ControlOutput:
        ref = reference.at(state.t_s)
        s, N = self._s, self.N
        x0 = np.concatenate([state.R.ravel(), state.w_radps, state.p_m, state.v_mps])
        t0 = time.perf_counter()
        if self._first:
            s.reset()
            for i in range(N + 1):
                s.set(i, "x", x0)
            for i in range(N):
                s.set(i, "u", self._u_prev)
        s.constraints_set(0, "lbx", x0)
        s.constraints_set(0, "ubx", x0)
        key = (ref.p_m.tobytes(), ref.R.tobytes(), ref.v_mps.tobytes(), ref.w_radps.tobytes())
        if key != self._ref_key:
            p = self._params(ref)
            for i in range(N + 1):
                s.set(i, "p", p)
            self._ref_key = key
        elif self.cfg.weights.force_rate > 0:
            s.set(0, "p", self._params(ref))  # F_prev is weighted at stage 0
        iters = self.cfg.first_step_sqp_iterations if self._first else 1
        u, status = s.get(0, "u"), 0
        for _ in range(iters):
            status = s.solve()
            u_new = s.get(0, "u")
            done = status not in (0, 2) or np.max(np.abs(u_new - u)) < 1e-8
            u = u_new
            if done:
                break
        self._times.append(time.perf_counter() - t0)
        ok = status in (0, 2) and np.all(np.isfinite(u))
        if ok:
            self._first = False
        else:
            self._failures += 1
            self._first = True  # start cold (to convergence) next time
            u = self._u_prev
        u_raw = np.concatenate([state.R.T @ u[0:3], u[3:6]])
        u_out = self.bounds.project(u_raw, state.R)
        self._u_prev = np.concatenate([state.R @ u_out[0:3], u_out[3:6]]) if ok else u
        info = {"solve_time_ms": self._times[-1] * 1e3, "status": int(status)}
        return ControlOutput(u_out, u_raw, info)

    def stats(self) -> dict:
        return solve_time_stats(
            "acados SQP-RTI (Gauss-Newton), HPIPM; one OCP on R^18, ERK (naive)",
            self._times,
            self._failures,
            self.N,
            self.dt,
            self.setup_time_s,
        )
