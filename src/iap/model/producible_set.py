"""An inner polytope of the wrench set the sub-UAVs can produce, for planners.

The producible set (body frame {F1}, eq. 5) is

    W = {B f : f_i in each sub-UAV's inner set}     (iap.model.force_cones)

a convex body in R^6 that is not a product of a force set and a torque set. A planner
that keeps its channels apart (gmpc plans torque and force separately) needs a
product inside it. This module computes

    W_in = T x F_in  subset of W,

where T is a given torque polytope (the plan's: the inscribed polytope of U's torque
ball) and F_in a force polytope in the body frame with a chosen number of facets.
"Torque first": T is kept whole and the force set is what remains producible for
every torque of T.

Construction (every step conservative, so W_in is certified, not sampled):
1. The force slice W_F(t) = {F : (F, t) in W} is convex, and (F, t_v) in W for every
   vertex t_v of T implies (F, t) in W for all t in T (W is convex). So the largest
   force set compatible with T is  F* = intersection over the vertices t_v of W_F(t_v).
2. Outer polytope: for K facet normals n_j, h_j = min_v max{n_j . F : F in W_F(t_v)}
   (one SOCP per normal and vertex); O = {n_j . F <= h_j} intersected with a box that
   bounds U's forces in the body frame (so far-away corners of W do not matter) holds F*.
3. Inner polytope: the facets are pulled in towards c, the hover force at R0 = I,
   until every vertex lies in every W_F(t_v) (one SOCP per vertex of the current
   polytope and vertex of T, solved along the ray from (c, t_v)); each facet moves
   by the worst ratio alpha* of its vertices, for at most MAX_SHRINK_ROUNDS rounds,
   then a uniform shrink certified by the last round. Every vertex of F_in is
   checked and each slice is convex, so F_in lies in F*.

Approximation error: F_in subset F* subset O, with the same normals; ``shrink`` is
the smallest ratio of a cone facet's inner offset (from c) to its outer one, so
1 - shrink bounds how far any cone facet was pulled in. Part of it is the truth
(F* is an intersection of shifted cones, smaller than O), part the product's price.
The facet count trades that error against the planner's constraint count. The whole
computation takes about 13 000 small SOCPs (1.4-2.6 s for the paper's platforms) and
is cached per platform and bound, within a process and on disk (iap.disk_cache).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

import clarabel
import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
from scipy.spatial import HalfspaceIntersection

from iap.disk_cache import memo
from iap.errors import IapError
from iap.model.capability import AlphaSocp
from iap.model.force_cones import model_force_cones
from iap.model.platform import PlatformModel
from iap.model.types import FloatArray
from iap.so3 import hat

MAX_SHRINK_ROUNDS = 8
SHRINK_TOL = 1e-6  # solver tolerance: stay strictly inside
_SOLVED = (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)


def fibonacci_sphere(n: int) -> FloatArray:
    """n nearly uniform unit vectors (n, 3)."""
    i = np.arange(n) + 0.5
    polar = np.arccos(1 - 2 * i / n)
    azim = np.pi * (1 + 5**0.5) * i
    return np.stack(
        [np.cos(azim) * np.sin(polar), np.sin(azim) * np.sin(polar), np.cos(polar)], axis=1
    )


def force_facet_normals(cone_rad: float, n_facets: int) -> FloatArray:
    """Outward facet normals for a force polytope around -e3 (body), about n_facets + 2.

    The slices of W are cones of half-angle ~cone_rad about -e3 capped by the thrust
    limits, so half the facets form a ring tangent to that cone (normal elevation
    cone_rad above the horizontal plane), a quarter each two rings on the cap (0.5 and
    0.8 rad from -e3), plus +-e3 (the minimum-thrust floor and the cap's end).
    """
    k1, k2 = max(6, n_facets // 2), max(3, n_facets // 4)
    rings = []
    for j in range(k1):
        phi = 2 * math.pi * (j + 0.5) / k1
        rings.append(
            [
                math.cos(cone_rad) * math.cos(phi),
                math.cos(cone_rad) * math.sin(phi),
                math.sin(cone_rad),
            ]
        )
    for beta, shift in ((0.5, 0.0), (0.8, 0.5)):
        for j in range(k2):
            phi = 2 * math.pi * (j + shift) / k2
            rings.append(
                [math.sin(beta) * math.cos(phi), math.sin(beta) * math.sin(phi), -math.cos(beta)]
            )
    rings += [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]
    return np.array(rings)


def polytope_vertices(
    normals: FloatArray, bounds: FloatArray, interior: npt.ArrayLike
) -> FloatArray:
    """Vertices of {x : normals x <= bounds} (3-D), given a strictly interior point."""
    hs = HalfspaceIntersection(np.hstack([normals, -bounds[:, None]]), np.asarray(interior))
    v: FloatArray = hs.intersections
    return v[np.isfinite(v).all(axis=1)]


@dataclass(frozen=True)
class ProducibleSet:
    """W_in = T x F_in (body frame): torque polytope and force polytope, A x <= b."""

    torque_normals: FloatArray  # (K_T, 3)
    torque_bounds: FloatArray  # (K_T,) N m
    force_normals: FloatArray  # (K_F, 3) unit normals, body frame
    force_bounds: FloatArray  # (K_F,) N
    force_center_n: FloatArray  # (3,) c: hover force at R0 = I, body
    shrink: float  # smallest inner/outer offset ratio of the cone facets (error 1 - s)
    n_socps: int
    elapsed_s: float

    def force_excess(self, F_body: npt.ArrayLike) -> float:
        """Largest excess of a body-frame force over F_in's facets (N, <= 0 inside)."""
        return float(np.max(self.force_normals @ np.asarray(F_body) - self.force_bounds))

    def torque_excess(self, tau_body: npt.ArrayLike) -> float:
        return float(np.max(self.torque_normals @ np.asarray(tau_body) - self.torque_bounds))

    def contains(self, u_body: npt.ArrayLike, tol: float = 1e-9) -> bool:
        u = np.asarray(u_body, dtype=float)
        return self.force_excess(u[:3]) <= tol and self.torque_excess(u[3:]) <= tol

    def describe(self) -> str:
        """Deterministic (no timing: campaign replays compare it)."""
        return (
            f"producible set W_in = T x F_in (body frame): torque polytope with "
            f"{len(self.torque_bounds)} facets (U's, kept whole: torque first), force "
            f"polytope with {len(self.force_bounds)} facets, its cone facets pulled in by "
            f"at most {100 * (1 - self.shrink):.1f} % from the outer bound; "
            f"{self.n_socps} SOCPs"
        )


class _SupportSocp:
    """max n . sum_i f_i  s.t.  sum_i hat(l_i) f_i = t,  f_i in the inner sets."""

    def __init__(self, model: PlatformModel):
        n, nv = model.n, 3 * model.n
        eq = np.hstack([hat(l) for l in model.arm_m])
        inner = model_force_cones(model, nv)
        self._A = sp.csc_matrix(np.vstack([eq, inner.A]))
        self._b = np.concatenate([np.zeros(3), inner.b])
        self._cones = [clarabel.ZeroConeT(3), clarabel.NonnegativeConeT(inner.n_nonneg)]
        self._cones += inner.cones
        self._P = sp.csc_matrix((nv, nv))
        self._settings = clarabel.DefaultSettings()
        self._settings.verbose = False
        self.n = n

    def solve(self, normal: FloatArray, torque: FloatArray) -> float:
        """Support value of the force slice at ``torque`` along ``normal`` (-inf if empty)."""
        q = -np.tile(np.asarray(normal, dtype=float), self.n)
        b = self._b.copy()
        b[:3] = torque
        sol = clarabel.DefaultSolver(self._P, q, self._A, b, self._cones, self._settings).solve()
        if sol.status in _SOLVED:
            return float(-sol.obj_val)
        if sol.status in (
            clarabel.SolverStatus.PrimalInfeasible,
            clarabel.SolverStatus.AlmostPrimalInfeasible,
        ):
            return -math.inf
        raise IapError(f"producible-set SOCP: Clarabel ended with status {sol.status}")


def force_box_bound_n(hover_force_n: float, force_h_n: float, force_z_n: float) -> float:
    """Half-width of a body-frame box holding every force of U at any attitude."""
    return math.hypot(force_h_n, hover_force_n + force_z_n) * 1.05


def compute_producible_set(
    model: PlatformModel,
    torque_normals: FloatArray,
    torque_bounds: FloatArray,
    box_half_width_n: float,
    n_force_facets: int = 32,
) -> ProducibleSet:
    """W_in for the torque polytope {torque_normals tau <= torque_bounds} (see module doc).

    Raises IapError when hover (the force c with any torque vertex) is not producible,
    i.e. the torque polytope is too large for these sub-UAVs.
    """
    return _compute_cached(
        _ModelKey(model),
        _ArrayKey(torque_normals),
        _ArrayKey(torque_bounds),
        float(box_half_width_n),
        int(n_force_facets),
    )


class _ArrayKey:
    """Hashable wrapper of an array (by value) for the cache."""

    def __init__(self, a: npt.ArrayLike) -> None:
        self.a = np.asarray(a, dtype=float)
        self._h = hash((self.a.shape, self.a.tobytes()))

    def __hash__(self) -> int:
        return self._h

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, _ArrayKey):
            return NotImplemented
        return self.a.shape == other.a.shape and np.array_equal(self.a, other.a)


class _ModelKey(_ArrayKey):
    """A platform model keyed by what W depends on: arms, thrust ranges, cones, weight."""

    def __init__(self, model: PlatformModel) -> None:
        self.model = model
        super().__init__(
            np.concatenate(
                [
                    model.arm_m.ravel(),
                    model.thrust_min_n,
                    model.thrust_max_n,
                    model.joint_cone_rad,
                    [model.hover_thrust_total_n],
                ]
            )
        )


@functools.lru_cache(maxsize=16)
def _compute_cached(
    mkey: _ModelKey, tn_key: _ArrayKey, tb_key: _ArrayKey, box: float, n_facets: int
) -> ProducibleSet:
    """Per process (lru) and on disk (:func:`iap.disk_cache.memo`), on what W_in
    depends on: the model's arms, thrust ranges, cones and weight, the torque polytope,
    the box, the facet count, and the SOCP solver's version."""
    key = "|".join(
        [
            *(f"{k.a.shape}:{k.a.tobytes().hex()}" for k in (mkey, tn_key, tb_key)),
            repr(box),
            str(n_facets),
            clarabel.__version__,
        ]
    )
    return memo(
        "producible-set",
        key,
        ProducibleSet,
        lambda: _compute(mkey.model, tn_key.a, tb_key.a, box, n_facets),
    )


def _compute(
    model: PlatformModel, tn: FloatArray, tb: FloatArray, box: float, n_facets: int
) -> ProducibleSet:
    t0 = time.perf_counter()
    torque_vertices = polytope_vertices(tn, tb, np.zeros(3))
    c = np.array([0.0, 0.0, -model.hover_thrust_total_n])
    alpha = AlphaSocp(model, alpha_max=1.0)
    n_socps = 0
    for t in torque_vertices:
        u_h = np.concatenate([c, t])
        n_socps += 1
        if not np.isfinite(alpha.solve(u_h, u_h)[0]):
            raise IapError(
                f"the sub-UAVs cannot hold hover while producing the torque "
                f"{np.round(t, 3).tolist()} N m of the plan's torque polytope"
            )
    # 2. outer polytope O
    normals = force_facet_normals(float(np.mean(model.joint_cone_rad)), n_facets)
    support = _SupportSocp(model)
    h = np.full(len(normals), math.inf)
    for j, nj in enumerate(normals):
        for t in torque_vertices:
            h[j] = min(h[j], support.solve(nj, t))
            n_socps += 1
    n_cone = len(normals) // 2  # the cone ring comes first (force_facet_normals)
    box_n = np.vstack([np.eye(3), -np.eye(3)])
    all_n = np.vstack([normals, box_n])
    all_b = np.concatenate([h, np.full(6, box)])
    keep = np.isfinite(all_b)
    all_n, all_b = all_n[keep], all_b[keep]
    if np.any(all_n @ c >= all_b):
        raise IapError("the hover force is not inside the producible force set")
    # 3. pull facets in until every vertex lies in every slice
    offsets = all_b - all_n @ c  # facet distances from c (> 0)
    radial = np.inf
    for _ in range(MAX_SHRINK_ROUNDS):
        vertices = polytope_vertices(all_n, all_n @ c + offsets, c)
        worst = np.ones(len(offsets))
        radial = 1.0
        for v in vertices:
            a = 1.0
            for t in torque_vertices:
                a = min(a, alpha.solve(np.concatenate([c, t]), np.concatenate([v, t]))[0])
                n_socps += 1
            radial = min(radial, a)
            active = np.abs(all_n @ v - (all_n @ c + offsets)) <= 1e-7 * (1 + np.abs(offsets))
            worst[active] = np.minimum(worst[active], a)
        if radial >= 1.0 - SHRINK_TOL:
            break
        offsets = offsets * np.where(worst < 1.0 - SHRINK_TOL, worst * (1 - SHRINK_TOL), 1.0)
    else:  # not converged: fall back to the uniform shrink, certified by the last pass
        offsets = offsets * max(0.0, radial * (1 - SHRINK_TOL))
    s = float(np.min(offsets[:n_cone] / (all_b[:n_cone] - all_n[:n_cone] @ c)))
    bounds = all_n @ c + offsets
    return ProducibleSet(
        torque_normals=tn,
        torque_bounds=tb,
        force_normals=all_n,
        force_bounds=bounds,
        force_center_n=c,
        shrink=float(s),
        n_socps=n_socps,
        elapsed_s=time.perf_counter() - t0,
    )
