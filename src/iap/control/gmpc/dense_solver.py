"""One channel's QP condensed onto its inputs and solved by DAQP, warm-started.

The same SQP-RTI step as acados (:mod:`iap.control.gmpc.acados_solver`): Gauss-Newton,
everything linearised at the iterate, one QP per solve, the full step taken. What
differs is how the QP is solved:

- **condensed**: the states are eliminated through the linearised dynamics
  x_{k+1} = A_k x_k + B_k u_k + c_k, so the QP is in the N nu inputs alone (60 for
  the translational channel at N = 20), dense;
- **factorised once**: for a channel whose dynamics and residuals are affine in
  (x, u) (the translational channel with U in the world frame), A_k, B_k and the
  residuals' Jacobians never change during a run, and neither do the condensed Hessian,
  its Cholesky factor L and every linear row's condensed form; per solve only vectors
  change (the free response, the gradient, the bounds), plus the rows of the
  linearised nonlinear constraints (the terminal set, obstacles) and the rows the
  working sets re-send. The variables are w = L^T z, so DAQP sees the Hessian I;
- **active set, warm**: DAQP (Arnstrom, Bemporad, Axehill 2022, a dual active-set
  solver; the ``daqp`` wheel) keeps its working set from the previous solve, so a
  step whose active rows did not change takes one iteration.

Soft rows have the problem's exact L1 + L2 penalties: DAQP's soft constraints cost
w s + s^2 / (2 rho) per slack s >= 0, so w = zl (zu) and rho = 1 / Zl (1 / Zu), which is
acados' 1/2 Z s^2 + z s. The solution equals HPIPM's to the QPs' tolerances (test:
``tests/test_dense_solver.py``, every translational solve of paper-flight's first
seconds, to 1e-6).

Not for channels with soft state bounds (``bx_idx``, the rotational channel): the
translational channel has none.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import daqp
import numpy as np
import numpy.typing as npt
import scipy.linalg
from numba import njit

from iap.control.gmpc.backend import SolveStatus, StageLoops
from iap.control.gmpc.problem import ChannelOcp
from iap.model.types import FloatArray, IntArray

_OPEN = 1e30  # DAQP's infinity: a side that is not there
_SOFT = 8  # DAQP's sense flag of a soft constraint (DAQP's api: SOFT = 8)
# the bounds acados starts from (acados_solver._acados_ocp), for fields never set
_U_OPEN, _ROW_LOWER = 1e3, -1e3

# DAQP's exit flags (daqp/include/constants.h); any other is an ERROR
_STATUS = {
    1: SolveStatus.OK,  # optimal
    2: SolveStatus.OK,  # optimal, some soft constraints violated (their slacks > 0)
    -1: SolveStatus.INFEASIBLE,
    -2: SolveStatus.NOT_CONVERGED,  # cycling
    -3: SolveStatus.UNBOUNDED,
    -4: SolveStatus.NOT_CONVERGED,  # iteration limit
}


def daqp_status(exitflag: int) -> SolveStatus:
    """The status of DAQP's ``exitflag``."""
    return _STATUS.get(exitflag, SolveStatus.ERROR)


@njit(cache=True)
def _free_response(A: FloatArray, c: FloatArray, x0: FloatArray, out: FloatArray) -> None:
    """out[k]: the state at stage k with every input 0 (x_{k+1} = A_k x_k + c_k)."""
    out[0] = x0
    for k in range(A.shape[0]):
        out[k + 1] = A[k] @ out[k] + c[k]


class DenseChannelSolver(StageLoops):
    """One channel's QP, condensed, by DAQP warm-started (a ChannelBackend)."""

    description = "condensed QP, DAQP (active set, warm-started); SQP-RTI, Gauss-Newton"
    converges = False
    failovers = 0

    def __init__(self, ch: ChannelOcp, horizon: int, tag: str = ""):
        if ch.bx_idx:
            raise ValueError(f"{ch.name}: soft state bounds are not supported by {type(self)}")
        self.ch, self.N = ch, horizon
        self.nx, self.nu = ch.x.shape[0], ch.u.shape[0]
        self.name = f"daqp_{ch.name}"
        self.build_time_s, self.built_now = 0.0, False
        N, nx, nu = horizon, self.nx, self.nu
        self.nz = N * nu
        self.nh, self.nh_e = ch.h.shape[0], ch.h_e.shape[0]
        self.ny, self.ny_e = ch.y.shape[0], ch.y_e.shape[0]
        self._stage_fn, self._term_fn = _linearisations(ch, horizon)
        # the data, as acados holds it (its defaults where the controller sets nothing)
        self._P = np.zeros((N + 1, ch.p.shape[0]))
        self._W = np.zeros((N, self.ny, self.ny))
        self._W_e = np.zeros((self.ny_e, self.ny_e))
        self._lbu, self._ubu = np.full((N, nu), -_U_OPEN), np.full((N, nu), _U_OPEN)
        self._C, self._D = np.zeros((N, ch.ng, nx)), np.zeros((N, ch.ng, nu))
        self._lg, self._ug = np.full((N, ch.ng), _ROW_LOWER), np.full((N, ch.ng), -_ROW_LOWER)
        self._C_e = np.zeros((ch.ng_e, nx))
        self._lg_e, self._ug_e = np.full(ch.ng_e, _ROW_LOWER), np.full(ch.ng_e, -_ROW_LOWER)
        self._lh, self._uh = np.full((N, self.nh), _ROW_LOWER), np.ones((N, self.nh))
        self._lh_e, self._uh_e = np.full(self.nh_e, _ROW_LOWER), np.ones(self.nh_e)
        self._ns, self._ns_e = ch.ng_soft + len(ch.h_soft), ch.ng_e + len(ch.h_e_soft)
        self._z = {f: np.ones((N, self._ns)) for f in ("zl", "zu", "Zl", "Zu")}
        self._z_e = {f: np.ones(self._ns_e) for f in ("zl", "zu", "Zl", "Zu")}
        self._x0 = np.zeros(nx)
        self._X, self._U = np.zeros((N + 1, nx)), np.zeros((N, nu))
        self._su_e = np.zeros(self._ns_e)
        # the soft rows of the stacked QP, in its row order (stage by stage: the linear
        # rows, then the nonlinear ones; then the inputs' bounds)
        soft = np.zeros((N, ch.ng + self.nh), dtype=bool)
        soft[:, : ch.ng_soft] = True
        soft[:, ch.ng + np.array(ch.h_soft, dtype=int)] = True
        soft_e = np.zeros(ch.ng_e + self.nh_e, dtype=bool)
        soft_e[: ch.ng_e] = True
        soft_e[ch.ng_e + np.array(ch.h_e_soft, dtype=int)] = True
        self._soft = np.concatenate([soft.ravel(), soft_e, np.zeros(self.nz, dtype=bool)])
        self.n_rows = len(self._soft)
        # what stays while the linearisation's matrices do (see _condense)
        self._key: tuple[bytes, ...] | None = None
        self._rows_dirty = True
        self._weights_dirty = True
        self._model: Any = None  # DAQP's workspace: its working set is the warm start

    # ---- the ChannelBackend calls ---------------------------------------------------
    def set_params(self, stage: int, p: npt.ArrayLike) -> None:
        self._P[stage] = p

    def set_params_stages(self, P: FloatArray) -> None:
        self._P[: len(P)] = P

    def set_x0(self, x0: npt.ArrayLike) -> None:
        self._x0 = np.array(x0, dtype=float)

    def set_cost(self, stage: int, field: str, value: npt.ArrayLike) -> None:
        v = np.array(value, dtype=float)
        if field == "W":
            if stage == self.N:
                self._W_e = v
            else:
                self._W[stage] = v
            self._key = None  # the condensed Hessian changes
        else:  # a slack penalty: DAQP's soft weights are set up again
            (self._z_e[field] if stage == self.N else self._z[field][stage])[:] = v
            self._weights_dirty = True

    def set_constraint(self, stage: int, field: str, value: npt.ArrayLike) -> None:
        v = np.array(value, dtype=float)
        terminal = stage == self.N
        if field in ("lg", "ug"):
            target = (
                {"lg": self._lg_e, "ug": self._ug_e}
                if terminal
                else {"lg": self._lg[stage], "ug": self._ug[stage]}
            )
            target[field][:] = v
        elif field in ("lh", "uh"):
            target = (
                {"lh": self._lh_e, "uh": self._uh_e}
                if terminal
                else {"lh": self._lh[stage], "uh": self._uh[stage]}
            )
            target[field][:] = v
        elif field in ("lbu", "ubu"):
            (self._lbu if field == "lbu" else self._ubu)[stage] = v
        else:
            raise ValueError(f"{self.name}: no bound field {field!r}")

    def set_matrix(self, stage: int, field: str, value: npt.ArrayLike) -> None:
        v = np.array(value, dtype=float)
        if stage == self.N:
            if field != "C":
                raise ValueError(f"{self.name}: stage N has no {field!r}")
            self._C_e[:] = v
        else:
            (self._C if field == "C" else self._D)[stage] = v
        self._rows_dirty = True

    def set_stage_constraints(
        self, stages: Sequence[int] | IntArray, field: str, values: FloatArray
    ) -> None:
        at = np.asarray(stages, dtype=int)
        if (
            len(at)
            and at.max() < self.N
            and field in ("C", "D", "lg", "ug", "lh", "uh", "lbu", "ubu")
        ):
            store = {
                "C": self._C,
                "D": self._D,
                "lg": self._lg,
                "ug": self._ug,
                "lh": self._lh,
                "uh": self._uh,
                "lbu": self._lbu,
                "ubu": self._ubu,
            }[field]
            store[at] = values
            self._rows_dirty |= field in ("C", "D")
            return
        super().set_stage_constraints(stages, field, values)

    def set_iterate(self, X: npt.ArrayLike, U: npt.ArrayLike) -> None:
        self._X, self._U = np.array(X, dtype=float), np.array(U, dtype=float)

    def reset_memory(self) -> None:
        self._model = None  # the next solve starts DAQP cold

    def get_iterate(self) -> tuple[FloatArray, FloatArray]:
        return self._X.copy(), self._U.copy()

    def get_u0(self) -> FloatArray:
        u0: FloatArray = self._U[0].copy()
        return u0

    def terminal_slack(self) -> FloatArray:
        return self._su_e.copy()

    # ---- the solve ------------------------------------------------------------------
    def solve(self) -> SolveStatus:
        """One SQP-RTI step: linearise at the iterate, condense, solve by DAQP from its
        last working set, take the full step."""
        lin = self._linearise()
        key = tuple(
            a.tobytes() for a in (lin["A"], lin["B"], lin["Jy_x"], lin["Jy_u"], lin["Jye_x"])
        )
        if key != self._key:
            self._factorise(lin)
            self._key = key
        s = np.empty((self.N + 1, self.nx))
        _free_response(lin["A"], lin["c"], self._x0, s)
        f_w = self._gradient(lin, s)
        rows_changed = self._rows(lin, s)
        if self._model is None or self._weights_dirty:
            self._setup(f_w)
        else:
            self._model.update(
                f=f_w,
                A=self._Aw if rows_changed else None,
                bupper=self._bu,
                blower=self._bl,
            )
        w, _, exitflag, _ = self._model.solve()
        status = daqp_status(int(exitflag))
        if not status.usable or not np.all(np.isfinite(w)):
            self._model = None  # cold next time
            return status if status is not SolveStatus.OK else SolveStatus.NAN
        z = self._T @ w
        self._U = z.reshape(self.N, self.nu)
        self._X = np.einsum("kxz,z->kx", self._Mx, z) + s
        over = self._Aw[self._term_soft] @ w - self._bu[self._term_soft]
        self._su_e = np.maximum(over, 0.0)
        return status

    def _linearise(self) -> dict[str, FloatArray]:
        """Every stage's Jacobians and affine offsets at the iterate (one mapped call per
        kind of stage): x_{k+1} = A x + B u + c, y = Jy_x x + Jy_u u + y0, and the same
        for h, y_e, h_e."""
        N, X, U, P = self.N, self._X, self._U, self._P
        out = [np.asarray(o) for o in self._stage_fn(X[:N].T, U.T, P[:N].T)]
        f0, A, B, y, Jy_x, Jy_u = (_per_stage(o, N) for o in out[:6])
        Xk, Uk = X[:N], U
        lin = {
            "A": A,
            "B": B,
            "c": f0[:, :, 0] - _mv(A, Xk) - _mv(B, Uk),
            "Jy_x": Jy_x,
            "Jy_u": Jy_u,
            "y0": y[:, :, 0] - _mv(Jy_x, Xk) - _mv(Jy_u, Uk),
        }
        if self.nh:
            h, Jh_x, Jh_u = (_per_stage(o, N) for o in out[6:9])
            lin |= {"Jh_x": Jh_x, "Jh_u": Jh_u, "h0": h[:, :, 0] - _mv(Jh_x, Xk) - _mv(Jh_u, Uk)}
        ye, Jye_x, he, Jhe_x = (np.asarray(o) for o in self._term_fn(X[N], P[N]))
        lin |= {
            "Jye_x": Jye_x,
            "ye0": ye[:, 0] - Jye_x @ X[N],
            "Jhe_x": Jhe_x,
            "he0": he[:, 0] - Jhe_x @ X[N],
        }
        return lin

    def _factorise(self, lin: dict[str, FloatArray]) -> None:
        """What stays while A_k, B_k, the residuals' Jacobians and W do: the states'
        dependence on the inputs Mx (N+1, nx, nz), the condensed Hessian's Cholesky
        factor (as T = L^-T, z = T w) and the weighted residual rows."""
        N, nx, nu, nz = self.N, self.nx, self.nu, self.nz
        A, B = lin["A"], lin["B"]
        Mx = np.zeros((N + 1, nx, nz))
        for k in range(N):
            Mx[k + 1] = A[k] @ Mx[k]
            Mx[k + 1][:, k * nu : (k + 1) * nu] += B[k]
        Gy = np.einsum("kyx,kxz->kyz", lin["Jy_x"], Mx[:N])
        for k in range(N):
            Gy[k][:, k * nu : (k + 1) * nu] += lin["Jy_u"][k]
        Gy_e = lin["Jye_x"] @ Mx[N]
        WG = np.einsum("kab,kbz->kaz", self._W, Gy)
        WG_e = self._W_e @ Gy_e
        H = np.einsum("kaz,kaw->zw", Gy, WG) + Gy_e.T @ WG_e
        L = np.linalg.cholesky(0.5 * (H + H.T))
        self._T = scipy.linalg.solve_triangular(L, np.eye(nz), lower=True).T  # L^-T
        self._Mx, self._WG, self._WG_e = Mx, WG, WG_e
        self._rows_dirty = True

    def _gradient(self, lin: dict[str, FloatArray], s: FloatArray) -> FloatArray:
        """The condensed gradient in w (T^T f): the residuals at the free response s."""
        e = _mv(lin["Jy_x"], s[: self.N]) + lin["y0"]
        e_e = lin["Jye_x"] @ s[self.N] + lin["ye0"]
        f_z = np.einsum("kaz,ka->z", self._WG, e) + self._WG_e.T @ e_e
        f_w: FloatArray = self._T.T @ f_z
        return f_w

    def _rows(self, lin: dict[str, FloatArray], s: FloatArray) -> bool:
        """Every row of the stacked QP in w, with its bounds (``self._Aw``, ``_bl``,
        ``_bu``): per stage the linear rows C x + D u and the linearised h, then the
        terminal ones, then the inputs' bounds. Returns whether any row's
        coefficients changed (DAQP then updates its factorisation)."""
        N, ng, nh, nz = self.N, self.ch.ng, self.nh, self.nz
        Mx, T = self._Mx, self._T
        changed = False
        if self._rows_dirty:
            self._Aw = np.zeros((self.n_rows, nz))
            G = np.einsum("kgx,kxz->kgz", self._C, Mx[:N])
            for k in range(N):
                G[k][:, k * self.nu : (k + 1) * self.nu] += self._D[k]
            self._stage_rows()[:, :ng] = G @ T
            self._terminal_rows()[: self.ch.ng_e] = (self._C_e @ Mx[N]) @ T
            self._Aw[-nz:] = T  # the inputs themselves (z = T w)
            self._rows_dirty, changed = False, True
        off = _mv(self._C, s[:N])
        lo = [self._lg - off]
        hi = [self._ug - off]
        if nh:
            Gh = np.einsum("khx,kxz->khz", lin["Jh_x"], Mx[:N])
            for k in range(N):
                Gh[k][:, k * self.nu : (k + 1) * self.nu] += lin["Jh_u"][k]
            self._stage_rows()[:, ng:] = Gh @ T
            off_h = _mv(lin["Jh_x"], s[:N]) + lin["h0"]
            lo.append(self._lh - off_h)
            hi.append(self._uh - off_h)
            changed = True
        stage_lo = np.concatenate(lo, axis=1) if nh else lo[0]
        stage_hi = np.concatenate(hi, axis=1) if nh else hi[0]
        off_e = self._C_e @ s[N]
        term_lo, term_hi = [self._lg_e - off_e], [self._ug_e - off_e]
        if self.nh_e:
            self._terminal_rows()[self.ch.ng_e :] = (lin["Jhe_x"] @ Mx[N]) @ T
            off_he = lin["Jhe_x"] @ s[N] + lin["he0"]
            term_lo.append(self._lh_e - off_he)
            term_hi.append(self._uh_e - off_he)
            changed = True
        self._bl = np.concatenate([stage_lo.ravel(), *term_lo, self._lbu.ravel()])
        self._bu = np.concatenate([stage_hi.ravel(), *term_hi, self._ubu.ravel()])
        return changed

    def _stage_rows(self) -> FloatArray:
        """The view of the stage rows in ``_Aw``: (N, ng + nh, nz)."""
        n = self.N * (self.ch.ng + self.nh)
        view: FloatArray = self._Aw[:n].reshape(self.N, self.ch.ng + self.nh, self.nz)
        return view

    def _terminal_rows(self) -> FloatArray:
        n = self.N * (self.ch.ng + self.nh)
        view: FloatArray = self._Aw[n : n + self.ch.ng_e + self.nh_e]
        return view

    def _setup(self, f_w: FloatArray) -> None:
        """DAQP's workspace, cold: the Hessian I, the rows, the soft rows' senses and
        penalties (w = z, rho = 1 / Z)."""
        n = self.n_rows
        sense = np.where(self._soft, _SOFT, 0).astype(np.intc)
        model = daqp.Model()
        model.setup(np.eye(self.nz), f_w, self._Aw, self._bu, self._bl, sense)
        pen = {f: np.zeros(n) for f in ("zl", "zu", "Zl", "Zu")}
        n_stage = self.N * (self.ch.ng + self.nh)
        soft_stage = self._soft[:n_stage].reshape(self.N, -1)
        idx_e = np.flatnonzero(self._soft[n_stage : n_stage + self.ch.ng_e + self.nh_e])
        for f, v in pen.items():
            stage = np.zeros((self.N, self.ch.ng + self.nh))
            stage[soft_stage] = self._z[f].ravel()
            v[:n_stage] = stage.ravel()
            v[n_stage + idx_e] = self._z_e[f]
        model.soft_weights(
            rho_l=1.0 / np.maximum(pen["Zl"], 1e-12),
            rho_u=1.0 / np.maximum(pen["Zu"], 1e-12),
            w_l=pen["zl"],
            w_u=pen["zu"],
        )
        self._term_soft = n_stage + idx_e
        self._model, self._weights_dirty = model, False


def _per_stage(out: FloatArray, N: int) -> FloatArray:
    """A mapped CasADi output (r, N c) as (N, r, c)."""
    r, nc = out.shape
    per: FloatArray = out.reshape(r, N, nc // N).transpose(1, 0, 2)
    return per


def _mv(M: FloatArray, v: FloatArray) -> FloatArray:
    """M_k v_k for every stage k: (N, a, b) x (N, b) -> (N, a)."""
    out: FloatArray = np.einsum("kab,kb->ka", M, v)
    return out


def _linearisations(ch: ChannelOcp, N: int) -> tuple[ca.Function, ca.Function]:
    """(stage, terminal) CasADi functions of the values and Jacobians at the iterate:
    the stage one mapped over the N stages (one call)."""
    x, u, p = ch.x, ch.u, ch.p
    outs = [ch.x_next, ca.jacobian(ch.x_next, x), ca.jacobian(ch.x_next, u)]
    outs += [ch.y, ca.jacobian(ch.y, x), ca.jacobian(ch.y, u)]
    if ch.h.shape[0]:
        outs += [ch.h, ca.jacobian(ch.h, x), ca.jacobian(ch.h, u)]
    stage = ca.Function(f"{ch.name}_lin", [x, u, p], outs).map(N)
    term = ca.Function(
        f"{ch.name}_lin_e",
        [x, p],
        [ch.y_e, ca.jacobian(ch.y_e, x), ch.h_e, ca.jacobian(ch.h_e, x)],
    )
    return stage, term
