"""The contract between the gmpc controller and a channel solver (acados or IPOPT).

The controller solves two channel OCPs per step (the rotational and the translational
one, :mod:`iap.control.gmpc.problem`), each by a :class:`ChannelBackend`. It talks to
them through these methods only:
:class:`~iap.control.gmpc.acados_solver.FailoverChannelSolver` (real time) and
:class:`~iap.control.gmpc.ipopt_solver.IpoptChannelSolver` (the converged reference)
implement them, and a test's fake needs nothing else.

Shapes follow the channel's :class:`~iap.control.gmpc.problem.ChannelOcp`: N stages
(0..N-1 with an input, N terminal), ``nx`` states, ``nu`` inputs, ``np`` parameters.
Units are the OCP's: SI throughout (N, N m, m/s, rad/s; rotation entries and
normalised constraints are unitless). Every number set stays in the solver until it is
set again; :meth:`ChannelBackend.reset_memory` forgets only the iterate and the warm
start.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from iap.model.types import FloatArray, IntArray

if TYPE_CHECKING:
    from iap.control.gmpc.problem import ChannelOcp


class SolveStatus(enum.Enum):
    """What one :meth:`ChannelBackend.solve` returned, whichever solver ran.

    Each backend maps its own codes explicitly (acados' integer return value,
    IPOPT's ``return_status``); :attr:`usable` says whether the controller may apply
    the iterate.
    """

    OK = "ok"  # acados ACADOS_SUCCESS (0); IPOPT Solve_Succeeded
    ACCEPTABLE = "acceptable"  # IPOPT Solved_To_Acceptable_Level
    # acados ACADOS_MAXITER (2): the SQP iteration budget spent; the real-time iteration
    # stops there by design, so the iterate is used
    MAX_ITER = "max_iter"
    # IPOPT Maximum_Iterations_Exceeded, Restoration_Failed, ...: a solver meant to
    # converge did not (not a solution)
    NOT_CONVERGED = "not_converged"
    NAN = "nan"  # acados ACADOS_NAN_DETECTED (1); IPOPT Invalid_Number_Detected
    MIN_STEP = "min_step"  # acados ACADOS_MINSTEP (3); IPOPT Search_Direction_Becomes_Too_Small
    QP_FAILURE = "qp_failure"  # acados ACADOS_QP_FAILURE (4): the QP solver (HPIPM) failed
    # the QP solver (HPIPM) stopped at its iteration limit: acados' SQP-RTI returns
    # ACADOS_SUCCESS then, but the iterate is not the QP's solution
    QP_MAX_ITER = "qp_max_iter"
    INFEASIBLE = "infeasible"  # IPOPT Infeasible_Problem_Detected
    UNBOUNDED = "unbounded"  # acados ACADOS_UNBOUNDED (6, newer acados); IPOPT Diverging_Iterates
    TIMEOUT = "timeout"  # acados ACADOS_TIMEOUT (7, newer acados); IPOPT Maximum_*Time_Exceeded
    ERROR = "error"  # any other code: a solver error
    # the controller's, not a solver's: the facet working sets still missed a violated
    # row after the allowed re-solves (iap.control.gmpc.working_set)
    ROWS_MISSING = "rows_missing"

    @property
    def usable(self) -> bool:
        """The solver's iterate may be applied (else the controller falls back)."""
        return self in _USABLE


_USABLE = frozenset({SolveStatus.OK, SolveStatus.ACCEPTABLE, SolveStatus.MAX_ITER})


@dataclass(frozen=True)
class StepStatus:
    """The statuses of one outer step's two solves (the last of each channel's
    iterations)."""

    rot: SolveStatus
    trans: SolveStatus

    @property
    def usable(self) -> bool:
        return self.rot.usable and self.trans.usable


@runtime_checkable
class ChannelBackend(Protocol):
    """One channel's OCP, solved on demand from the numbers set so far."""

    name: str  # the solver's name (acados: its cache key)
    N: int  # horizon, stages
    nx: int
    nu: int
    description: str  # the method, for summary.json's ``solver``
    converges: bool  # each solve() runs to convergence: one call per step suffices
    build_time_s: float  # code generation and compilation, s (as recorded when built)
    built_now: bool  # built by this process (not loaded from the cache)
    failovers: int  # solves a backup solver took over (so far)

    def set_cost(self, stage: int, field: str, value: FloatArray) -> None:
        """Cost data, fixed during a run: "W" the residual weight (ny, ny) (stage N:
        (ny_e, ny_e)); "zl", "zu" (L1) and "Zl", "Zu" (L2) the penalties (ns,) of the
        soft constraints' lower and upper slacks."""

    def set_constraint(self, stage: int, field: str, value: FloatArray) -> None:
        """A bound vector: "lbu"/"ubu" (nu,), "lbx"/"ubx" (the bounded states'),
        "lg"/"ug" of C x + D u (ng,), "lh"/"uh" of the nonlinear h (nh,)."""

    def set_matrix(self, stage: int, field: str, value: FloatArray) -> None:
        """A constraint matrix of lg <= C x + D u <= ug: "C" (ng, nx), "D" (ng, nu)."""

    def set_params(self, stage: int, p: FloatArray) -> None:
        """Stage ``stage``'s parameters (np,), packed by the channel's ParamLayout."""

    def set_params_stages(self, P: FloatArray) -> None:
        """Stages 0..k-1's parameters at once: the rows of P (k, np)."""

    def set_stage_constraints(
        self, stages: Sequence[int] | IntArray, field: str, values: FloatArray
    ) -> None:
        """One field of several stages at once: "C" or "D" with ``values`` (k, ng, ncols)
        as :meth:`set_matrix` takes them, any other field as :meth:`set_constraint`
        does, (k, width)."""

    def set_x0(self, x0: FloatArray) -> None:
        """The measured initial state (nx,): stage 0's state is fixed to it."""

    def set_iterate(self, X: FloatArray, U: FloatArray) -> None:
        """Initial guess: X (N+1, nx), U (N, nu)."""

    def solve(self) -> SolveStatus:
        """One solve from the current data and iterate (acados: one SQP-RTI iteration;
        IPOPT: to convergence)."""

    def get_iterate(self) -> tuple[FloatArray, FloatArray]:
        """The current iterate (X (N+1, nx), U (N, nu)), copies."""

    def get_u0(self) -> FloatArray:
        """The first input (nu,): tau0 (N m, body) or F (N)."""

    def terminal_slack(self) -> FloatArray:
        """Upper slacks of the terminal soft constraints (0 where they hold exactly),
        ordered: state bounds, linear, nonlinear."""

    def terminal_multipliers(self) -> FloatArray:
        """Multipliers of the terminal nonlinear rows' upper bounds (nh_e,) at the last
        solution (>= 0; the terminal row's curvature, ChannelOcp.y_e_curvature)."""

    def reset_memory(self) -> None:
        """Forget the iterate and the warm start (after a failed solve); the data set
        stays."""


class _PerStage(Protocol):
    def set_params(self, stage: int, p: FloatArray) -> None: ...
    def set_matrix(self, stage: int, field: str, value: FloatArray) -> None: ...
    def set_constraint(self, stage: int, field: str, value: FloatArray) -> None: ...


class StageLoops:
    """:meth:`ChannelBackend.set_params_stages` and
    :meth:`~ChannelBackend.set_stage_constraints` as loops over the per-stage calls,
    for a backend where one call per stage costs nothing that matters (IPOPT, the
    export's recorder, tests' fakes). acados has its own, in one C call each."""

    def set_params_stages(self: _PerStage, P: FloatArray) -> None:
        for i, p in enumerate(P):
            self.set_params(i, p)

    def set_stage_constraints(
        self: _PerStage, stages: Sequence[int] | IntArray, field: str, values: FloatArray
    ) -> None:
        put = self.set_matrix if field in ("C", "D") else self.set_constraint
        for i, v in zip(stages, values, strict=True):
            put(int(i), field, v)


class BackendFactory(Protocol):
    """What builds a :class:`ChannelBackend`: a backend's class, called as
    ``cls(channel OCP, horizon in stages, tag)`` (``tag``: the shape's name in the
    solver cache). The controller's ``BACKENDS`` table maps names to these."""

    def __call__(self, ch: ChannelOcp, horizon: int, tag: str, /) -> ChannelBackend: ...
