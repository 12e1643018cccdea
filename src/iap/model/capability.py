"""Can the sub-UAVs really produce every wrench of U? (eqs. (5) and (6))

The admissible set U of eq. (6) is a design choice; the wrenches the sub-UAVs can
produce are fixed by the hardware. With u0 = B f (eq. 5, f_i the body-frame force of
sub-UAV i on the MP), the producible set at attitude R0 is

    W = {B f : each f_i admissible},

where f_i is admissible when its thrust axis -f_i/|f_i| lies in the joint cone of
half-angle c_i around the MP's +z body axis (equivalently, the angle between f_i and
-e3 is at most c_i) and thrust_min_i <= |f_i| <= thrust_max_i.

The minimum-thrust constraint |f_i| >= thrust_min_i is nonconvex. It is replaced by the
conservative convex inner approximation on the axial component a_i = -f_i,z:

    a_i >= thrust_min_i,   ||(f_i,x, f_i,y)|| <= tan(c_i) a_i,   ||f_i|| <= thrust_max_i

(the two cones are exact; a_i >= thrust_min_i implies |f_i| >= thrust_min_i). The
inner set W_in is a subset of W, so every margin computed here is conservative: a
wrench reported producible really is producible, a reported shortfall may be partly
an artefact of the approximation (only when some thrust sits near thrust_min).

For each sampled attitude R0 and each sampled extreme point u of U (expressed in the
body frame), the SOCP

    maximise alpha  s.t.  B f = u_h + alpha (u - u_h),  f_i in the inner set,
                          0 <= alpha <= ALPHA_MAX

is solved with Clarabel, u_h = bounds.hover_wrench_body(R0) being the centre of U.
alpha* >= 1 means u is producible with relative margin alpha* - 1. Because W_in is
convex, the smallest alpha* over U is attained at an extreme point of U (sphere of the
torque ball x circle of the horizontal disc x ends of the vertical interval), which is
where the samples are placed; the check is still a sampling of attitudes (identity and
tilts of tilt_max and tilt_max / 2 about evenly spaced horizontal axes, then a local
search over tilt angle and axis) and of extreme points, not a proof over the whole set: the true
worst case can only be worse than the reported one.

Note that the cones bound the total force as well: a sum of forces each within c of
-e3 is itself within c of -e3, so a body-frame force leaning more than max c_i from
-e3 is unreachable whatever the thrust limits.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, TypedDict

import clarabel
import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from iap.errors import IapError
from iap.model.force_cones import model_force_cones
from iap.model.platform import PlatformModel
from iap.model.types import FloatArray
from iap.model.wrench_set import WrenchBounds
from iap.so3 import exp_so3, log_so3

ALPHA_MAX = 10.0
_SOLVED = (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)
_INFEASIBLE = (
    clarabel.SolverStatus.PrimalInfeasible,
    clarabel.SolverStatus.AlmostPrimalInfeasible,
)


@dataclass(frozen=True)
class CapabilityReport:
    """Result of :func:`check_wrench_capability`.

    margin: min over samples of alpha* - 1 (>= 0: every sampled wrench of U is
    producible, with that relative margin; -1.0 when hover itself is infeasible;
    at most ALPHA_MAX - 1 = 9, the cap of alpha*).
    """

    margin: float
    worst_attitude_rotvec_rad: tuple[float, float, float]
    worst_wrench_body: tuple[float, float, float, float, float, float]
    hover_feasible: bool
    n_samples: int
    n_attitudes: int = 0
    tilt_max_rad: float = 0.0
    elapsed_s: float = 0.0
    inside: bool = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "inside", bool(self.hover_feasible and self.margin >= 0.0))

    def describe(self) -> str:
        rv = np.degrees(self.worst_attitude_rotvec_rad)
        tilt = math.degrees(self.tilt_max_rad)
        F = self.worst_wrench_body[:3]
        tau = self.worst_wrench_body[3:]
        where = (
            f"attitude rotvec ({rv[0]:.1f}, {rv[1]:.1f}, {rv[2]:.1f}) deg, "
            f"body wrench F = ({F[0]:.2f}, {F[1]:.2f}, {F[2]:.2f}) N, "
            f"tau = ({tau[0]:.2f}, {tau[1]:.2f}, {tau[2]:.2f}) N m"
        )
        head = (
            f"Wrench capability over {self.n_samples} sampled extreme wrenches of U at "
            f"{self.n_attitudes} attitudes (tilt up to {tilt:.1f} deg): "
        )
        if not self.hover_feasible:
            body = (
                "the sub-UAVs cannot even hold hover at "
                f"attitude rotvec ({rv[0]:.1f}, {rv[1]:.1f}, {rv[2]:.1f}) deg, "
                "so U is not producible (margin -1)."
            )
        elif self.inside:
            body = (
                f"U lies inside the producible wrench set with margin "
                f"{100 * self.margin:+.1f}% (every sampled wrench can be produced, and "
                f"{1 + self.margin:.3f} times as far from hover too); tightest at {where}."
            )
        else:
            body = (
                f"U is NOT inside the producible wrench set: margin "
                f"{100 * self.margin:+.1f}%, i.e. only {100 * (1 + self.margin):.1f}% of "
                f"the way from hover towards the worst wrench can be produced ({where})."
            )
        tail = (
            " The minimum thrust is approximated by the axial component (a conservative "
            "inner approximation), so the margin is a lower bound."
        )
        return head + body + tail


class AlphaSocp:
    """The SOCP of one platform; the matrix depends on the sample only via one column.

    Variables x = (f_1, ..., f_n, alpha). Clarabel form: A x + s = b, s in K, with
    K = {0}^6 x R_+^(n+2) x prod_i SOC(3) x prod_i SOC(4).
    """

    def __init__(self, model: PlatformModel, alpha_max: float = ALPHA_MAX):
        n = model.n
        nv = 3 * n + 1
        B = np.asarray(model.allocation_matrix, dtype=float)
        # Equality B f - alpha d = u_h (the alpha column is filled per sample), then
        # -alpha <= 0, alpha <= alpha_max, then each f_i in its inner set.
        eq = np.zeros((6, nv))
        eq[:, : 3 * n] = B
        box = np.zeros((2, nv))
        box[0, -1], box[1, -1] = -1.0, 1.0
        inner = model_force_cones(model, nv)
        rows = [eq, box, inner.A]
        b = [np.zeros(6), np.array([0.0, float(alpha_max)]), inner.b]
        cones = [clarabel.ZeroConeT(6), clarabel.NonnegativeConeT(2 + inner.n_nonneg)]
        cones += inner.cones

        A_dense = np.vstack(rows)
        # Keep all six equality entries of the alpha column stored (explicit zeros
        # allowed) so that its sparsity pattern never changes between samples.
        mask = A_dense != 0.0
        mask[:6, -1] = True
        indptr, indices, data = [0], [], []
        for j in range(nv):
            rj = np.flatnonzero(mask[:, j])
            indices.extend(rj.tolist())
            data.extend(A_dense[rj, j].tolist())
            indptr.append(len(indices))
        self._A = sp.csc_matrix(
            (np.array(data), np.array(indices, dtype=np.int64), np.array(indptr, dtype=np.int64)),
            shape=A_dense.shape,
        )
        col_start = indptr[-2]
        assert np.array_equal(self._A.indices[col_start : col_start + 6], np.arange(6))
        self._alpha_col = slice(col_start, col_start + 6)
        self._b = np.concatenate(b)
        self._q = np.zeros(nv)
        self._q[-1] = -1.0
        self._P = sp.csc_matrix((nv, nv))
        self._cones = cones
        self.n = n
        self.alpha_max = float(alpha_max)
        self._settings = clarabel.DefaultSettings()
        self._settings.verbose = False
        self._settings.presolve_enable = False  # keeps data updates allowed
        self._settings.input_sparse_dropzeros = False
        self._solver: Any = None  # a clarabel.DefaultSolver once built

    def solve(
        self, u_h: FloatArray, u: FloatArray, *, check_hover: bool = False
    ) -> tuple[float, FloatArray | None]:
        """(alpha*, f (n, 3)), or (nan, None) if infeasible.

        The feasible alphas form an interval that need not contain 0 when hover is
        infeasible; ``check_hover`` first solves with u = u_h to rule that out.
        """
        if check_hover and not np.isfinite(self.solve(u_h, u_h)[0]):
            return float("nan"), None
        d = np.asarray(u, dtype=float) - np.asarray(u_h, dtype=float)
        A_data = self._A.data.copy()
        A_data[self._alpha_col] = -d
        b = self._b.copy()
        b[:6] = u_h
        sol = None
        if self._solver is not None:
            try:
                self._solver.update(A=A_data, b=b)
                sol = self._solver.solve()
            except Exception:  # data update refused: rebuild below
                sol = None
            if sol is not None and sol.status not in _SOLVED + _INFEASIBLE:
                sol = None  # retry from a fresh factorisation/equilibration
        if sol is None:
            A = sp.csc_matrix((A_data, self._A.indices, self._A.indptr), shape=self._A.shape)
            self._solver = clarabel.DefaultSolver(
                self._P, self._q, A, b, self._cones, self._settings
            )
            sol = self._solver.solve()
        if sol.status in _INFEASIBLE:
            return float("nan"), None
        if sol.status not in _SOLVED:
            raise IapError(f"capability SOCP: Clarabel ended with status {sol.status}")
        x = np.asarray(sol.x, dtype=float)
        alpha = float(np.clip(x[-1], 0.0, self.alpha_max))
        return alpha, x[:-1].reshape(self.n, 3)


def solve_max_alpha(
    model: PlatformModel,
    u_h: npt.ArrayLike,
    u: npt.ArrayLike,
    *,
    alpha_max: float = ALPHA_MAX,
) -> tuple[float, FloatArray | None]:
    """max alpha s.t. B f = u_h + alpha (u - u_h), f_i in the inner set, 0 <= alpha <= alpha_max.

    Returns (alpha*, f) with f of shape (n, 3) (body-frame forces on the MP), or
    (nan, None) when alpha = 0 (producing u_h itself) is infeasible. alpha* is capped
    at alpha_max.
    """
    return AlphaSocp(model, alpha_max).solve(
        np.asarray(u_h, float), np.asarray(u, float), check_hover=True
    )


def _attitude_params(tilt_max_rad: float, n_attitudes: int) -> list[tuple[float, float]]:
    """(tilt angle, tilt-axis azimuth) of the sampled attitudes.

    The identity, then n_attitudes - 1 tilts about evenly spaced horizontal body axes,
    alternately of tilt_max and tilt_max / 2 (the worst case need not sit at the largest
    tilt: a thrust-limited one can lie in between). A world-frame yaw before the tilt
    leaves the body-frame U unchanged (the world disc and interval are yaw-invariant),
    and a yaw after it equals a tilt about a rotated axis, so the tilt angle and axis
    azimuth cover all attitudes.
    """
    out = [(0.0, 0.0)]
    k = max(0, int(n_attitudes) - 1)
    if tilt_max_rad == 0.0:
        return out
    for j in range(k):
        t = tilt_max_rad if j % 2 == 0 else 0.5 * tilt_max_rad
        out.append((float(t), 2.0 * math.pi * j / k))
    return out


def _attitudes(tilt_max_rad: float, n_attitudes: int) -> list[FloatArray]:
    return [_tilt(t, psi) for t, psi in _attitude_params(tilt_max_rad, n_attitudes)]


def _tilt(t: float, psi: float) -> FloatArray:
    return exp_so3(t * np.array([math.cos(psi), math.sin(psi), 0.0]))


def _unit(v: FloatArray) -> FloatArray:
    norm: FloatArray = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / norm


def _bound_frame_samples(
    bounds: WrenchBounds, n_samples: int, rng: np.random.Generator
) -> FloatArray:
    """(n_samples, 6) points (F in the bounds' frame, tau in body) on the boundary of U.

    First the pure axis excursions (one of +-tau_m e_k, +-F_h e_x/e_y, +-F_z, the rest
    at the centre), then structured extreme points (torque +-tau_m e_k x 8 horizontal
    directions x top/bottom of the vertical interval), then seeded random extreme points
    (torque uniform on its sphere, horizontal direction uniform, vertical end random).
    """
    tm = bounds.torque_norm_max_nm
    Fh = bounds.force_horizontal_max_n
    Fz = bounds.force_vertical_max_n
    Fc = np.array([0.0, 0.0, -bounds.hover_force_n])
    pts: list[FloatArray] = []
    eye = np.eye(3)
    for k in range(3):
        for s in (1.0, -1.0):
            pts.append(np.concatenate([Fc, s * tm * eye[k]]))
    for v in (Fh * eye[0], -Fh * eye[0], Fh * eye[1], -Fh * eye[1], Fz * eye[2], -Fz * eye[2]):
        pts.append(np.concatenate([Fc + v, np.zeros(3)]))
    for k in range(3):
        for s in (1.0, -1.0):
            for j in range(8):
                phi = 2.0 * math.pi * j / 8
                for sz in (1.0, -1.0):
                    F = Fc + np.array([Fh * math.cos(phi), Fh * math.sin(phi), sz * Fz])
                    pts.append(np.concatenate([F, s * tm * eye[k]]))
    structured = np.array(pts)
    if n_samples <= len(structured):
        return structured[:n_samples]
    m = n_samples - len(structured)
    tau = tm * _unit(rng.standard_normal((m, 3)))
    phis = rng.uniform(0.0, 2.0 * math.pi, m)
    szs = rng.choice([-1.0, 1.0], m)
    F = Fc + np.column_stack([Fh * np.cos(phis), Fh * np.sin(phis), szs * Fz])
    return np.vstack([structured, np.hstack([F, tau])])


def _to_body(bounds: WrenchBounds, u_bound: FloatArray, R0: FloatArray) -> FloatArray:
    u = u_bound.copy()
    if bounds.force_frame == "world":
        u[:, :3] = u_bound[:, :3] @ R0  # rows: R0^T F
    return u


def _extreme_point(
    bounds: WrenchBounds, th: float, lam: float, phi: float, sz: float
) -> FloatArray:
    """Bound-frame extreme point of U: torque direction (polar th, azimuth lam),
    horizontal force direction phi, vertical end sz = +-1."""
    tm = bounds.torque_norm_max_nm
    Fh = bounds.force_horizontal_max_n
    tau = tm * np.array([math.sin(th) * math.cos(lam), math.sin(th) * math.sin(lam), math.cos(th)])
    F = np.array(
        [
            Fh * math.cos(phi),
            Fh * math.sin(phi),
            -bounds.hover_force_n + sz * bounds.force_vertical_max_n,
        ]
    )
    return np.concatenate([F, tau])


def _extreme_params(
    bounds: WrenchBounds, u_bound: FloatArray
) -> tuple[float, float, float, float] | None:
    """(th, lam, phi, sz) of a bound-frame sample, or None if it is not an extreme point."""
    tau, F = u_bound[3:], u_bound[:3]
    tn = np.linalg.norm(tau)
    h = math.hypot(F[0], F[1])
    dz = F[2] + bounds.hover_force_n
    tol = 1e-9 * max(1.0, bounds.hover_force_n)
    if (
        abs(tn - bounds.torque_norm_max_nm) > tol
        or abs(h - bounds.force_horizontal_max_n) > tol
        or abs(abs(dz) - bounds.force_vertical_max_n) > tol
    ):
        return None
    th = math.acos(np.clip(tau[2] / tn, -1.0, 1.0)) if tn > 0 else 0.0
    lam = math.atan2(tau[1], tau[0]) if tn > 0 else 0.0
    phi = math.atan2(F[1], F[0]) if h > 0 else 0.0
    return th, lam, phi, (1.0 if dz >= 0 else -1.0)


def check_wrench_capability(
    model: PlatformModel,
    bounds: WrenchBounds,
    tilt_max_rad: float,
    *,
    n_wrench_samples: int = 200,
    n_attitudes: int = 9,
    seed: int = 0,
    refine_evals: int = 150,
) -> CapabilityReport:
    """Check that the admissible set U of eq. (6) lies inside the wrenches B f (eq. 5)
    the sub-UAVs can produce, over sampled attitudes with tilt <= tilt_max_rad.

    The margin is min over samples of alpha* - 1 (see the module docstring). Each
    sub-UAV force is restricted to the convex inner approximation a_i = -f_i,z >=
    thrust_min, ||(f_ix, f_iy)|| <= tan(c_i) a_i, ||f_i|| <= thrust_max, so the margin
    is conservative. If some sampled attitude cannot even hold hover (alpha = 0
    infeasible), the report has hover_feasible False and margin -1.0.
    ``n_wrench_samples`` is per attitude. After the sampled search, a coordinate
    (pattern) search of at most ``refine_evals`` SOCPs starts from each attitude's worst
    extreme sample and moves it over the tilt (angle in [0, tilt_max], axis azimuth),
    the torque direction and the horizontal force direction, to find a tighter worst
    case between the samples (``refine_evals=0`` turns it off; for body-frame bounds
    only one start, without the attitude moves). n_samples counts every SOCP solved
    for a sample (hover checks excluded).
    """
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    socp = AlphaSocp(model)
    attitudes = [_tilt(t, psi) for t, psi in _attitude_params(float(tilt_max_rad), n_attitudes)]

    def report(
        margin: float, R0: FloatArray, u: FloatArray, hover_ok: bool, n: int
    ) -> CapabilityReport:
        return CapabilityReport(
            margin=float(margin),
            worst_attitude_rotvec_rad=_floats3(log_so3(R0)),
            worst_wrench_body=_floats6(u),
            hover_feasible=hover_ok,
            n_samples=n,
            n_attitudes=len(attitudes),
            tilt_max_rad=float(tilt_max_rad),
            elapsed_s=time.perf_counter() - t0,
        )

    centres = [bounds.hover_wrench_body(R0) for R0 in attitudes]
    for R0, u_h in zip(attitudes, centres, strict=True):
        alpha, _ = socp.solve(u_h, u_h)  # d = 0: feasible iff hover is producible
        if not np.isfinite(alpha):
            return report(-1.0, R0, u_h, False, 0)

    # Attitude parameters (tilt angle, axis azimuth) of the sampled attitudes.
    att_params = _attitude_params(float(tilt_max_rad), n_attitudes)
    worst: tuple[float, FloatArray, FloatArray] = (math.inf, attitudes[0], centres[0])
    # per attitude: (alpha, [t, psi, th, lam, phi, sz]) of its worst extreme
    starts: list[tuple[float, list[float]]] = []
    n_total = 0
    for R0, u_h, (t, psi) in zip(attitudes, centres, att_params, strict=True):
        samples_b = _bound_frame_samples(bounds, n_wrench_samples, rng)
        samples = _to_body(bounds, samples_b, R0)
        start: tuple[float, list[float] | None] = (math.inf, None)
        for ub, u in zip(samples_b, samples, strict=True):
            alpha, _ = socp.solve(u_h, u)
            n_total += 1
            if not np.isfinite(alpha):  # cannot happen once hover is feasible
                return report(-1.0, R0, u_h, False, n_total)
            if alpha < worst[0]:
                worst = (alpha, R0, u)
            if alpha < start[0]:
                ep = _extreme_params(bounds, ub)
                if ep is not None:
                    start = (alpha, [t, psi, *ep])
        if start[1] is not None:
            starts.append((start[0], start[1]))

    attitude_free = bounds.force_frame == "world" and tilt_max_rad > 0
    if not attitude_free:
        starts = starts[:1]  # every attitude sees the same body-frame U
    hover_ok: dict[tuple[float, float], bool] = {}
    for alpha0, p0 in starts if refine_evals > 0 else []:
        res = _pattern_search(
            socp, bounds, float(tilt_max_rad), attitude_free, alpha0, p0, refine_evals, hover_ok
        )
        n_total += res["n"]
        if res["hover_fail"] is not None:
            R0f, uhf = res["hover_fail"]
            return report(-1.0, R0f, uhf, False, n_total)
        if res["alpha"] < worst[0]:
            # below alpha0 >= worst[0]: the search improved, so it set R0 and u
            assert res["R0"] is not None and res["u"] is not None
            worst = (res["alpha"], res["R0"], res["u"])
    return report(worst[0] - 1.0, worst[1], worst[2], True, n_total)


def _floats3(v: FloatArray) -> tuple[float, float, float]:
    """A 3-vector as a tuple of floats."""
    x, y, z = (float(c) for c in v)
    return x, y, z


def _floats6(v: FloatArray) -> tuple[float, float, float, float, float, float]:
    """A 6-vector (a wrench) as a tuple of floats."""
    a, b, c, d, e, f = (float(x) for x in v)
    return a, b, c, d, e, f


class _SearchResult(TypedDict):
    """What :func:`_pattern_search` found (R0 and u: None until alpha improved)."""

    n: int  # SOCPs solved for trial samples
    hover_fail: tuple[FloatArray, FloatArray] | None  # (R0, u_h) of a hover-infeasible trial
    alpha: float
    R0: FloatArray | None
    u: FloatArray | None


def _pattern_search(
    socp: AlphaSocp,
    bounds: WrenchBounds,
    tilt_max: float,
    attitude_free: bool,
    alpha0: float,
    p0: Sequence[float],
    max_evals: int,
    hover_ok: dict[tuple[float, float], bool],
) -> _SearchResult:
    """Coordinate search lowering alpha* over p = (t, psi, th, lam, phi, sz).

    t (tilt angle) stays in [0, tilt_max]; sz (vertical end) is kept. A trial attitude
    whose hover is infeasible ends the search with ``hover_fail`` set.
    """
    out: _SearchResult = {"n": 0, "hover_fail": None, "alpha": alpha0, "R0": None, "u": None}

    def evaluate(p: Sequence[float]) -> tuple[float, FloatArray, FloatArray]:
        t, psi, th, lam, phi, sz = p
        R0 = _tilt(t, psi)
        u_h = bounds.hover_wrench_body(R0)
        key = (t, psi)
        if key not in hover_ok:
            hover_ok[key] = bool(np.isfinite(socp.solve(u_h, u_h)[0]))
        if not hover_ok[key]:
            out["hover_fail"] = (R0, u_h)
            return -math.inf, R0, u_h
        u = _to_body(bounds, _extreme_point(bounds, th, lam, phi, sz)[None, :], R0)[0]
        out["n"] += 1
        return socp.solve(u_h, u)[0], R0, u

    coords = [0, 1, 2, 3, 4] if attitude_free else [2, 3, 4]
    step = {0: 0.25 * tilt_max, 1: math.pi / 12, 2: math.pi / 12, 3: math.pi / 12, 4: math.pi / 12}
    p = list(p0)
    while out["n"] < max_evals and max(step[k] for k in coords) > 1e-4:
        improved = False
        for k in coords:
            for sgn in (1.0, -1.0):
                q = list(p)
                q[k] += sgn * step[k]
                if k == 0:
                    q[0] = float(np.clip(q[0], 0.0, tilt_max))
                    if q[0] == p[0]:
                        continue
                a, R0, u = evaluate(q)
                if out["hover_fail"] is not None:
                    return out
                if a < out["alpha"]:
                    out.update({"alpha": a, "R0": R0, "u": u})
                    p, improved = q, True
                    break
            if out["n"] >= max_evals:
                break
        if not improved:
            for k in coords:
                step[k] *= 0.5
    return out
