"""The `gmpc` outer controller: the geometric MPC (8) solved in real time.

Each outer step:
1. the horizon's reference is the run's source previewed at t + i dt
   (:meth:`iap.reference.ReferenceSource.preview`: the scenario's trajectory, or a
   ground station's or a descent's target extrapolated with its own rates);
2. the warm start is the previous solution shifted by the time that passed (linear
   interpolation between nodes: the control period need not be a multiple of dt);
3. the rotational OCP is solved, then the translational one (with the planned
   attitude as a parameter when U is read in the body frame), each by SQP-RTI
   (one Gauss-Newton SQP iteration, HPIPM) -- to convergence on the first step;
4. safety: a solve that fails, returns NaN or (when enforced) exceeds its time
   budget is replaced by
   the previous solution's input at this time (shifted), else by the terminal laws
   (10), (14); either way the output is projected into U. Fallbacks are counted.
Feasibility from any initial error comes from softening: every state and terminal
constraint has an exact (L1) penalty, so the OCP always has a solution, and it equals
the hard-constrained one whenever that exists. Each step logs whether the terminal
constraints held exactly (their slacks are zero).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from iap.control.actuator_lag import identify_actuator_lag
from iap.control.base import (
    ControlOutput,
    HoverTrim,
    OuterController,
    PlatformState,
)
from iap.control.disturbance_observer import WrenchEstimator
from iap.control.force_split import ForceSplitFilter
from iap.control.geometric import terminal_wrench
from iap.control.gmpc.acados_solver import H_LOWER, AcadosChannelSolver, FailoverChannelSolver
from iap.control.gmpc.backend import BackendFactory, ChannelBackend, SolveStatus, StepStatus
from iap.control.gmpc.ipopt_solver import IpoptChannelSolver
from iap.control.gmpc.plan import PlanLimits, terminal_sets
from iap.control.gmpc.polytope import ball_polytope, disc_polygon
from iap.control.gmpc.problem import (
    N_FORCE_SIDES,
    N_LEAD_ROWS,
    N_SPEED_FACETS,
    N_TORQUE_FACETS,
    rotational_ocp,
    rotational_weights,
    translational_ocp,
    translational_weights,
)
from iap.control.gmpc.settings import geometric_gains, gmpc_settings, outer_rate_hz
from iap.control.gmpc.terminal import TerminalSet
from iap.control.gmpc.warm_start import compile_kernel, shifted_rows
from iap.control.gmpc.working_set import WorkingSetRows, blocks_of
from iap.control.solver_stats import solve_time_stats
from iap.errors import FieldError
from iap.model.platform import PlatformModel
from iap.model.types import FloatArray
from iap.model.wrench_set import WrenchBounds
from iap.reference import Reference, ReferenceSource
from iap.so3 import E3

if TYPE_CHECKING:
    from iap.control.gmpc.reconfigure import CacheKey, Reconfigured
    from iap.scenario.schema import Scenario

SLACK_TOL = 1e-6  # a terminal slack below this counts as "held exactly"
#: A channel without a terminal set (level 0) keeps its terminal row sqrt(V / eps) <= b
#: with eps = 1 and b open (-H_LOWER), so that the row never binds. With a vanishing eps
#: instead, the row's gradient grows as 1/sqrt(eps) and HPIPM stopped at its iteration
#: limit on every QP (U in the body frame, docs/gmpc.md, Known limits).
NO_SET_LEVEL, NO_SET_BOUND = 1.0, -H_LOWER
FALLBACK_NONE, FALLBACK_SHIFTED, FALLBACK_TERMINAL_LAW = 0, 1, 2
ALIGN_TOLERANCE_DEG = 3.0  # re-align the polytopes when the travel direction turns more
#: The largest multiplier (x the terminal slack's L1 weight) the terminal row's
#: curvature takes (problem.terminal_curvature_rows). The multiplier grows with the
#: slack through its quadratic penalty, so the term's tangential stiffness, lam / g,
#: stays at about that weight however far the terminal state is from the set. Far out
#: the full term made HPIPM's QPs stop at their iteration limit (fast mode) or at a
#: minimal step (robust mode) in paper-sim's first 2.3 s; capped, the term shrinks as
#: 1 / g there and none did. Near the set it is whole: paper-flight's approach, where
#: the plan alternated, binds with multipliers of 4.5-5.3 x that weight. Any weight
#: leaves the iteration's fixed points where they are; this one only sets how it gets
#: there (docs/gmpc.md, "Sixth pass").
TERMINAL_CURVATURE_LAM_MAX = 10.0

#: The channel solvers by ``backend`` name: each class is a ChannelBackend built as
#: ``cls(channel OCP, horizon, tag)``. Adding a backend: its class and one entry here.
BACKENDS: dict[str, BackendFactory] = {
    "acados": FailoverChannelSolver,  # real time
    "ipopt": IpoptChannelSolver,  # the same problem solved to convergence (reference)
}

# the last good step: (t s, X_rot, U_rot, X_trans, U_trans)
_Solution = tuple[float, FloatArray, FloatArray, FloatArray, FloatArray]


class GmpcController(OuterController):
    kind = "gmpc"
    # the reference already in the solvers (see _reference_unchanged); None: send it
    _last_ref_key: tuple[bytes, ...] | None

    def __init__(
        self,
        model: PlatformModel,
        bounds: WrenchBounds,
        scenario: Scenario,
        target: ReferenceSource,
        backend: str = "acados",
    ) -> None:
        """``target``: the scenario's target as the loop built it (the terminal sets are
        made for it; each step's reference comes with ``compute``). ``backend``:
        "acados" (real time) or "ipopt" (the same problem solved to convergence at
        every step: the reference for benchmarks and tests); :data:`BACKENDS`."""
        if backend not in BACKENDS:  # before the set-up's seconds of work
            raise FieldError("backend", f"one of {', '.join(BACKENDS)}", backend)
        self.model, self.scenario = model, scenario
        self.target = target
        cfg = self.cfg = gmpc_settings(scenario)
        self.bounds = _commanded_bounds(bounds, cfg.thrust_gain_max)
        self.gains = geometric_gains(scenario)
        lim = scenario.limits
        self.N, self.dt = cfg.horizon_steps, cfg.step_s
        self.period_s = 1.0 / outer_rate_hz(scenario)
        self.budget_s = cfg.time_budget_s or self.period_s
        self.m = model.mass_total_kg
        self.g = model.gravity_mps2
        self.M = model.inertia_total_kgm2
        self.frame = lim.force_frame
        self.plan = PlanLimits.from_scenario(scenario, model)
        self.lag = identify_actuator_lag(scenario, model)
        self.with_lag = cfg.actuator_lag
        split = None
        if cfg.observer_force_split and self.with_lag:  # the lag model carries d_F
            split = ForceSplitFilter(
                self.period_s,
                cfg.observer_time_constant_s,
                cfg.observer_force_noise_n,
                cfg.observer_force_prior_n,
                cfg.observer_gain_error,
                self.m * self.g,
            )
        self.estimator = WrenchEstimator(
            self.m,
            self.M,
            self.g,
            self.lag,
            cfg.observer_time_constant_s if cfg.disturbance_observer else None,
            split,
        )
        self.rot_ocp = rotational_ocp(lag=self.with_lag)
        W = self.plan.producible
        self.n_w = 0 if W is None else len(W.force_bounds)
        self.trans_ocp = translational_ocp(
            len(self.plan.obstacles), self.frame, self.n_w, lag=self.with_lag
        )
        # the translational parameters carry the planned attitude: U in the body frame,
        # or the force estimate's body-fixed part (set after the rotational solve)
        self._plan_in_trans = self.frame == "body" or self.estimator.split is not None
        # ... and the mass m_t / (1 + gamma) (U in the body frame is set about m_t's
        # hover, so there the thrust-to-mass error stays in the force)
        self._plan_mass = self.frame == "world" and self.estimator.split is not None
        self._rot_layout, self._trans_layout = self._rot_row_layout(), self._trans_row_layout()
        # the working sets of facets (iap.control.gmpc.working_set); IPOPT carries all.
        # Every block but the lead rows is a polytope's facets, screened.
        screen = backend == "acados"
        keep = cfg.facet_working_set if screen else 0
        self._ws_rot, self._ws_trans = (
            WorkingSetRows(
                blocks_of([(k, s.stop - s.start, k != "lead") for k, s in rows.items()], keep),
                self.N,
                ocp.x.shape[0],
                3,
            )
            for rows, ocp in (
                (self._rot_layout, self.rot_ocp),
                (self._trans_layout, self.trans_ocp),
            )
        )
        compile_kernel()  # the warm start's, before the first step (the working sets': above)
        self._use_terminal_sets(*terminal_sets(scenario, model, self.plan, target))
        t0 = time.perf_counter()
        solver_cls = BACKENDS[backend]
        self.backend = backend
        rot_rows = dataclasses.replace(self.rot_ocp, ng=self._ws_rot.n_rows)
        self._n_soft_trans = self._ws_trans.soft_rows(self.trans_ocp.ng_soft)
        trans_rows = dataclasses.replace(
            self.trans_ocp, ng=self._ws_trans.n_rows, ng_soft=self._n_soft_trans
        )
        self.rot: ChannelBackend = solver_cls(rot_rows, self.N, f"rot|lag{int(self.with_lag)}")
        self.trans: ChannelBackend = solver_cls(
            trans_rows,
            self.N,
            f"trans|{self.frame}|{len(self.plan.obstacles)}|{self.n_w}|lag{int(self.with_lag)}",
        )
        self.setup_time_s = time.perf_counter() - t0
        # one SQP-RTI iteration per step: the terminal row's curvature goes into its QP
        self._rti = not self.trans.converges and cfg.iterations_per_step == 1
        curv = self.trans_ocp.layout.slices()
        self._curv_lam, self._curv_z = curv["curv_lam"].start, curv["curv_z"]
        self._z_e = self.trans_ocp.evaluator("z_e")
        self._h_e_rot, self._h_e_trans = (
            o.evaluator("h_e") for o in (self.rot_ocp, self.trans_ocp)
        )
        # excluded set -> Reconfigured (reconfigure)
        self._reconfig_cache: dict[CacheKey, Reconfigured] = {}
        self._stacked = _StackedReferences()
        # what reconfigure() returns to when every sub-UAV flies again
        self._plan_full = (self.plan, self.terminal_r, self.terminal_t, self.bounds)
        self._reconfigurations: list[dict[str, Any]] = []
        self._reconfig_times_s: list[float] = []  # wall clock, apart (replays skip it)
        self._configure()
        self.reset()

    # ---- set-up -----------------------------------------------------------------------
    def _rot_row_layout(self) -> dict[str, slice]:
        """Rows of the rotational C x + D u <= ug (all hard): the command in U's torque
        polytope; with the lag model the applied torque in it and the command's lead
        on the applied torque."""
        lag = self.with_lag
        return _consecutive(
            [
                ("torque", N_TORQUE_FACETS),
                ("applied", N_TORQUE_FACETS if lag else 0),
                ("lead", N_LEAD_ROWS if lag else 0),
            ],
            self.rot_ocp.ng,
        )

    def _trans_row_layout(self) -> dict[str, slice]:
        """Rows of the translational C x + D u <= ug: speed and the command's lead on
        F_a (both soft, in that order: acados softens the leading rows), U's force
        polygon (world frame), the producible force facets (hard)."""
        return _consecutive(
            [
                ("speed", N_SPEED_FACETS),  # soft
                ("lead", N_LEAD_ROWS if self.with_lag else 0),  # soft
                ("sides", N_FORCE_SIDES if self.frame == "world" else 0),
                ("producible", self.n_w),
            ],
            self.trans_ocp.ng,
        )

    def _rot_rows(
        self, normals: FloatArray, bounds: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(C, D, ug) of the rotational rows: the command in U's torque polytope; with
        the lag model also the applied torque tau_a (state 12-14) in it and the
        command's lead |tau - tau_a|_inf <= torque_lead_max_nm."""
        rows, nx = self._rot_layout, self.rot_ocp.x.shape[0]
        C, D = np.zeros((self.rot_ocp.ng, nx)), np.zeros((self.rot_ocp.ng, 3))
        ug = np.zeros(self.rot_ocp.ng)
        D[rows["torque"]], ug[rows["torque"]] = normals, bounds
        if self.with_lag:
            eye = np.eye(3)
            C[rows["applied"], 12:15], ug[rows["applied"]] = normals, bounds
            C[rows["lead"], 12:15] = np.vstack([eye, -eye])
            D[rows["lead"]] = np.vstack([-eye, eye])
            ug[rows["lead"]] = self.cfg.torque_lead_max_nm
        return C, D, ug

    def _applied_torque_state(self) -> np.ndarray:
        """The lag model's applied torque, scaled into U's torque polytope if it left
        it (a model state: then holding tau = tau_a keeps every row feasible)."""
        normals, bounds = self._tau_polytope
        T_a: FloatArray = self.estimator.T_a
        worst = float(np.max(normals @ T_a / bounds))
        return T_a / worst if worst > 1.0 else T_a

    def _use_terminal_sets(self, terminal_r: TerminalSet, terminal_t: TerminalSet) -> None:
        self.terminal_r, self.terminal_t = terminal_r, terminal_t
        self._has_sets = terminal_r.level > 0.0 and terminal_t.level > 0.0
        self.eps_r, self._bound_r = _terminal_row(terminal_r)
        self.eps_t, self._bound_t = _terminal_row(terminal_t)

    def _configure(self) -> None:
        """Weights, bounds, polytopes and slack penalties (fixed during a run)."""
        self._ws_rot.invalidate()  # every row is sent again on the next step
        self._ws_trans.invalidate()
        self._configure_rot()
        self._configure_trans()
        # the polytopes are turned afresh on the next step
        self._alignment: FloatArray | None = None
        self._fixed_parameters()

    def _configure_rot(self) -> None:
        """The rotational channel's weights (Proposition 1), U's torque bound tau_m
        (N m: box and polytope rows), the soft tilt bound e3^T R e3 >= cos(tilt_max)
        and the soft roll and pitch rate bound (plan.tilt_rate_bound_radps)."""
        cfg, N, dt, r = self.cfg, self.N, self.dt, self.rot
        W_r, W_r_e = rotational_weights(cfg.weights, dt, self.terminal_r.weight_scale)
        ws, wt = cfg.state_slack_weight, cfg.terminal_slack_weight
        tau = self.plan.torque_nm  # U's tau_m; smaller after a reconfiguration
        cos_tilt = math.cos(math.radians(self.scenario.limits.tilt_max_deg))
        tau_normals, tau_bounds = ball_polytope(N_TORQUE_FACETS, tau)
        self._tau_polytope = (tau_normals, tau_bounds)
        C_r, D_r, ug_r = self._rot_rows(tau_normals, tau_bounds)
        ug_stages = np.tile(ug_r, (N, 1))
        if self.with_lag:  # the applied torque at stage 0 is the state's
            ug_stages[0, self._rot_layout["applied"]] = -H_LOWER
        self._ws_rot.set_rows(C_r, D_r, ug_stages)  # sent per step (working sets)
        # soft state bounds (bx_idx): the tilt's cosine, then |w_x|, |w_y| (1e3: open)
        w_tilt = min(self.plan.tilt_rate_radps, 1e3)
        lbx, ubx = np.array([cos_tilt, -w_tilt, -w_tilt]), np.array([2.0, w_tilt, w_tilt])
        for i in range(N):
            r.set_cost(i, "W", W_r)
            r.set_constraint(i, "lbu", -tau * np.ones(3))
            r.set_constraint(i, "ubu", tau * np.ones(3))
            if i > 0:
                r.set_constraint(i, "lbx", lbx)
                r.set_constraint(i, "ubx", ubx)
                for f in ("zl", "zu", "Zl", "Zu"):
                    r.set_cost(i, f, ws * dt * np.ones(len(lbx)))
        r.set_cost(N, "W", W_r_e)
        r.set_constraint(N, "uh", np.array([self._bound_r]))
        r.set_constraint(N, "lbx", lbx)
        r.set_constraint(N, "ubx", ubx)
        for f in ("zl", "zu", "Zl", "Zu"):
            r.set_cost(N, f, np.array([*(ws * np.ones(len(lbx))), wt]))

    def _configure_trans(self) -> None:
        """The translational channel's weights (Proposition 2), U's force box (N; in
        the body frame a loose box, the round bound being in h) and the obstacles' and
        the terminal set's bounds with their slack penalties."""
        cfg, N, dt, t = self.cfg, self.N, self.dt, self.trans
        W_t0, W_t, W_t_e = translational_weights(
            cfg.weights, dt, self.terminal_t.weight_scale, cfg.weights.force_rate
        )
        ws, wt = cfg.state_slack_weight, cfg.terminal_slack_weight
        Fh, Fz = self.plan.force_h_n, self.plan.force_z_n
        mg = self.m * self.g
        n_obs = len(self.plan.obstacles)
        if self.frame == "world":
            lbu_t, ubu_t = np.array([-Fh, -Fh, -mg - Fz]), np.array([Fh, Fh, -mg + Fz])
        else:
            big = Fh + Fz + mg
            lbu_t, ubu_t = -big * np.ones(3), big * np.ones(3)
        n_h_force = 2 if self.frame == "body" else 0
        n_h = self.trans_ocp.h.shape[0]
        for i in range(N):
            t.set_cost(i, "W", W_t0 if i == 0 else W_t)
            t.set_constraint(i, "lbu", lbu_t)
            t.set_constraint(i, "ubu", ubu_t)
            if n_h:
                t.set_constraint(i, "uh", np.concatenate([np.ones(n_h_force), np.zeros(n_obs)]))
                t.set_constraint(i, "lh", H_LOWER * np.ones(n_h))
            for f in ("zl", "zu", "Zl", "Zu"):
                t.set_cost(i, f, ws * dt * np.ones(self._n_soft_trans + n_obs))
        t.set_cost(N, "W", W_t_e)
        t.set_constraint(N, "uh", np.concatenate([[self._bound_t], np.zeros(n_obs)]))
        for f in ("zl", "zu", "Zl", "Zu"):
            t.set_cost(
                N, f, np.concatenate([ws * np.ones(N_SPEED_FACETS), [wt], ws * np.ones(n_obs)])
            )

    def _fixed_parameters(self) -> None:
        """The parameters fixed during a run (masses, step, gains, terminal levels,
        obstacles), packed once into each channel's template."""
        cfg, dt = self.cfg, self.dt
        Fh, Fz = self.plan.force_h_n, self.plan.force_z_n
        self._fixed_rot: dict[str, npt.ArrayLike] = dict(
            M=self.M,
            M_inv=np.linalg.inv(self.M),
            dt=dt,
            k1=self.gains.k1_per_s,
            h11=cfg.weights.h11,
            eps_r=self.eps_r,
        )
        self._fixed_trans: dict[str, npt.ArrayLike] = dict(
            g=self.g,
            dt=dt,
            k3=self.gains.k3_per_s,
            h21=cfg.weights.h21,
            h22=cfg.weights.h22,
            eps_t=self.eps_t,
            curv_lam=0.0,  # stage N's are set per step (_with_terminal_curvature)
            curv_z=np.zeros(6),
        )
        if not self._plan_mass:
            self._fixed_trans["m"] = self.m
        if self.frame == "body":
            self._fixed_trans.update(F_h_max=Fh, F_z_max=Fz)
        if self.with_lag:
            self._fixed_trans["tau_F"] = self.lag.force_s
            self._fixed_rot["tau_T"] = self.lag.torque_s
        for j, (c, rho) in enumerate(self.plan.obstacles):
            self._fixed_trans[f"obstacle{j}"] = np.concatenate([c, [rho]])
        self._rot_params = self.rot_ocp.layout.template(**self._fixed_rot)
        self._trans_params_base = self.trans_ocp.layout.template(**self._fixed_trans)

    def _align_polytopes(self, direction: np.ndarray) -> None:
        """Turn the speed polytope (and the force polygon) so that a vertex, where they
        reach the full bound, points along ``direction`` (the direction of travel)."""
        n = float(np.linalg.norm(direction))
        if n < 0.3:
            if self._alignment is not None:
                return
            direction, n = np.array([1.0, 0.0, 0.0]), 1.0
        d = direction / n
        if self._alignment is not None and float(d @ self._alignment) > math.cos(
            math.radians(ALIGN_TOLERANCE_DEG)
        ):
            return
        self._alignment = d
        N = self.N
        rows, nx = self._trans_layout, self.trans_ocp.x.shape[0]
        v_normals, v_bounds = ball_polytope(N_SPEED_FACETS, self.plan.speed_mps, d)
        C = np.zeros((self.trans_ocp.ng, nx))
        C[rows["speed"], 3:6] = v_normals
        D = np.zeros((self.trans_ocp.ng, 3))
        ug = np.zeros(self.trans_ocp.ng)
        ug[rows["speed"]] = v_bounds
        if self.frame == "world":
            f_normals, f_bounds = disc_polygon(
                N_FORCE_SIDES, self.plan.force_h_n, math.atan2(d[1], d[0])
            )
            D[rows["sides"], 0:2] = f_normals
            ug[rows["sides"]] = f_bounds
        if self.n_w:
            assert self.plan.producible is not None  # n_w rows: W_in is there
            ug[rows["producible"]] = self.plan.producible.force_bounds
        if self.with_lag:  # -(F - F_a) <= lead and (F - F_a) <= lead, per axis
            eye = np.eye(3)
            C[rows["lead"], 6:9] = np.vstack([eye, -eye])
            D[rows["lead"]] = np.vstack([-eye, eye])
            ug[rows["lead"]] = self.plan.force_lead_n
        ug_stages = np.tile(ug, (N, 1))
        ug_stages[0, :N_SPEED_FACETS] = -H_LOWER  # the measured speed is not a decision
        # sent per step (working sets); the producible rows of D are filled per stage by
        # _set_producible_rows
        self._ws_trans.set_rows(C=C, D=D, ug=ug_stages)
        self.trans.set_matrix(N, "C", C[:N_SPEED_FACETS])
        self.trans.set_constraint(N, "lg", H_LOWER * np.ones(N_SPEED_FACETS))
        self.trans.set_constraint(N, "ug", v_bounds)

    def _set_producible_rows(self, X_rot_plan: np.ndarray) -> None:
        """Stage k's force rows A_F R_k^T (world F -> body facets), R_k planned."""
        assert self.plan.producible is not None  # called only with n_w rows
        A = self.plan.producible.force_normals
        R = X_rot_plan[: self.N, 0:9].reshape(self.N, 3, 3)
        self._ws_trans.set_row_block(
            "D", self._trans_layout["producible"], np.matmul(A, R.transpose(0, 2, 1))
        )

    # ---- reconfiguration after a failed sub-UAV (iap.faults; docs/faults.md) ------------
    def reconfigure(
        self,
        active_mask: npt.ArrayLike,
        fixed_thrust_n: Mapping[int, float] | None = None,
        cone_margin_rad: float = 0.0,
    ) -> dict[str, Any]:
        """Plan for the active sub-UAVs only (``active_mask`` (n,) bool; the others push
        nothing, or their stuck thrust ``fixed_thrust_n`` {index: N} along the MP's -z):
        new producible-set facet rows, U's torque bound shrunk to what they can make,
        terminal sets re-certified (:mod:`iap.control.gmpc.reconfigure`). The compiled
        solvers are re-parametrised, not rebuilt. Returns what was done and how long it
        took (``elapsed_s``; ``cached`` when precomputed). ``cone_margin_rad``: the
        active ones are planned this far inside their joint cones."""
        from iap.control.gmpc.reconfigure import cache_key, reconfigured_plan

        t0 = time.perf_counter()
        excluded = np.flatnonzero(~np.asarray(active_mask, dtype=bool)).tolist()
        plan0, tr0, tt0, bounds0 = self._plan_full
        key = cache_key(excluded, fixed_thrust_n, cone_margin_rad)
        cached = key in self._reconfig_cache
        info: dict[str, Any]
        if not excluded:
            self.plan = plan0
            self._use_terminal_sets(tr0, tt0)
            info = {"excluded_sub_uavs": []}
        else:
            if not cached:
                self._reconfig_cache[key] = reconfigured_plan(
                    self.scenario,
                    self.target,
                    self.model,
                    plan0,
                    self.n_w,
                    excluded,
                    fixed_thrust_n,
                    cone_margin_rad,
                )
            rc = self._reconfig_cache[key]
            self.plan = rc.plan
            self._use_terminal_sets(rc.terminal_r, rc.terminal_t)
            info = rc.describe()
        self.bounds = dataclasses.replace(bounds0, torque_norm_max_nm=self.plan.torque_nm)
        self._configure()  # weights, bounds, eps; the polytopes re-aligned next step
        self._last_ref_key = None  # every stage's parameters (eps) are sent again
        info = {k: v for k, v in info.items() if k != "elapsed_s"} | {"cached": cached}
        self._reconfigurations.append(info)
        elapsed = time.perf_counter() - t0
        self._reconfig_times_s.append(elapsed)
        return info | {"elapsed_s": elapsed}

    def precompute_reconfigurations(
        self, can_exclude: Callable[[int], bool], cone_margin_rad: float = 0.0
    ) -> float:
        """Compute every single-failure configuration (lost motor) ahead, as a flight
        computer would; ``can_exclude(i)``: the allocation keeps rank 6 without i.
        Returns the time it took (s)."""
        from iap.control.gmpc.reconfigure import precompute

        t0 = time.perf_counter()
        plan0 = self._plan_full[0]
        self._reconfig_cache.update(
            precompute(
                self.scenario,
                self.target,
                self.model,
                plan0,
                self.n_w,
                can_exclude,
                cone_margin_rad,
                frozenset(self._reconfig_cache),
            )
        )
        return time.perf_counter() - t0

    # ---- the exported C solver (iap.export) -----------------------------------------------
    def acados_solvers(self) -> list[AcadosChannelSolver]:
        """The four compiled solvers, in a fixed order: rotational fast and robust,
        translational fast and robust (the acados backend only)."""
        if not (
            isinstance(self.rot, FailoverChannelSolver)
            and isinstance(self.trans, FailoverChannelSolver)
        ):
            raise FieldError("backend", "acados (the compiled solvers)", self.backend)
        return [self.rot.fast, self.rot.safe, self.trans.fast, self.trans.safe]

    def instrument(self, wrap: Callable[[AcadosChannelSolver, int], Any]) -> None:
        """Route every call to solver i of :meth:`acados_solvers` through ``wrap(solver,
        i)`` (the solver export's recorder), then send the set-up's data again so that
        it passes through the wrappers too."""
        solvers = self.acados_solvers()
        assert isinstance(self.rot, FailoverChannelSolver)
        assert isinstance(self.trans, FailoverChannelSolver)
        wrapped = {id(s): wrap(s, i) for i, s in enumerate(solvers)}
        self.rot.instrument(lambda s: wrapped[id(s)])
        self.trans.instrument(lambda s: wrapped[id(s)])
        self._configure()
        self.reset()

    # ---- run-time ---------------------------------------------------------------------
    def reset(self, trim: HoverTrim | None = None) -> None:
        """``trim``: the wrench that held the platform before t = 0; the lag states and
        the disturbance estimate start converged to it (WrenchEstimator.reset)."""
        self._prev: _Solution | None = None  # (t, X_rot, U_rot, X_trans, U_trans)
        self._last_ref_key = None
        self._solve_times: list[float] = []
        self._fallbacks = {FALLBACK_SHIFTED: 0, FALLBACK_TERMINAL_LAW: 0}
        self._failures = {"status": 0, "nan": 0, "timeout": 0}
        self._terminal_exact_steps = 0
        self._first_exact_t: float | None = None
        self._steps = 0
        self._over_budget = 0
        self.last_status: StepStatus | None = None  # the last step's two solves
        self.estimator.reset(trim)
        self._F_prev = self.estimator.F_a.copy()
        self._terminal_lam = 0.0  # the translational terminal row's last multiplier

    def _trans_params(
        self, refs: Sequence[Reference], R_plan: FloatArray | None = None
    ) -> FloatArray:
        """(len(refs), np): the translational parameters of the stages ``refs`` cover
        (``R_plan``: their planned attitudes, (len, 9) row-major: U's bounds in the body
        frame, the force estimate's body-fixed part turned with the MP)."""
        extra: dict[str, FloatArray] = {}
        if R_plan is not None and self.frame == "body":
            extra["R_body"] = R_plan
        est = self.estimator
        if self.with_lag and est.split is None:
            extra["d_F"] = est.d_F
        elif self.with_lag:
            assert R_plan is not None  # _plan_in_trans: set after the rotational solve
            extra["d_F"] = est.plan_force(R_plan.reshape(-1, 3, 3), self._plan_mass)
            if self._plan_mass:
                extra["m"] = np.array([est.plan_mass()])
        return self._trans_params_base.pack_stages(
            len(refs),
            p_ref=self._stacked(refs, "p_m"),
            v_ref=self._stacked(refs, "v_mps"),
            a_ref=self._stacked(refs, "a_mps2"),
            F_prev=self._F_prev,
            **extra,
        )

    def _reference_unchanged(self, refs: list[Reference]) -> bool:
        """True when the horizon's reference is the one already in the solvers: one
        reference held over the horizon, equal to the last step's."""
        r0 = refs[0]
        key = tuple(
            np.asarray(a).tobytes() for a in (r0.p_m, r0.R, r0.v_mps, r0.a_mps2, r0.w_radps)
        )
        same = all(r is r0 for r in refs) and key == self._last_ref_key
        self._last_ref_key = key
        return same

    def _set_rot_params(self, refs: list[Reference]) -> None:
        P = self._rot_params.pack_stages(
            len(refs),
            R_ref=self._stacked(refs, "R"),
            w_ref=self._stacked(refs, "w_radps"),
            d_tau=self.estimator.d_T,
        )
        self._p_end_rot = P[self.N]
        self.rot.set_params_stages(P)

    def _set_trans_params(
        self, refs: list[Reference], x_end: FloatArray, X_rot_plan: FloatArray | None = None
    ) -> None:
        """Every stage, with the planned attitude where it is needed (_plan_in_trans)
        and the terminal row's curvature at the guess's last state ``x_end``."""
        R_plan = None if X_rot_plan is None else X_rot_plan[: len(refs), 0:9]
        P = self._trans_params(refs, R_plan)
        self._with_terminal_curvature(P[self.N], x_end)
        self._p_end_trans = P[self.N]
        self.trans.set_params_stages(P)

    def _with_terminal_curvature(self, p_end: FloatArray, x_end: FloatArray) -> None:
        """Stage N's parameters ``p_end`` (in place) with the translational terminal
        row's curvature (problem.terminal_curvature_rows) about ``x_end``: its
        multiplier at the last solution and its residual z_e there. Zero (the
        template's) where the row did not bind, and for a solver that converges or
        takes more than one SQP iteration per step (the rows hold the linearisation
        point fixed). The multiplier is capped (TERMINAL_CURVATURE_LAM_MAX)."""
        if self._terminal_lam <= 0.0:
            return
        z = self._z_e(x_end, p_end)
        p_end[self._curv_lam] = min(
            self._terminal_lam, TERMINAL_CURVATURE_LAM_MAX * self.cfg.terminal_slack_weight
        )
        p_end[self._curv_z] = z

    def _initial_guess(
        self, x_rot: FloatArray, x_trans: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        N = self.N
        X_rot = np.tile(x_rot, (N + 1, 1))
        U_rot = np.zeros((N, 3))
        X_trans = np.tile(x_trans, (N + 1, 1))
        U_trans = np.tile(-self.m * self.g * E3, (N, 1))
        return X_rot, U_rot, X_trans, U_trans

    def _terminal_law(self, state: PlatformState, ref: Reference) -> FloatArray:
        est = self.estimator
        return terminal_wrench(
            state, ref, self.model, self.gains, self.plan.speed_mps, (est.d_F, est.d_T)
        )

    def compute(self, state: PlatformState, reference: ReferenceSource) -> ControlOutput:
        """One outer step: steps 1-4 of the module's docstring."""
        t = state.t_s
        self.estimator.update(state)
        x_rot, x_trans = self._measured_states(state)
        ref = reference.at(t)
        refs = reference.preview(t, [i * self.dt for i in range(self.N + 1)])
        first = self._prev is None
        guess = self._initial_guess(x_rot, x_trans) if first else self._shifted_guess(t)
        t0 = time.perf_counter()
        self._load_step(guess, x_rot, x_trans, refs, state.p_m)
        status, X_r, U_r, X_t, U_t = self._solve_channels(state.R, refs, first, guess)
        tau, F_world = self.rot.get_u0(), self.trans.get_u0()
        elapsed = time.perf_counter() - t0
        self._solve_times.append(elapsed)
        self._steps += 1
        self.last_status = status
        reason = self._failure_reason(status, tau, F_world, elapsed, first)
        if reason is None:
            self._prev = (t, X_r, U_r, X_t, U_t)
            u, fallback = np.concatenate([state.R.T @ F_world, tau]), FALLBACK_NONE
        else:
            self._failures[reason] += 1
            u, fallback = self._fallback(state, ref, t)
            self._fallbacks[fallback] += 1
        u_out = self._apply(u, state.R)
        exact, slack = self._terminal_held(fallback, t)
        info = {
            "solve_time_ms": elapsed * 1e3,
            "terminal_exact": exact,
            "terminal_slack": slack,
            "fallback": fallback,
            **_estimate_columns(self.estimator),
        }
        return ControlOutput(u_out, u, info)

    def _measured_states(self, state: PlatformState) -> tuple[FloatArray, FloatArray]:
        """The channels' initial states: (R row-major, w rad/s[, tau_a N m]) and
        (p m, v m/s[, F_a N]); the lag states are the estimator's (updated first)."""
        x_rot = np.concatenate([state.R.ravel(), state.w_radps])
        x_trans = np.concatenate([state.p_m, state.v_mps])
        if self.with_lag:
            x_rot = np.concatenate([x_rot, self._applied_torque_state()])
            x_trans = np.concatenate([x_trans, self.estimator.F_a])
        return x_rot, x_trans

    def _shifted_guess(self, t: float) -> tuple[FloatArray, ...]:
        """The previous solution shifted by the time since it was computed (step 2)."""
        assert self._prev is not None  # every step after the first
        s = (t - self._prev[0]) / self.dt
        return tuple(shifted_rows(A, s) for A in self._prev[1:])

    def _load_step(
        self,
        guess: Sequence[FloatArray],
        x_rot: FloatArray,
        x_trans: FloatArray,
        refs: list[Reference],
        p_m: FloatArray,
    ) -> None:
        """This step's data: the warm start, the measured states, the parameters that
        changed, the polytopes turned toward the horizon's last reference."""
        self.rot.set_iterate(guess[0], guess[1])
        self.trans.set_iterate(guess[2], guess[3])
        self.rot.set_x0(x_rot)
        self.trans.set_x0(x_trans)
        # the disturbance estimate moves every step: then every stage's parameters do
        unchanged = self._reference_unchanged(refs) and self.estimator.tau_obs is None
        if not unchanged:
            self._set_rot_params(refs)
        if not self._plan_in_trans:
            if unchanged:  # only F_prev, a stage-0 parameter, and stage N's curvature
                p_first, p_end = self._trans_params([refs[0], refs[-1]])
                self._with_terminal_curvature(p_end, guess[2][-1])
                self._p_end_trans = p_end
                self.trans.set_params(0, p_first)
                self.trans.set_params(self.N, p_end)
            else:
                self._set_trans_params(refs, guess[2][-1])
        self._align_polytopes(refs[-1].p_m - p_m)

    def _solve_channels(
        self, R: FloatArray, refs: list[Reference], first: bool, guess: Sequence[FloatArray]
    ) -> tuple[StepStatus, FloatArray, FloatArray, FloatArray, FloatArray]:
        """Step 3: the rotational channel, then the translational one with the attitude
        just planned where it needs it. Returns (StepStatus, X_rot, U_rot, X_trans,
        U_trans), each iterate read once."""
        iters = self.cfg.first_step_sqp_iterations if first else self.cfg.iterations_per_step
        status_r, X_r, U_r = self._solve_rows(self.rot, self._ws_rot, guess[0:2], iters)
        if self._plan_in_trans or self.n_w:  # these need the attitude just planned
            X_rot_plan = X_r.copy()
            X_rot_plan[0, 0:9] = R.ravel()  # stage 0: the measured attitude
            if self._plan_in_trans:
                self._set_trans_params(refs, guess[2][-1], X_rot_plan)
            if self.n_w:
                self._set_producible_rows(X_rot_plan)
        status_t, X_t, U_t = self._solve_rows(self.trans, self._ws_trans, guess[2:4], iters)
        self._terminal_lam = 0.0
        if status_t.usable and self._rti:  # the next step's curvature of the terminal row
            self._terminal_lam = max(0.0, float(self.trans.terminal_multipliers()[0]))
        return StepStatus(rot=status_r, trans=status_t), X_r, U_r, X_t, U_t

    def _solve_rows(
        self,
        solver: ChannelBackend,
        rows: WorkingSetRows,
        guess: Sequence[FloatArray],
        iters: int,
    ) -> tuple[SolveStatus, FloatArray, FloatArray]:
        """Solve with the working sets chosen at the guess; while a row outside them is
        violated at the solution, widen them and solve again from the same guess, at
        most ``facet_working_set_rounds`` solves (then ROWS_MISSING: the step fails).
        Returns (status, X, U)."""
        X_guess, U_guess = guess
        rows.load(solver, X_guess, U_guess)
        for _ in range(self.cfg.facet_working_set_rounds):
            status = self._iterate(solver, iters)
            X, U = solver.get_iterate()
            if not status.usable or not rows.recheck(solver, X, U):
                return status, X, U
            solver.set_iterate(X_guess, U_guess)
        return SolveStatus.ROWS_MISSING, X, U

    def _iterate(self, solver: ChannelBackend, iters: int) -> SolveStatus:
        """``iters`` solves, stopped early once u0 moves by under 1e-8 or a solve is not
        usable (one solve of a backend that converges); the last status."""
        if iters == 1 or solver.converges:  # the real-time step: one SQP-RTI iteration
            return solver.solve()
        status = SolveStatus.OK
        u_prev = solver.get_u0()
        for _ in range(iters):
            status = solver.solve()
            if not status.usable:
                return status
            u = solver.get_u0()
            if np.max(np.abs(u - u_prev)) < 1e-8:
                break
            u_prev = u
        return status

    def _failure_reason(
        self,
        status: StepStatus,
        tau: FloatArray,
        F_world: FloatArray,
        elapsed_s: float,
        first: bool,
    ) -> str | None:
        """Why this step's solution is not used ("status", "nan", "timeout"), or None.
        A solve over its time budget is counted; it fails only when enforced."""
        if not status.usable:
            return "status"
        if not (np.isfinite(tau).all() and np.isfinite(F_world).all()):
            return "nan"
        if elapsed_s > self.budget_s and not first:
            self._over_budget += 1
            if self.cfg.enforce_time_budget:
                return "timeout"
        return None

    def _apply(self, u: FloatArray, R: FloatArray) -> FloatArray:
        """u = (F0 N, tau0 N m), body, projected into U: the output, remembered as the
        applied command (F_prev of the force-rate cost, the estimator's input)."""
        u_out = self.bounds.project(u, R)
        self._F_prev = R @ u_out[0:3]
        self.estimator.commanded(self._F_prev, u_out[3:])
        return u_out

    def _terminal_held(self, fallback: int, t: float) -> tuple[bool, float]:
        """(terminal constraints held exactly, the larger terminal-set slack), counted.
        Held: both slacks zero and the plan's last state inside both sets, the rows
        evaluated there. A QP sees each row linearised at the guess, and its tangent
        half-space contains the set: with zero slack the plan once ended at g = 7
        (paper-flight, docs/gmpc.md "Sixth pass")."""
        slack = max(
            float(self.rot.terminal_slack()[len(self.rot_ocp.bx_idx)]),
            float(self.trans.terminal_slack()[self.trans_ocp.ng_e]),
        )
        exact = (
            fallback == FALLBACK_NONE
            and self._has_sets
            and slack <= SLACK_TOL
            and self._plan_ends_in_sets()
        )
        if exact:
            self._terminal_exact_steps += 1
            if self._first_exact_t is None:
                self._first_exact_t = t
        return exact, slack

    def _plan_ends_in_sets(self) -> bool:
        """Both terminal rows sqrt(V / eps) <= 1 (h_e's first) at the last solution's
        final state, with stage N's parameters as sent."""
        assert self._prev is not None  # the step just solved
        _, X_r, _, X_t, _ = self._prev
        rows = ((self._h_e_rot, X_r, self._p_end_rot), (self._h_e_trans, X_t, self._p_end_trans))
        return all(float(h(X[-1], p)[0]) <= 1.0 + SLACK_TOL for h, X, p in rows)

    def _fallback(self, state: PlatformState, ref: Reference, t: float) -> tuple[FloatArray, int]:
        """The shifted previous solution while it lasts and for at most
        ``shifted_fallback_max_s`` since the last good solve (an open-loop plan drifts
        from a mismatched plant), else the terminal laws."""
        if self._prev is not None:
            t_prev, X_r, U_r, X_t, U_t = self._prev
            s = (t - t_prev) / self.dt
            open_loop_steps = self.cfg.shifted_fallback_max_s / self.dt
            if s < min(self.N - 1, open_loop_steps):
                tau = shifted_rows(U_r, s)[0]
                F_world = shifted_rows(U_t, s)[0]
                self._restore()
                return np.concatenate([state.R.T @ F_world, tau]), FALLBACK_SHIFTED
        self._restore()
        return self._terminal_law(state, ref), FALLBACK_TERMINAL_LAW

    def _restore(self) -> None:
        """After a failed solve, start the next one from the last good iterate."""
        self._last_ref_key = None
        self.rot.reset_memory()
        self.trans.reset_memory()
        self._alignment = None  # reset() clears the constraint data set per step too
        self._ws_rot.invalidate()
        self._ws_trans.invalidate()
        if self._prev is not None:
            _, X_r, U_r, X_t, U_t = self._prev
            self.rot.set_iterate(X_r, U_r)
            self.trans.set_iterate(X_t, U_t)

    def stats(self) -> dict[str, Any]:
        out = solve_time_stats(
            self.rot.description,
            self._solve_times,
            dict(self._failures),
            self.N,
            self.dt,
            self.setup_time_s,
        )
        return out | {
            "time_budget_ms": self.budget_s * 1e3,
            "time_budget_enforced": self.cfg.enforce_time_budget,
            "solves_over_time_budget": self._over_budget,  # wall-clock: varies run to run
            "qp_failovers": self.rot.failovers + self.trans.failovers,
            "working_set": {  # rows per stage in each QP (of all), QPs solved again
                "rows_rot": [self._ws_rot.n_rows, self._ws_rot.n_full],
                "rows_trans": [self._ws_trans.n_rows, self._ws_trans.n_full],
                "resolves": self._ws_rot.resolves + self._ws_trans.resolves,
            },
            "fallback_shifted_steps": self._fallbacks[FALLBACK_SHIFTED],
            "fallback_terminal_law_steps": self._fallbacks[FALLBACK_TERMINAL_LAW],
            "terminal_exact_steps": self._terminal_exact_steps,
            "terminal_first_exact_t_s": self._first_exact_t,
            "codegen_build_time_s": self.rot.build_time_s + self.trans.build_time_s,
            "terminal_sets": [self.terminal_r.describe(), self.terminal_t.describe()],
            "actuator_lag": self.lag.as_dict() | {"in_prediction": self.with_lag},
            "plan": self.plan.describe(),
            "reconfigurations": list(self._reconfigurations),
            "reconfiguration_time_s": list(self._reconfig_times_s),  # wall clock
            "producible_set_time_s": None
            if self.plan.producible is None
            else self.plan.producible.elapsed_s,  # wall clock: replays skip it
            "disturbance_estimate_final": {
                "force_world_n": self.estimator.d_F.tolist(),
                "torque_body_nm": self.estimator.d_T.tolist(),
                **_split_parts(self.estimator),
            },
        }


def _terminal_row(terminal: TerminalSet) -> tuple[float, float]:
    """(eps, upper bound) of a channel's terminal row sqrt(V / eps) <= bound: the set's
    level and 1, or, without a set, one that never binds (NO_SET_LEVEL, NO_SET_BOUND)."""
    if terminal.level > 0.0:
        return terminal.level, 1.0
    return NO_SET_LEVEL, NO_SET_BOUND


def _estimate_columns(est: WrenchEstimator) -> dict[str, float]:
    """The observer's estimate for the log (world force, body torque)."""
    names = ("dhat_fx_n", "dhat_fy_n", "dhat_fz_n", "dhat_tx_nm", "dhat_ty_nm", "dhat_tz_nm")
    return dict(zip(names, (*est.d_F, *est.d_T), strict=True))


def _split_parts(est: WrenchEstimator) -> dict[str, float | list[float]]:
    """The force estimate's parts (gamma; world- and body-fixed N), with the split."""
    if est.split is None:
        return {}
    return {
        "thrust_to_mass_error": est.split.gamma,
        "force_world_fixed_part_n": est.split.world_part.tolist(),
        "force_body_fixed_part_n": est.split.body_part.tolist(),
    }


def _commanded_bounds(bounds: WrenchBounds, thrust_gain_max: float) -> WrenchBounds:
    """U for the command: U's bounds divided by the declared thrust gain, so that every
    output (the MPC's and the fallbacks') is applied inside U for any gain up to it."""
    if thrust_gain_max == 1.0:
        return bounds
    return dataclasses.replace(
        bounds,
        torque_norm_max_nm=bounds.torque_norm_max_nm / thrust_gain_max,
        force_horizontal_max_n=bounds.force_horizontal_max_n / thrust_gain_max,
        force_vertical_max_n=bounds.force_vertical_max_n / thrust_gain_max,
    )


def _consecutive(sizes: Sequence[tuple[str, int]], total: int) -> dict[str, slice]:
    """Named blocks of rows, one after another in the order given (``total`` rows)."""
    out: dict[str, slice] = {}
    i = 0
    for name, n in sizes:
        out[name] = slice(i, i + n)
        i += n
    assert i == total
    return out


class _StackedReferences:
    """Each field of a horizon's references stacked over its stages (len(refs), ...),
    kept while the horizon holds the same Reference objects (frozen; a held target
    gives the same object at every stage and step): a held reference is stacked once."""

    def __init__(self) -> None:
        # (len, field) -> (the references' ids, the references (alive while kept), stack)
        self._kept: dict[tuple[int, str], tuple[tuple[int, ...], list[Reference], FloatArray]]
        self._kept = {}

    def __call__(self, refs: Sequence[Reference], name: str) -> FloatArray:
        key, ids = (len(refs), name), tuple(map(id, refs))
        kept = self._kept.get(key)
        if kept is not None and kept[0] == ids:
            return kept[2]
        out = np.array([getattr(r, name) for r in refs])
        self._kept[key] = (ids, list(refs), out)
        return out
