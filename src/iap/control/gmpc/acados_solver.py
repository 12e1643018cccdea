"""One channel's OCP as a code-generated acados solver (SQP-RTI, HPIPM), cached.

Generated C code depends only on the problem's *shape* (channel, horizon, number of
obstacles, frame of U); every number (masses, bounds, weights, references, step) is
a runtime parameter. So a shape is generated and compiled once, into
``$IAP_CACHE_DIR`` (default ``~/.cache/iap``)``/acados/<shape-hash>``, under a file
lock (parallel test workers and Dask workers share the cache), and loaded from there
afterwards. The hash covers the source of this module and of ``problem.py``, so any
change to the formulation rebuilds.

Both solvers implement :class:`~iap.control.gmpc.backend.ChannelBackend`. The hot
path (``set_*``, ``solve``, ``get_*``) calls acados' C interface through ctypes
functions bound once: the stock Python setters re-bind on every call (~10 us each),
which would cost more than the solve itself; only the set-up's ``set_cost`` uses the
stock setter (it checks the dimensions).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import io
import json
import logging
import os
import time
from collections.abc import Callable, Iterator, Sequence
from ctypes import c_char_p, c_int, c_void_p
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg

from iap.control.gmpc import problem as problem_module
from iap.control.gmpc import stage_io
from iap.control.gmpc.acados_env import acados_install_dir, acados_template
from iap.control.gmpc.backend import ChannelBackend, SolveStatus
from iap.control.gmpc.problem import ChannelOcp
from iap.disk_cache import cache_base
from iap.model.types import BoolArray, FloatArray, IntArray

log = logging.getLogger(__name__)

# Lower bounds of the (normalised, one-sided) nonlinear constraints: finite and modest,
# since huge inactive bounds slow HPIPM's interior point down to its iteration limit.
H_LOWER = -1e3

# acados' return values (acados/utils/types.h; 6 and 7 exist in newer acados only)
_STATUS = {
    0: SolveStatus.OK,  # ACADOS_SUCCESS
    1: SolveStatus.NAN,  # ACADOS_NAN_DETECTED
    2: SolveStatus.MAX_ITER,  # ACADOS_MAXITER
    3: SolveStatus.MIN_STEP,  # ACADOS_MINSTEP
    4: SolveStatus.QP_FAILURE,  # ACADOS_QP_FAILURE
    6: SolveStatus.UNBOUNDED,  # ACADOS_UNBOUNDED
    7: SolveStatus.TIMEOUT,  # ACADOS_TIMEOUT
}


_METHOD = "acados SQP-RTI (Gauss-Newton), HPIPM"


def acados_status(code: int) -> SolveStatus:
    """The status of acados' solve return value ``code`` (ERROR for any other, e.g.
    ACADOS_READY, 5, which a solve never returns)."""
    return _STATUS.get(code, SolveStatus.ERROR)


def cache_root() -> Path:
    """The compiled solvers' folder: :func:`iap.disk_cache.cache_base` / "acados"."""
    return cache_base() / "acados"


# The formulation's source as this process imported it: read once, at import, so that a
# long-lived process (a campaign's worker) never files a solver built from the code it
# runs under the name of a source edited on disk since.
_SOURCE = Path(problem_module.__file__).read_bytes() + Path(__file__).read_bytes()


def shape_key(ch: ChannelOcp, horizon: int, tag: str) -> str:
    """Cache name of a solver: the formulation's source, the shape, and the acados
    installation it links against (a solver built by another environment's acados
    would load a library that may no longer exist)."""
    lib = str(acados_install_dir().resolve())
    shape = f"{ch.name}|{horizon}|{tag}|{ch.ng}|{ch.ng_soft}|{ch.ng_e}|{ch.layout.blocks}|{lib}"
    h = hashlib.sha256(_SOURCE + shape.encode())
    return f"iap_{ch.name}_{h.hexdigest()[:12]}"


def _acados_ocp(ch: ChannelOcp, horizon: int, name: str, export_dir: Path, hpipm_mode: str) -> Any:
    at = acados_template()
    ocp = at.AcadosOcp()
    model = at.AcadosModel()
    model.name = name
    model.x, model.u, model.p = ch.x, ch.u, ch.p
    model.disc_dyn_expr = ch.x_next
    model.cost_y_expr = ch.y
    # one QP per step (SQP-RTI): the terminal row's curvature rows too (ChannelOcp)
    model.cost_y_expr_e = ca.vertcat(ch.y_e, ch.y_e_curvature)
    if ch.h.shape[0]:
        model.con_h_expr = ch.h
    model.con_h_expr_e = ch.h_e
    ocp.model = model
    nx, nu = ch.x.shape[0], ch.u.shape[0]
    ny, ny_e = ch.y.shape[0], model.cost_y_expr_e.shape[0]
    nh, nh_e = ch.h.shape[0], ch.h_e.shape[0]
    ocp.dims.N = horizon
    ocp.parameter_values = np.zeros(ch.p.shape[0])
    ocp.cost.cost_type = "NONLINEAR_LS"
    ocp.cost.cost_type_e = "NONLINEAR_LS"
    ocp.cost.W = np.eye(ny)
    ocp.cost.W_e = np.eye(ny_e)
    ocp.cost.yref = np.zeros(ny)
    ocp.cost.yref_e = np.zeros(ny_e)
    c = ocp.constraints
    c.x0 = np.zeros(nx)
    c.idxbu = np.arange(nu)
    c.lbu, c.ubu = -1e3 * np.ones(nu), 1e3 * np.ones(nu)
    if nh:
        c.lh, c.uh = H_LOWER * np.ones(nh), np.ones(nh)
    c.lh_e, c.uh_e = H_LOWER * np.ones(nh_e), np.ones(nh_e)
    ns = len(ch.h_soft) + ch.ng_soft
    if ch.h_soft:
        c.idxsh = np.array(ch.h_soft)
    if ch.ng:  # numbers set at run time (the controller's polytopes)
        c.C, c.D = np.zeros((ch.ng, nx)), np.zeros((ch.ng, nu))
        c.lg, c.ug = H_LOWER * np.ones(ch.ng), -H_LOWER * np.ones(ch.ng)
        if ch.ng_soft:
            c.idxsg = np.arange(ch.ng_soft)
    if ch.ng_e:
        c.C_e = np.zeros((ch.ng_e, nx))
        c.lg_e, c.ug_e = H_LOWER * np.ones(ch.ng_e), -H_LOWER * np.ones(ch.ng_e)
        c.idxsg_e = np.arange(ch.ng_e)
    if ch.bx_idx:
        c.idxbx = np.array(ch.bx_idx)
        # open until the controller sets them (each is a cosine or a rate in rad/s)
        c.lbx, c.ubx = -1e3 * np.ones(len(ch.bx_idx)), 1e3 * np.ones(len(ch.bx_idx))
        c.idxsbx = np.arange(len(ch.bx_idx))
        c.idxbx_e = np.array(ch.bx_idx)
        c.lbx_e, c.ubx_e = c.lbx.copy(), c.ubx.copy()
        c.idxsbx_e = np.arange(len(ch.bx_idx))
        ns += len(ch.bx_idx)
    ns_e = len(ch.bx_idx) + ch.ng_e + len(ch.h_e_soft)
    if ch.h_e_soft:
        c.idxsh_e = np.array(ch.h_e_soft)
    if ns:
        ocp.cost.zl = ocp.cost.zu = np.ones(ns)
        ocp.cost.Zl = ocp.cost.Zu = np.ones(ns)
    if ns_e:
        ocp.cost.zl_e = ocp.cost.zu_e = np.ones(ns_e)
        ocp.cost.Zl_e = ocp.cost.Zu_e = np.ones(ns_e)
    o = ocp.solver_options
    o.tf = float(horizon)  # unit time steps: dt lives in the dynamics and in W
    o.integrator_type = "DISCRETE"
    # Gauss-Newton: exact here for the cost (its residuals are linear in (x, u)); the
    # round bounds are polytopes (linear), so the QP sees every constraint exactly.
    o.hessian_approx = "GAUSS_NEWTON"
    o.nlp_solver_type = "SQP_RTI"
    o.qp_solver = "PARTIAL_CONDENSING_HPIPM"
    o.qp_solver_cond_N = horizon
    o.qp_solver_iter_max = 50
    o.qp_solver_warm_start = 1
    o.hpipm_mode = hpipm_mode
    o.print_level = 0
    o.ext_fun_compile_flags = "-O2"
    ocp.code_export_directory = str(export_dir / "c_generated_code")
    return ocp


def load_or_build(name: str, make_ocp: Callable[[Path], Any]) -> tuple[Any, float, bool]:
    """The acados solver ``name`` from the cache, generated and compiled first if absent.

    ``make_ocp(export_dir)`` returns the AcadosOcp (exporting into ``export_dir``).
    One file lock per shape: parallel test and Dask workers build it once. Returns
    (solver, build time in s as recorded when it was built, built now?).
    """
    root = cache_root()
    root.mkdir(parents=True, exist_ok=True)
    export = root / name
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = export / "BUILT"
        built = done.exists()
        export.mkdir(parents=True, exist_ok=True)
        if not built:  # the CLI shows this (logger "iap"); the build takes a while
            log.info(
                "building the MPC solver for this problem shape (%s), once: ~10 s; cached in %s",
                name,
                root,
            )
        ocp = make_ocp(export)
        t0 = time.perf_counter()
        quiet = contextlib.nullcontext() if built else _quiet_fds()
        with contextlib.redirect_stdout(io.StringIO()), quiet:
            solver = acados_template().AcadosOcpSolver(
                ocp,
                json_file=str(export / "acados_ocp.json"),
                build=not built,
                generate=not built,
                verbose=False,
            )
        if built:
            build_s = float(json.loads(done.read_text())["build_time_s"])
        else:
            build_s = time.perf_counter() - t0
            done.write_text(json.dumps({"build_time_s": build_s}))
    return solver, build_s, not built


class AcadosChannelSolver:
    """A loaded solver for one channel with a fast ctypes hot path (a ChannelBackend)."""

    converges = False
    failovers = 0

    def __init__(self, ch: ChannelOcp, horizon: int, tag: str, hpipm_mode: str = "SPEED"):
        self.description = f"{_METHOD} ({hpipm_mode.lower()} mode)"
        self.ch, self.N = ch, horizon
        self.nx, self.nu = ch.x.shape[0], ch.u.shape[0]
        self.name = shape_key(ch, horizon, f"{tag}|{hpipm_mode}")
        solver, self.build_time_s, self.built_now = load_or_build(
            self.name, lambda export: _acados_ocp(ch, horizon, self.name, export, hpipm_mode)
        )
        self._solver = solver  # keeps the library and capsule alive
        self._bind(solver)

    # ---- fast C bindings -------------------------------------------------------------
    def _bind(self, s: Any) -> None:
        lib = s.shared_lib
        self._config, self._dims = s.nlp_config, s.nlp_dims
        self._out, self._in, self._capsule = s.nlp_out, s.nlp_in, s.capsule
        self._out_set = lib.ocp_nlp_out_set
        self._out_set.argtypes = [c_void_p, c_void_p, c_void_p, c_int, c_char_p, c_void_p]
        self._out_get = lib.ocp_nlp_out_get
        self._out_get.argtypes = [c_void_p, c_void_p, c_void_p, c_int, c_char_p, c_void_p]
        self._con_set = lib.ocp_nlp_constraints_model_set
        self._con_set.argtypes = [c_void_p, c_void_p, c_void_p, c_int, c_char_p, c_void_p]
        self._params = getattr(lib, f"{self.name}_acados_update_params")
        self._params.argtypes = [c_void_p, c_int, c_void_p, c_int]
        self._solve = getattr(lib, f"{self.name}_acados_solve")
        self._solve.argtypes = [c_void_p]
        self._solve.restype = c_int
        # the solver's statistics (the QP's status and iterations per SQP iteration)
        self._nlp_get = lib.ocp_nlp_get
        self._nlp_get.argtypes = [c_void_p, c_void_p, c_char_p, c_void_p]
        self._nlp_solver = s.nlp_solver
        self._count = np.zeros(1, dtype=np.int64)
        self._count_at = self._ptr(self._count)
        stat_m, stat_n = self._get_count(b"stat_m"), self._get_count(b"stat_n")
        self._stat_m, self._stat = stat_m, np.zeros((stat_n + 1) * stat_m)
        self._stat_at = self._ptr(self._stat)
        # whole-horizon transfers in one C call each (stage_io.c), given these functions
        self._io = stage_io.library(cache_root())
        self._params_at = stage_io.address(self._params)
        self._out_set_at = stage_io.address(self._out_set)
        self._out_get_at = stage_io.address(self._out_get)
        self._con_set_at = stage_io.address(self._con_set)
        # the hot path's buffers: one row per stage, addresses taken once (a ctypes
        # pointer per call cost more than the copy into the buffer)
        N, npar = self.N, self.ch.p.shape[0]
        self._X, self._U = np.empty((N + 1, self.nx)), np.empty((N, self.nu))
        self._P = np.empty((N + 1, npar))
        self._P_at = [self._P[i].ctypes.data for i in range(N + 1)]
        ch = self.ch  # stage N's multipliers: lower and upper of each row and slack
        n_slack_e = len(ch.bx_idx) + ch.ng_e + len(ch.h_e_soft)
        self._lam_e = np.empty(2 * (len(ch.bx_idx) + ch.ng_e + ch.h_e.shape[0] + n_slack_e))
        # the per-step reads' and x0's buffers, addresses taken once (``a.ctypes`` costs
        # about 4 µs a call)
        self._su_e, self._x0, self._u0 = np.empty(n_slack_e), np.empty(self.nx), np.empty(self.nu)
        self._lam_e_at, self._su_e_at = self._ptr(self._lam_e), self._ptr(self._su_e)
        self._x0_at, self._u0_at = self._ptr(self._x0), self._ptr(self._u0)

    @staticmethod
    def _ptr(a: np.ndarray[Any, Any]) -> int:
        """The address of ``a``'s data (a c_void_p argument; the caller keeps ``a``)."""
        return int(a.ctypes.data)

    def set_cost(self, stage: int, field: str, value: FloatArray) -> None:
        # set-up only: the stock, checked call
        self._solver.cost_set(stage, field, self.full_cost(stage, field, value))

    def full_cost(self, stage: int, field: str, value: FloatArray) -> FloatArray:
        """The cost data as this solver takes it: stage N's "W" (ny_e, ny_e) with the
        curvature rows' weight 1 after it (their scale is in the parameters)."""
        n_curv = self.ch.y_e_curvature.shape[0]
        if stage != self.N or field != "W" or not n_curv:
            return value
        return np.asarray(scipy.linalg.block_diag(value, np.eye(n_curv)))

    def set_params(self, stage: int, p: FloatArray) -> None:
        self._P[stage] = p
        self._params(self._capsule, stage, self._P_at[stage], self._P.shape[1])

    def set_params_stages(self, P: FloatArray) -> None:
        k = len(P)
        self._P[:k] = P
        status = self._io.iap_set_params(
            self._params_at, self._capsule, self._P.ctypes.data, k, self._P.shape[1]
        )
        assert status == 0, f"acados update_params returned {status}"

    def set_stage_constraints(
        self, stages: Sequence[int] | IntArray, field: str, values: FloatArray
    ) -> None:
        if field in ("C", "D"):  # each stage's matrix column-major, as acados reads it
            block = np.ascontiguousarray(np.swapaxes(values, 1, 2), dtype=float)
        else:
            block = np.ascontiguousarray(values, dtype=float)
        at = np.ascontiguousarray(stages, dtype=np.intc)
        status = self._io.iap_in_stages(
            self._con_set_at,
            self._config,
            self._dims,
            self._in,
            field.encode(),
            at.ctypes.data,
            len(at),
            block.ctypes.data,
            block[0].size if len(block) else 0,
        )
        assert status == 0, f"acados constraints_model_set({field}) returned {status}"

    def set_x0(self, x0: FloatArray) -> None:
        self._x0[:] = x0
        self._con_set(self._config, self._dims, self._in, 0, b"lbx", self._x0_at)
        self._con_set(self._config, self._dims, self._in, 0, b"ubx", self._x0_at)

    def set_constraint(self, stage: int, field: str, value: FloatArray) -> None:
        v = np.ascontiguousarray(value, dtype=float)
        self._con_set(self._config, self._dims, self._in, stage, field.encode(), self._ptr(v))

    def set_matrix(self, stage: int, field: str, value: FloatArray) -> None:
        """A constraint matrix (C, D), passed column-major as acados expects."""
        v = np.asfortranarray(value, dtype=float)
        self._con_set(self._config, self._dims, self._in, stage, field.encode(), self._ptr(v))

    def set_iterate(self, X: FloatArray, U: FloatArray) -> None:
        """Initial guess: X (N+1, nx), U (N, nu)."""
        self._X[:], self._U[:] = X, U
        self._transfer(self._out_set_at)

    def reset_memory(self) -> None:
        """Forget the iterate and the QP solver's warm start (after a failed solve)."""
        self._solver.reset()

    def solve(self) -> SolveStatus:
        """acados' status, except that a QP stopped at its iteration limit is
        QP_MAX_ITER: acados' SQP-RTI reports success then, but the iterate is not the
        QP's solution (rows the QP carries may be violated)."""
        status = acados_status(self.solve_code())
        if status is SolveStatus.OK and acados_status(self.last_qp()[0]) is SolveStatus.MAX_ITER:
            return SolveStatus.QP_MAX_ITER
        return status

    def last_qp(self) -> tuple[int, int]:
        """The last SQP iteration's QP: (its status, in acados' codes (:func:`acados_status`
        reads them; ACADOS_MAXITER: the QP solver stopped at its iteration limit), its
        iterations); (0, 0) when the solve stopped before a QP."""
        iters = self._get_count(b"sqp_iter")
        if iters < 1:
            return 0, 0
        self._nlp_get(self._config, self._nlp_solver, b"statistics", self._stat_at)
        # column-major, one row per SQP iteration (0..iters): iteration, then one
        # column per statistic (SQP-RTI: the QP's status, its iterations)
        rows = min(self._stat_m, iters + 1)
        last = rows - 1
        return int(self._stat[last + rows]), int(self._stat[last + 2 * rows])

    def _get_count(self, field: bytes) -> int:
        """An integer statistic of the solver ("sqp_iter", "stat_m", "stat_n")."""
        self._nlp_get(self._config, self._nlp_solver, field, self._count_at)
        return int(self._count[0])

    def solve_code(self) -> int:
        """One solve; acados' return value (what :meth:`solve` maps to a status)."""
        return int(self._solve(self._capsule))

    def get_iterate(self) -> tuple[FloatArray, FloatArray]:
        self._transfer(self._out_get_at)
        return self._X.copy(), self._U.copy()

    def _transfer(self, out_fn: int) -> None:
        """Every stage's x and u between the buffers and acados' iterate (``out_fn``:
        ocp_nlp_out_set or ocp_nlp_out_get)."""
        c, d, o = self._config, self._dims, self._out
        self._io.iap_out_stages(out_fn, c, d, o, b"x", self.N + 1, self._X.ctypes.data, self.nx)
        self._io.iap_out_stages(out_fn, c, d, o, b"u", self.N, self._U.ctypes.data, self.nu)

    def get_u0(self) -> FloatArray:
        self._out_get(self._config, self._dims, self._out, 0, b"u", self._u0_at)
        return self._u0.copy()

    def terminal_slack(self) -> FloatArray:
        """Upper slacks of the terminal soft constraints (0 where they hold exactly),
        ordered as acados orders them: state bounds, linear, nonlinear."""
        self._out_get(self._config, self._dims, self._out, self.N, b"su", self._su_e_at)
        return self._su_e.copy()

    def terminal_multipliers(self) -> FloatArray:
        """The multipliers of the terminal nonlinear rows' upper bounds (nh_e,) at the
        last solution. acados orders a stage's multipliers lower (bounds, linear,
        nonlinear), upper (the same), then the slacks' bounds."""
        nb, ng, nh = len(self.ch.bx_idx), self.ch.ng_e, self.ch.h_e.shape[0]
        self._out_get(self._config, self._dims, self._out, self.N, b"lam", self._lam_e_at)
        start = 2 * (nb + ng) + nh
        return self._lam_e[start : start + nh].copy()


@contextlib.contextmanager
def _quiet_fds() -> Iterator[None]:
    """Silence the compiler's output on the real stdout/stderr during a build."""
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


class StageRecord:
    """The latest value of every (field, stage) a backend was given: per field one
    array over the stages (N + 1 rows) and which stages were set. Replayed into another
    backend, it gives that one the same data (each (field, stage) is independent, so
    the latest values are all that counts): the failover's twin. "p" holds the
    parameters, "x0" the initial state (stage 0), any other field a bound or a matrix."""

    def __init__(self, horizon: int):
        self.N = horizon
        self._values: dict[str, FloatArray] = {}
        self._set: dict[str, BoolArray] = {}
        self.changes = 0  # values put so far: equal counts, the same data

    def put(self, field: str, stages: Sequence[int] | IntArray, values: FloatArray) -> None:
        """``values`` (len(stages), ...): one row per stage. A bound or matrix of the
        terminal stage, whose shape differs, is kept apart ("<field>_e")."""
        if field != "p" and len(stages) == 1 and stages[0] == self.N:
            field += "_e"
        store = self._values.get(field)
        if store is None:
            store = self._values[field] = np.zeros((self.N + 1, *np.shape(values)[1:]))
            self._set[field] = np.zeros(self.N + 1, dtype=bool)
        store[stages] = values
        self._set[field][stages] = True
        self.changes += 1

    def put_one(self, field: str, stage: int, value: FloatArray) -> None:
        """:meth:`put` for one stage (``value``: its row), without the fancy indexing
        (the hot path's calls: x0 and a stage's parameters, every step)."""
        key = field + "_e" if field != "p" and stage == self.N else field
        store = self._values.get(key)
        if store is None:
            self.put(field, [stage], np.asarray(value, dtype=float)[None])
            return
        store[stage] = value
        self._set[key][stage] = True
        self.changes += 1

    def replay(self, into: ChannelBackend) -> None:
        """Every recorded value, stage by stage, into the backend ``into``."""
        for key, store in self._values.items():
            field = key.removesuffix("_e")
            for i in np.flatnonzero(self._set[key]).tolist():
                if field == "p":
                    into.set_params(i, store[i])
                elif field == "x0":
                    into.set_x0(store[i])
                elif field in ("C", "D"):
                    into.set_matrix(i, field, store[i])
                else:
                    into.set_constraint(i, field, store[i])

    def params(self, stage: int) -> FloatArray:
        """The parameters last given for ``stage`` (a copy)."""
        p: FloatArray = self._values["p"][stage].copy()
        return p


class FailoverChannelSolver:
    """HPIPM in its fast mode, with a twin in its robust mode for the rare QP it fails
    (a ChannelBackend).

    Cost data (fixed for the run) goes to both solvers. The other calls go to the fast
    solver and are remembered; when its QP fails (HPIPM in "SPEED" mode occasionally
    returns NaN on a badly conditioned step), the same data and initial guess are
    replayed into the "ROBUST" twin, which solves the step, and the fast solver
    continues from the twin's solution. The twin solves the plain Gauss-Newton QP: stage
    N's curvature of the translational terminal row (curv_lam, ChannelOcp) is 0 for it.
    With it, the twin stopped at a minimal step on one step of 20 randomised
    paper-flights (the shifted fallback flew it); without, none did.

    Within a step of several SQP iterations (the first step's converged solve), once
    the twin has taken a QP it takes the step's next ones too, while nothing is set in
    between: the fast solver had failed each of them in turn (a randomised start's
    first step: six takeovers of 50 fast iterations each, docs/gmpc.md "Seventh pass").
    """

    description = f"{_METHOD} (speed mode, robust on failure)"
    converges = False

    def __init__(self, ch: ChannelOcp, horizon: int, tag: str):
        self.fast = AcadosChannelSolver(ch, horizon, tag, "SPEED")
        self.safe = AcadosChannelSolver(ch, horizon, tag, "ROBUST")
        self.ch, self.N, self.nx, self.nu = ch, horizon, self.fast.nx, self.fast.nu
        self.name = self.fast.name
        self.build_time_s = self.fast.build_time_s + self.safe.build_time_s
        self.built_now = self.fast.built_now or self.safe.built_now
        self._record = StageRecord(horizon)  # what the twin is given when it takes over
        # the twin solves the plain Gauss-Newton QP, without the terminal row's curvature
        self._curv_lam = ch.layout.slices()["curv_lam"] if ch.y_e_curvature.shape[0] else None
        self._guess: tuple[FloatArray, FloatArray] | None = None
        self._active = self.fast
        # the record's change count when the twin took the last QP; None: the fast
        # solver's turn (a new guess or a reset since, or no takeover)
        self._twin_took_at: int | None = None
        self.failovers = 0

    def instrument(self, wrap: Callable[[AcadosChannelSolver], Any]) -> None:
        """Route the calls to both solvers through ``wrap(solver)`` (same interface)."""
        self.fast, self.safe = wrap(self.fast), wrap(self.safe)
        self._active = self.fast

    def set_cost(self, stage: int, field: str, value: FloatArray) -> None:
        self.fast.set_cost(stage, field, value)
        self.safe.set_cost(stage, field, value)

    def set_params(self, stage: int, p: FloatArray) -> None:
        self._record.put_one("p", stage, p)
        self.fast.set_params(stage, p)

    def set_params_stages(self, P: FloatArray) -> None:
        self._record.put("p", np.arange(len(P)), P)
        self.fast.set_params_stages(P)

    def set_stage_constraints(
        self, stages: Sequence[int] | IntArray, field: str, values: FloatArray
    ) -> None:
        self._record.put(field, stages, values)
        self.fast.set_stage_constraints(stages, field, values)

    def set_x0(self, x0: FloatArray) -> None:
        self._record.put_one("x0", 0, x0)
        self.fast.set_x0(x0)

    def set_constraint(self, stage: int, field: str, value: FloatArray) -> None:
        self._record.put_one(field, stage, value)
        self.fast.set_constraint(stage, field, value)

    def set_matrix(self, stage: int, field: str, value: FloatArray) -> None:
        self._record.put_one(field, stage, value)
        self.fast.set_matrix(stage, field, value)

    def set_iterate(self, X: FloatArray, U: FloatArray) -> None:
        self._guess = (X, U)  # the caller hands over fresh arrays
        self._twin_took_at = None
        self.fast.set_iterate(X, U)

    def reset_memory(self) -> None:
        self._twin_took_at = None
        self.fast.reset_memory()
        self.safe.reset_memory()

    def solve(self) -> SolveStatus:
        if self._twin_took_at == self._record.changes:  # the step's next SQP iteration
            status = self.safe.solve()
            if status.usable:
                self.fast.set_iterate(*self.safe.get_iterate())
                return status
            self._twin_took_at = None  # then the fast solver first, as on any QP
        self._active = self.fast
        status = self.fast.solve()
        if status.usable:
            return status
        self.failovers += 1
        self._record.replay(self.safe)
        if self._curv_lam is not None:
            p_end = self._record.params(self.N)
            p_end[self._curv_lam] = 0.0
            self.safe.set_params(self.N, p_end)
        if self._guess is not None:
            self.safe.set_iterate(*self._guess)
        status = self.safe.solve()
        if status.usable:
            self._active = self.safe
            self._twin_took_at = self._record.changes
            self.fast.reset_memory()
            self.fast.set_iterate(*self.safe.get_iterate())
        return status

    def get_iterate(self) -> tuple[FloatArray, FloatArray]:
        return self._active.get_iterate()

    def get_u0(self) -> FloatArray:
        return self._active.get_u0()

    def terminal_slack(self) -> FloatArray:
        return self._active.terminal_slack()

    def terminal_multipliers(self) -> FloatArray:
        return self._active.terminal_multipliers()
