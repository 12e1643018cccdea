"""Constraint-aware allocation: u0 -> f_i inside every joint cone and thrust range.

The minimum-norm allocation (eq. 7) ignores the hardware; this one never commands a
force a sub-UAV cannot produce. Every f_i stays in its convex inner set
(:mod:`iap.model.force_cones`: axial thrust >= thrust_min, joint cone, |f_i| <=
thrust_max), and per outer step:

1. fast path: the minimum-norm solution B^+ u0, when it lies in every inner set, is
   already the answer (it minimises |f| over B f = u0, so it also solves step 2);
2. exact: min 1/2 |f|^2  s.t.  B f = u0, f_i in the inner sets (a small SOCP,
   Clarabel). Feasible exactly when u0 is producible (in W); then B f = u0 to the
   solver's tolerance (~1e-8);
3. closest: when u0 is not producible, min 1/2 (u0 - B f)^T Q (u0 - B f) + eps/2 |f|^2
   over the inner sets: the producible wrench closest to u0 in the Q-norm, with
   Q = diag(1, 1, 1, w, w, w) per N^2 and (N m)^2. Torque first by default
   (w = ``torque_weight`` = 100: 0.1 N m of torque error costs as much as 1 N of
   force), because a torque shortfall tilts the platform and moves every sub-UAV
   towards its cone; set w < 1 for force first. The residual u0 - B f is returned
   and logged.
Clarabel is an interior-point solver and has no warm start; steps 2-3 reuse one
solver object per problem and only update its data (presolve off), and the fast
path skips the SOCP whenever the minimum-norm solution is admissible.
"""

from __future__ import annotations

from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp

from iap.allocation.base import Allocator
from iap.model.force_cones import CONE_VACUOUS_RAD, inner_set_excess, sub_uav_force_cones
from iap.model.platform import PlatformModel
from iap.model.types import FloatArray

_SOLVED = (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)
FORCE_REGULARISATION = 1e-6  # eps of step 3 (1/N^2): picks the smallest forces among ties


class _Socp:
    """One Clarabel problem whose b (the wrench rows) changes per call.

    P and A are scipy.sparse CSC matrices, ``cones`` Clarabel cone objects (no stubs)."""

    def __init__(self, P: Any, q: FloatArray, A: Any, b: FloatArray, cones: list[Any]) -> None:
        self._P, self._q, self._A, self._b, self._cones = P, q, A, b, cones
        self._settings = clarabel.DefaultSettings()
        self._settings.verbose = False
        self._settings.presolve_enable = False  # keeps data updates allowed
        self._solver: Any = None  # a clarabel.DefaultSolver once built

    def solve(self, b_head: FloatArray) -> Any:
        """Clarabel's solution (``status``, ``x``) for b with its head replaced."""
        b = self._b.copy()
        b[: len(b_head)] = b_head
        if self._solver is None:
            self._solver = clarabel.DefaultSolver(
                self._P, self._q, self._A, b, self._cones, self._settings
            )
        else:
            self._solver.update(b=b)
        return self._solver.solve()


class ConstrainedAllocator(Allocator):
    kind = "constrained"

    def __init__(self, model: PlatformModel, torque_weight: float = 100.0) -> None:
        self.torque_weight = float(torque_weight)
        self.calls = {"fast": 0, "exact": 0, "closest": 0, "projected": 0}
        super().__init__(model)

    def _rebuild(self) -> None:
        m, kept = self.model, self.kept
        k = len(kept)
        cols = self._kept_columns(self.excluded)
        self._B = B = m.allocation_matrix[:, cols]
        self._pinv = B.T @ np.linalg.inv(B @ B.T)
        self._tmin, self._tmax = m.thrust_min_n[kept], m.thrust_max_n[kept]
        self._cone = m.joint_cone_rad[kept]
        nf = 3 * k
        # exact: x = f;  B f = u0 (zero cone), f in the inner sets
        inner = sub_uav_force_cones(self._tmin, self._tmax, self._cone, nf)
        A = sp.csc_matrix(np.vstack([B, inner.A]))
        cones = [clarabel.ZeroConeT(6), clarabel.NonnegativeConeT(inner.n_nonneg), *inner.cones]
        self._exact = _Socp(
            sp.identity(nf, format="csc"),
            np.zeros(nf),
            A,
            np.concatenate([np.zeros(6), inner.b]),
            cones,
        )
        # closest: x = (f, r);  B f + r = u0, f in the inner sets; cost r^T Q r + eps |f|^2
        inner_r = sub_uav_force_cones(self._tmin, self._tmax, self._cone, nf + 6)
        A_r = sp.csc_matrix(np.vstack([np.hstack([B, np.eye(6)]), inner_r.A]))
        Q = np.concatenate(
            [np.full(nf, FORCE_REGULARISATION), np.ones(3), np.full(3, self.torque_weight)]
        )
        self._closest = _Socp(
            sp.diags(Q, format="csc"),
            np.zeros(nf + 6),
            A_r,
            np.concatenate([np.zeros(6), inner_r.b]),
            cones,
        )

    def _admissible(self, f: FloatArray) -> bool:
        excess = inner_set_excess(f, self._tmin, self._tmax, self._cone)
        return bool(np.all(excess <= 1e-9))

    def _forces_kept(self, u0_body: FloatArray) -> FloatArray:
        f = self._pinv @ u0_body
        if self._admissible(f):
            self.calls["fast"] += 1
            return f
        sol = self._exact.solve(u0_body)
        if sol.status in _SOLVED:
            self.calls["exact"] += 1
            return np.asarray(sol.x)
        sol = self._closest.solve(u0_body)
        if sol.status in _SOLVED:
            self.calls["closest"] += 1
            return np.asarray(sol.x)[: 3 * len(self.kept)]
        # numerically hopeless wrenches (e.g. 1e6 N): each force projected on its own
        self.calls["projected"] += 1
        return self._project_each(f)

    def _project_each(self, f: FloatArray) -> FloatArray:
        """Each f_i moved into its inner set on its own (axial floor, cone, thrust cap):
        admissible, not the closest wrench; the last resort when the SOCPs fail."""
        f = f.reshape(-1, 3).copy()
        a = np.maximum(-f[:, 2], self._tmin)
        lateral = f[:, :2]
        norm = np.linalg.norm(lateral, axis=1)
        cap = np.tan(np.minimum(self._cone, CONE_VACUOUS_RAD)) * a
        scale = np.where(norm > cap, cap / np.maximum(norm, 1e-300), 1.0)
        f = np.column_stack([lateral * scale[:, None], -a])
        mag = np.linalg.norm(f, axis=1)
        f *= np.minimum(1.0, self._tmax / np.maximum(mag, 1e-300))[:, None]
        return f.ravel()
