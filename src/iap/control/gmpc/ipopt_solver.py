"""The same channel OCP solved to convergence by IPOPT (CasADi): the reference solution.

A :class:`~iap.control.gmpc.backend.ChannelBackend` like the acados solver: it takes
the same calls (parameters, weights, bounds, polytopes, slack penalties per stage,
the initial state, an initial guess), records the numbers, and solves the NLP that
acados would see -- multiple shooting on exactly the expressions of
:mod:`iap.control.gmpc.problem`, every soft constraint with explicit slacks carrying
the same L1 + L2 penalties -- by IPOPT, to a tight tolerance. ``GmpcController(...,
backend="ipopt")`` is then the converged version of the real-time controller, with
the problem identical by construction (benchmarks, tests). Not fast, not meant to fly.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import numpy.typing as npt

from iap.control.gmpc.backend import SolveStatus, StageLoops
from iap.control.gmpc.problem import ChannelOcp
from iap.model.types import FloatArray

# what _build returns: (the nlpsol Function, lbg, ubg, lbw, number of slacks)
_Nlp = tuple[ca.Function, FloatArray, FloatArray, FloatArray, int]

_INF = 1e3  # matches the inactive bounds the controller sets

# IPOPT's return_status (as CasADi reports it); any other is an ERROR
_STATUS = {
    "Solve_Succeeded": SolveStatus.OK,
    "Solved_To_Acceptable_Level": SolveStatus.ACCEPTABLE,
    "Maximum_Iterations_Exceeded": SolveStatus.NOT_CONVERGED,
    "Restoration_Failed": SolveStatus.NOT_CONVERGED,
    "Feasible_Point_Found": SolveStatus.NOT_CONVERGED,
    "Search_Direction_Becomes_Too_Small": SolveStatus.MIN_STEP,
    "Infeasible_Problem_Detected": SolveStatus.INFEASIBLE,
    "Diverging_Iterates": SolveStatus.UNBOUNDED,
    "Invalid_Number_Detected": SolveStatus.NAN,
    "Maximum_CpuTime_Exceeded": SolveStatus.TIMEOUT,
    "Maximum_WallTime_Exceeded": SolveStatus.TIMEOUT,
}


def ipopt_status(return_status: str) -> SolveStatus:
    """The status of IPOPT's ``return_status``."""
    return _STATUS.get(return_status, SolveStatus.ERROR)


class IpoptChannelSolver(StageLoops):
    """One channel's NLP by IPOPT, to ``tol`` (a ChannelBackend)."""

    description = "IPOPT to convergence (reference)"
    converges = True
    failovers = 0

    def __init__(self, ch: ChannelOcp, horizon: int, tag: str = "", tol: float = 1e-9):
        self.ch, self.N = ch, horizon
        self.nx, self.nu = ch.x.shape[0], ch.u.shape[0]
        self.name = f"ipopt_{ch.name}"
        self.build_time_s, self.built_now = 0.0, False
        self._tol = tol
        self._data: list[dict[str, FloatArray]] = [dict() for _ in range(horizon + 1)]
        self._params = [np.zeros(ch.p.shape[0]) for _ in range(horizon + 1)]
        self._x0: FloatArray = np.zeros(self.nx)
        self._X: FloatArray = np.zeros((horizon + 1, self.nx))
        self._U: FloatArray = np.zeros((horizon, self.nu))
        self._su_e = np.zeros(len(ch.bx_idx) + ch.ng_e + len(ch.h_e_soft))
        self._solver: _Nlp | None = None
        self._terminal_slack_idx: list[int] = []
        self._upper_h_e = np.zeros(0, dtype=int)  # offsets in g (set when built)
        self._lam_h_e = np.zeros(ch.h_e.shape[0])

    # ---- the ChannelBackend calls ---------------------------------------------------
    def set_params(self, stage: int, p: npt.ArrayLike) -> None:
        self._params[stage] = np.array(p, dtype=float)  # an NLP parameter: no rebuild

    def set_x0(self, x0: npt.ArrayLike) -> None:
        self._x0 = np.array(x0, dtype=float)

    def set_constraint(self, stage: int, field: str, value: npt.ArrayLike) -> None:
        self._data[stage][field] = np.array(value, dtype=float)
        self._solver = None  # baked into the NLP: rebuild on the next solve

    set_matrix = set_cost = set_constraint  # every one is NLP data

    def set_iterate(self, X: npt.ArrayLike, U: npt.ArrayLike) -> None:
        self._X, self._U = np.array(X, dtype=float), np.array(U, dtype=float)

    def reset_memory(self) -> None:
        pass

    def get_iterate(self) -> tuple[FloatArray, FloatArray]:
        return self._X.copy(), self._U.copy()

    def get_u0(self) -> FloatArray:
        u0: FloatArray = self._U[0].copy()
        return u0

    def terminal_slack(self) -> FloatArray:
        return self._su_e.copy()

    def terminal_multipliers(self) -> FloatArray:
        return self._lam_h_e.copy()

    # ---- the NLP -------------------------------------------------------------------
    def _soft_terms(
        self, stage: int, x: ca.MX, u: ca.MX | None, p: ca.MX
    ) -> tuple[list[Any], list[float], list[float], list[bool]]:
        """(expressions, lower, upper, soft flags) of every constraint at a stage."""
        ch, d = self.ch, self._data[stage]
        terminal = stage == self.N
        exprs: list[Any] = []
        lo: list[float] = []
        hi: list[float] = []
        soft: list[bool] = []
        if stage > 0 and ch.bx_idx:
            for j, idx in enumerate(ch.bx_idx):
                exprs.append(x[idx])
                lo.append(d.get("lbx", -_INF * np.ones(len(ch.bx_idx)))[j])
                hi.append(d.get("ubx", _INF * np.ones(len(ch.bx_idx)))[j])
                soft.append(True)
        ng = ch.ng_e if terminal else ch.ng
        if ng:
            C = d.get("C", np.zeros((ng, self.nx)))
            g = ca.mtimes(ca.DM(C), x)
            if not terminal:
                assert u is not None  # every stage before N has an input
                g = g + ca.mtimes(ca.DM(d.get("D", np.zeros((ng, self.nu)))), u)
            n_soft = ch.ng_e if terminal else ch.ng_soft
            for j in range(ng):
                exprs.append(g[j])
                lo.append(d.get("lg", -_INF * np.ones(ng))[j])
                hi.append(d.get("ug", _INF * np.ones(ng))[j])
                soft.append(j < n_soft)
        h: ca.MX | None
        if terminal:
            h = ch.fn("h_e")(x, p)
        elif ch.h.shape[0]:
            assert u is not None
            h = ch.fn("h")(x, u, p)
        else:
            h = None
        if h is not None:
            nh = h.shape[0]
            soft_idx = ch.h_e_soft if terminal else ch.h_soft
            for j in range(nh):
                exprs.append(h[j])
                lo.append(d.get("lh", -_INF * np.ones(nh))[j])
                hi.append(d.get("uh", np.ones(nh))[j])
                soft.append(j in soft_idx)
        return exprs, lo, hi, soft

    def _build(self) -> _Nlp:
        ch, N, nx, nu = self.ch, self.N, self.nx, self.nu
        X = ca.MX.sym("X", nx, N + 1)
        U = ca.MX.sym("U", nu, N)
        npar = ch.p.shape[0]
        X0 = ca.MX.sym("x0", nx)
        P = ca.MX.sym("P", npar, N + 1)
        f, yf, yef = ch.fn("x_next"), ch.fn("y"), ch.fn("y_e")
        J: Any = 0
        g: list[Any] = [X[:, 0] - X0]
        # bounds of g: arrays and one-entry lists, flattened together below
        lbg: list[npt.ArrayLike] = [np.zeros(nx)]
        ubg: list[npt.ArrayLike] = [np.zeros(nx)]
        slacks: list[ca.MX] = []
        slack_cost: Any = 0
        self._terminal_slack_idx = []
        upper_h_e: list[int] = []  # blocks of g: the terminal nonlinear rows' upper bounds
        for i in range(N + 1):
            x, p = X[:, i], P[:, i]
            d = self._data[i]
            if i < N:
                u = U[:, i]
                y = yf(x, u, p)
                J += 0.5 * ca.mtimes([y.T, ca.DM(d["W"]), y])
                g.append(X[:, i + 1] - f(x, u, p))
                lbg.append(np.zeros(nx))
                ubg.append(np.zeros(nx))
                g.append(u)
                lbg.append(d.get("lbu", -_INF * np.ones(nu)))
                ubg.append(d.get("ubu", _INF * np.ones(nu)))
                u_i: ca.MX | None = u
            else:
                u_i = None
                y = yef(x, p)
                J += 0.5 * ca.mtimes([y.T, ca.DM(d["W"]), y])
            exprs, lo, hi, soft = self._soft_terms(i, x, u_i, p)
            first_h = len(exprs) - (ch.h_e.shape[0] if i == N else 0)  # _soft_terms' order
            k_soft = 0
            for k, (e, lo_j, hi_j, s_j) in enumerate(zip(exprs, lo, hi, soft, strict=True)):
                if i == N and k >= first_h:  # the row's upper bound: the next block of g
                    upper_h_e.append(len(g) + (1 if s_j else 0))
                if not s_j:
                    g.append(e)
                    lbg.append([lo_j])
                    ubg.append([hi_j])
                    continue
                sl, su = ca.MX.sym(f"sl{i}_{k_soft}"), ca.MX.sym(f"su{i}_{k_soft}")
                slacks += [sl, su]
                if i == N:
                    self._terminal_slack_idx.append(len(slacks) - 1)
                z = {f: d.get(f, np.ones(len(lo)))[k_soft] for f in ("zl", "zu", "Zl", "Zu")}
                slack_cost += (
                    z["zl"] * sl + z["zu"] * su + 0.5 * (z["Zl"] * sl**2 + z["Zu"] * su**2)
                )
                g.append(e + sl)
                lbg.append([lo_j])
                ubg.append([np.inf])
                g.append(e - su)
                lbg.append([-np.inf])
                ubg.append([hi_j])
                k_soft += 1
        S = ca.vertcat(*slacks) if slacks else ca.MX(0, 1)
        w = ca.vertcat(ca.vec(X), ca.vec(U), S)
        nlp = {"x": w, "f": J + slack_cost, "g": ca.vertcat(*g), "p": ca.vertcat(X0, ca.vec(P))}
        opts: dict[str, Any] = {
            "ipopt.print_level": 0,
            "print_time": 0,
            "ipopt.tol": self._tol,
            "ipopt.max_iter": 1000,
            "ipopt.sb": "yes",
        }
        solver = ca.nlpsol(self.name, "ipopt", nlp, opts)
        block_start = np.cumsum([0] + [np.size(a) for a in lbg])
        self._upper_h_e = block_start[upper_h_e]
        lbg_v = np.concatenate([np.ravel(a) for a in lbg])
        ubg_v = np.concatenate([np.ravel(a) for a in ubg])
        lbw = np.full(w.shape[0], -np.inf)
        lbw[(N + 1) * nx + N * nu :] = 0.0
        return solver, lbg_v, ubg_v, lbw, S.shape[0]

    def solve(self) -> SolveStatus:
        """Solve the NLP with the data set so far, from the iterate set."""
        if self._solver is None:
            self._solver = self._build()
        solver, lbg, ubg, lbw, ns = self._solver
        N, nx, nu = self.N, self.nx, self.nu
        w0 = np.concatenate([self._X.ravel(), self._U.ravel(), np.zeros(ns)])
        par = np.concatenate([self._x0, np.concatenate(self._params)])
        sol = solver(x0=w0, p=par, lbg=lbg, ubg=ubg, lbx=lbw)
        wopt = np.asarray(sol["x"]).ravel()
        self._X = wopt[: (N + 1) * nx].reshape(N + 1, nx)
        self._U = wopt[(N + 1) * nx : (N + 1) * nx + N * nu].reshape(N, nu)
        slack = wopt[(N + 1) * nx + N * nu :]
        if self._terminal_slack_idx:
            self._su_e[: len(self._terminal_slack_idx)] = slack[self._terminal_slack_idx]
        self._lam_h_e = np.asarray(sol["lam_g"]).ravel()[self._upper_h_e]
        return ipopt_status(solver.stats()["return_status"])
