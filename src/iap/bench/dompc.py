"""gmpc's OCP (8) in do-mpc with IPOPT: the benchmark's second comparison.

The identical problem to ``gmpc`` (:mod:`iap.control.gmpc`), written with do-mpc 5.1
(the optional ``bench`` extra) and solved to convergence by IPOPT at every step:

- a discrete do-mpc model, x = (x_rot (R0 row-major, w0), x_trans (p0, v0)),
  u = (tau0 body, F world); its update is gmpc's own discrete dynamics
  (``rotational_ocp().fn("x_next")``, ``translational_ocp(n, "world").fn("x_next")``:
  RK4 for w, the Cayley step for R, exact for (p, v)) with gmpc's packed parameter
  vectors as time-varying parameters (tvp);
- cost: lterm = 1/2 y^T W y of gmpc's residuals and weights (dt included), mterm =
  1/2 y_e^T W_e y_e; the force-rate row is weighted at stage 0 only (a tvp);
- hard: box bounds on u, the torque polytope and the force polygon (linear
  ``set_nl_cons``; the polygon and the speed polytope turned, as gmpc does, so that
  a vertex points from the first measured position to the target -- fixed then,
  where gmpc turns them again when the direction of travel turns by over 3 deg);
- soft (``set_nl_cons(..., soft_constraint=True)``): the speed polytope, the tilt and
  the obstacles, each with gmpc's slack weight, and the terminal sets
  sqrt(V / eps) <= 1 with gmpc's terminal weight.
do-mpc puts its constraints on (x_k, u_k), k = 0..N-1, and has no nonlinear terminal
constraints. Here the state constraints are written on x_{k+1} = f(x_k, u_k) instead:
that covers nodes 1..N, exactly gmpc's set (x_0 is fixed), and a tvp that is 1/dt on
the last interval and 1 elsewhere scales each violation there so that the per-node
penalty equals gmpc's (ws dt on nodes 1..N-1, ws at N); the terminal-set constraint
is multiplied by a tvp that is 1 on the last interval only. Difference from gmpc's
penalties: do-mpc's slacks carry an L1 penalty only (gmpc's acados solver adds an L2
term of the same weight); both are exact penalties.
IPOPT: print level 0, warm start from do-mpc's previous solution (its default, not
shifted). A solve whose IPOPT status is not success reuses the previous input and is
counted. The NLP is built on the first ``compute`` (it needs the alignment direction).
"""

from __future__ import annotations

import math
import time
import warnings

import casadi as ca
import numpy as np

from iap.control.base import (
    ControlOutput,
    HoverTrim,
    OuterController,
    PlatformState,
)
from iap.control.gmpc.plan import PlanLimits, terminal_sets
from iap.control.gmpc.polytope import ball_polytope, disc_polygon
from iap.control.gmpc.problem import (
    N_FORCE_SIDES,
    N_SPEED_FACETS,
    N_TORQUE_FACETS,
    rotational_ocp,
    rotational_weights,
    translational_ocp,
    translational_weights,
)
from iap.control.solver_stats import solve_time_stats
from iap.errors import ScenarioError
from iap.reference import Reference, ReferenceSource


class DoMpcController(OuterController):
    kind = "do-mpc"

    def __init__(self, model, bounds, scenario, target, horizon_steps=None, step_s=None):
        """``target``: the scenario's reference source (the terminal sets are made for
        it; each step's reference comes with ``compute``)."""
        cfg, lim = scenario.controller.gmpc, scenario.limits
        if lim.force_frame != "world":
            raise ScenarioError("limits.force_frame", "'world' (benchmark)", lim.force_frame)
        self.model, self.bounds, self.cfg = model, bounds, cfg
        self.N = int(horizon_steps or cfg.horizon_steps)
        self.dt = float(step_s or cfg.step_s)
        self.m, self.g = model.mass_total_kg, model.gravity_mps2
        t0 = time.perf_counter()
        self.plan = PlanLimits.from_scenario(scenario, model)
        self.term_r, self.term_t = terminal_sets(scenario, model, self.plan, target)
        self.cos_tilt = math.cos(math.radians(lim.tilt_max_deg))
        self._rot = rotational_ocp(disturbance=False, lag=False)
        self._trans = translational_ocp(
            len(self.plan.obstacles), "world", lag=False, terminal_curvature=False
        )
        gains, w = scenario.controller.geometric, cfg.weights
        self._fixed_rot = dict(
            M=model.inertia_total_kgm2,
            M_inv=np.linalg.inv(model.inertia_total_kgm2),
            dt=self.dt,
            k1=gains.k1_per_s,
            h11=w.h11,
            eps_r=max(self.term_r.level, 1e-9),
        )
        self._fixed_trans = dict(m=self.m, g=self.g, dt=self.dt, k3=gains.k3_per_s)
        self._fixed_trans.update(h21=w.h21, h22=w.h22, eps_t=max(self.term_t.level, 1e-9))
        for j, (c, rho) in enumerate(self.plan.obstacles):
            self._fixed_trans[f"obstacle{j}"] = np.concatenate([c, [rho]])
        self.setup_time_s = time.perf_counter() - t0
        self._mpc, self.build_time_s = None, 0.0
        self.reset()

    def _build(self, direction: np.ndarray) -> None:
        """The do-mpc model and MPC (set-up time is reported apart from solve times)."""
        with warnings.catch_warnings():  # its optional features (ONNX, OPC UA) are absent
            warnings.simplefilter("ignore", UserWarning)
            import do_mpc

        t0 = time.perf_counter()
        cfg, N, dt, plan = self.cfg, self.N, self.dt, self.plan
        rot, trans = self._rot, self._trans
        mdl, v = do_mpc.model.Model("discrete"), {}
        for kind, name, size in (
            ("_x", "x_rot", 12),
            ("_x", "x_trans", 6),
            ("_u", "tau", 3),
            ("_u", "F", 3),
            ("_tvp", "p_rot", rot.p.shape[0]),
            ("_tvp", "p_trans", trans.p.shape[0]),
            ("_tvp", "w_rate", 1),  # the force-rate weight (stage 0 only)
            ("_tvp", "scale", 1),  # 1/dt on the last interval, else 1
            ("_tvp", "last", 1),  # 1 on the last interval, else 0
        ):
            v[name] = mdl.set_variable(kind, name, (size, 1))
        mdl.set_rhs("x_rot", rot.fn("x_next")(v["x_rot"], v["tau"], v["p_rot"]))
        mdl.set_rhs("x_trans", trans.fn("x_next")(v["x_trans"], v["F"], v["p_trans"]))
        mdl.setup()  # replaces the symbols: cost and constraints use the new ones
        x_r, x_t, tau, F = mdl.x["x_rot"], mdl.x["x_trans"], mdl.u["tau"], mdl.u["F"]
        p_r, p_t = mdl.tvp["p_rot"], mdl.tvp["p_trans"]
        w_rate, scale, last = mdl.tvp["w_rate"], mdl.tvp["scale"], mdl.tvp["last"]
        xr_next = rot.fn("x_next")(x_r, tau, p_r)
        xt_next = trans.fn("x_next")(x_t, F, p_t)

        mpc = do_mpc.controller.MPC(mdl)
        mpc.settings.n_horizon, mpc.settings.t_step = N, dt
        mpc.settings.store_full_solution = False
        mpc.settings.supress_ipopt_output()
        W_r, W_r_e = rotational_weights(cfg.weights, dt, self.term_r.weight_scale)
        _, W_t, W_t_e = translational_weights(cfg.weights, dt, self.term_t.weight_scale, 0.0)
        y_r, y_t = rot.fn("y")(x_r, tau, p_r), trans.fn("y")(x_t, F, p_t)
        ye_r, ye_t = rot.fn("y_e")(x_r, p_r), trans.fn("y_e")(x_t, p_t)
        lterm = 0.5 * (_quad(y_r, W_r) + _quad(y_t, W_t)) + dt * w_rate * ca.sumsqr(y_t[9:12])
        mpc.set_objective(lterm=lterm, mterm=0.5 * (_quad(ye_r, W_r_e) + _quad(ye_t, W_t_e)))
        mpc.set_rterm(tau=0.0, F=0.0)

        mg, tm, Fh, Fz = self.m * self.g, plan.torque_nm, plan.force_h_n, plan.force_z_n
        for side, sign in (("lower", -1.0), ("upper", 1.0)):
            mpc.bounds[side, "_u", "tau"] = sign * tm * np.ones(3)
            mpc.bounds[side, "_u", "F"] = np.array([sign * Fh, sign * Fh, -mg + sign * Fz])
        d = direction / np.linalg.norm(direction)
        tau_n, tau_b = ball_polytope(N_TORQUE_FACETS, tm)
        mpc.set_nl_cons("torque", ca.mtimes(ca.DM(tau_n), tau), ub=tau_b)
        f_n, f_b = disc_polygon(N_FORCE_SIDES, Fh, math.atan2(d[1], d[0]))
        mpc.set_nl_cons("force_h", ca.mtimes(ca.DM(f_n), F[0:2]), ub=f_b)
        ws, wt = cfg.state_slack_weight * dt, cfg.terminal_slack_weight
        v_n, v_b = ball_polytope(N_SPEED_FACETS, plan.speed_mps, d)
        state_cons = {
            "speed": ca.mtimes(ca.DM(v_n), xt_next[3:6]) - v_b,
            "tilt": self.cos_tilt - xr_next[8],
        }
        if plan.obstacles:  # world frame: trans.h is the obstacles, 1 - |p - c|^2 / rho^2
            state_cons["obstacles"] = trans.fn("h")(xt_next, F, p_t)
        for name, expr in state_cons.items():
            mpc.set_nl_cons(name, scale * expr, ub=0.0, soft_constraint=True, penalty_term_cons=ws)
        terminal = ca.vertcat(rot.fn("h_e")(xr_next, p_r)[0], trans.fn("h_e")(xt_next, p_t)[0])
        mpc.set_nl_cons(
            "terminal", last * (terminal - 1.0), ub=0.0, soft_constraint=True, penalty_term_cons=wt
        )

        self._tvp = mpc.get_tvp_template()
        for k in range(N + 1):
            self._tvp["_tvp", k, "w_rate"] = cfg.weights.force_rate if k == 0 else 0.0
            self._tvp["_tvp", k, "scale"] = 1.0 / dt if k == N - 1 else 1.0
            self._tvp["_tvp", k, "last"] = 1.0 if k == N - 1 else 0.0
        mpc.set_tvp_fun(lambda t_now: self._tvp)
        with warnings.catch_warnings():  # do-mpc's own checks call numpy on casadi values
            warnings.simplefilter("ignore", FutureWarning)
            mpc.setup()
        self._mpc = mpc
        self.build_time_s = time.perf_counter() - t0

    def reset(self, trim: HoverTrim | None = None) -> None:
        """``trim``: the previous input starts at the held command (no estimator here)."""
        self._first, self._ref_key = True, None
        trim = trim or HoverTrim.nominal(self.m, self.g)
        self._u_prev = trim.as_input()  # (F world, tau body)
        self._times: list[float] = []
        self._failures = 0

    def _set_params(self, ref: Reference) -> None:
        p_rot = self._rot.layout.pack(R_ref=ref.R, w_ref=ref.w_radps, **self._fixed_rot)
        p_trans = self._trans.layout.pack(
            p_ref=ref.p_m,
            v_ref=ref.v_mps,
            a_ref=ref.a_mps2,
            F_prev=self._u_prev[0:3],
            **self._fixed_trans,
        )
        for k in range(self.N + 1):
            self._tvp["_tvp", k, "p_rot"] = p_rot
            self._tvp["_tvp", k, "p_trans"] = p_trans

    def compute(self, state: PlatformState, reference: ReferenceSource) -> ControlOutput:
        ref = reference.at(state.t_s)
        if self._mpc is None:
            direction = ref.p_m - state.p_m
            if np.linalg.norm(direction) < 0.3:  # as gmpc: too close to tell a direction
                direction = np.array([1.0, 0.0, 0.0])
            self._build(direction)
        mpc = self._mpc
        x0 = mpc.model._x(0)
        x0["x_rot"] = np.concatenate([state.R.ravel(), state.w_radps])
        x0["x_trans"] = np.concatenate([state.p_m, state.v_mps])
        x0 = x0.cat.full()
        t0 = time.perf_counter()
        if self._first:
            mpc.x0 = x0
            u0 = mpc.model._u(0)
            u0["F"], u0["tau"] = self._u_prev[0:3], self._u_prev[3:6]
            mpc.u0 = u0.cat.full()
            mpc.set_initial_guess()
            self._first = False
        key = (ref.p_m.tobytes(), ref.R.tobytes(), ref.v_mps.tobytes(), ref.w_radps.tobytes())
        if key != self._ref_key or self.cfg.weights.force_rate > 0:
            self._set_params(ref)
            self._ref_key = key
        u_opt = mpc.model._u(mpc.make_step(x0))
        self._times.append(time.perf_counter() - t0)
        u = np.concatenate([u_opt["F"].full().ravel(), u_opt["tau"].full().ravel()])
        ok = bool(mpc.solver_stats["success"]) and np.all(np.isfinite(u))
        if not ok:
            self._failures += 1
            u = self._u_prev
        u_raw = np.concatenate([state.R.T @ u[0:3], u[3:6]])
        u_out = self.bounds.project(u_raw, state.R)
        if ok:
            self._u_prev = np.concatenate([state.R @ u_out[0:3], u_out[3:6]])
        info = {
            "solve_time_ms": self._times[-1] * 1e3,
            "status": mpc.solver_stats["return_status"],
            "ipopt_iterations": int(mpc.solver_stats["iter_count"]),
        }
        return ControlOutput(u_out, u_raw, info)

    def stats(self) -> dict:
        return solve_time_stats(
            "do-mpc 5.1, IPOPT (MUMPS) to convergence; gmpc's discrete model",
            self._times,
            self._failures,
            self.N,
            self.dt,
            self.setup_time_s + self.build_time_s,
        )


def _quad(y, W: np.ndarray):
    """y^T W y for a constant W."""
    return ca.mtimes([y.T, ca.DM(W), y])
