"""What gmpc plans with after a sub-UAV failed: the plan set rebuilt for the active ones.

The compiled acados solvers have fixed dimensions (horizon, states, constraint rows),
and every number in them is a run-time parameter or constraint datum. So a rebuild is
a re-parametrisation of the same solvers, not new C code:

1. the platform as the planners see it (:func:`iap.model.active_set.reduced_model`:
   the failed sub-UAV's mass stays, it pushes nothing or its stuck thrust);
2. the torque bound: the largest share s of U's torque ball whose inscribed polytope
   the rest can produce at hover (one SOCP per vertex, :class:`AlphaSocp`), times
   TORQUE_SHARE so that force authority is left at those torques, at most U's
   (torque first cannot keep U's torque whole any more);
3. W_in = T x F_in for the rest (:func:`iap.model.producible_set.compute_producible_set`
   with that torque polytope), its force facets padded to the compiled row count;
4. the terminal sets re-certified for the new plan
   (:func:`iap.control.gmpc.plan.terminal_sets` with the reduced model: eps_r with the
   smaller torque polytope, eps_t with the force share producible by the rest).

U's force bounds (F_h, F_z) are kept: the force rows F_in, enforced at every stage at
the planned attitude, already cut the plan down to what the rest can produce.

It costs a few seconds (about 13 000 small SOCPs for W_in, as many again for the
terminal share, the rotational certificate's samples): a flight computer would
precompute the single-failure configurations (:func:`precompute`), cached per
excluded set. A stuck motor's thrust is only known when it sticks, so those cannot be
precomputed exactly.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Mapping, Set
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from iap.control.gmpc.plan import PlanLimits, terminal_sets
from iap.control.gmpc.polytope import ball_polytope
from iap.control.gmpc.problem import N_TORQUE_FACETS
from iap.control.gmpc.settings import gmpc_settings
from iap.control.gmpc.terminal import TerminalSet
from iap.errors import IapError
from iap.model.active_set import reduced_model
from iap.model.capability import AlphaSocp
from iap.model.producible_set import (
    ProducibleSet,
    compute_producible_set,
    force_box_bound_n,
    polytope_vertices,
)
from iap.reference import ReferenceSource

if TYPE_CHECKING:
    from iap.model.platform import PlatformModel
    from iap.scenario.schema import Scenario

#: A configuration's cache key: (excluded indices, stuck thrusts (index, N), cone margin)
CacheKey = tuple[tuple[int, ...], tuple[tuple[int, float], ...], float]

#: Share of the largest producible torque ball the plan takes after a failure: the
#: rest keeps force authority at those torques (at 1 the force set shrinks to hover).
TORQUE_SHARE = 0.5


@dataclass(frozen=True)
class Reconfigured:
    """The plan and terminal sets for one set of excluded sub-UAVs."""

    excluded: tuple[int, ...]  # indices from 0
    fixed_thrust_n: tuple[tuple[int, float], ...]  # stuck sub-UAVs: (index, N)
    cone_margin_rad: float  # the rest are planned this far inside their cones
    plan: PlanLimits
    terminal_r: TerminalSet
    terminal_t: TerminalSet
    torque_max_share: float  # largest producible share of U's torque ball at hover (<= 2)
    elapsed_s: float

    def describe(self) -> dict[str, Any]:
        return {
            "excluded_sub_uavs": [i + 1 for i in self.excluded],
            "stuck_thrust_n": {str(i + 1): T for i, T in self.fixed_thrust_n},
            "cone_margin_deg": math.degrees(self.cone_margin_rad),
            "torque_max_share": self.torque_max_share,
            "torque_nm": self.plan.torque_nm,
            "producible": None if self.plan.producible is None else self.plan.producible.describe(),
            "terminal_sets": [self.terminal_r.describe(), self.terminal_t.describe()],
            "certified": self.terminal_r.certified and self.terminal_t.certified,
        }


def cache_key(
    excluded: Iterable[int],
    fixed_thrust_n: Mapping[int, float] | None,
    cone_margin_rad: float = 0.0,
) -> CacheKey:
    fixed = tuple(sorted((int(i), round(float(T), 3)) for i, T in (fixed_thrust_n or {}).items()))
    return tuple(sorted(int(i) for i in excluded)), fixed, round(float(cone_margin_rad), 9)


def reconfigured_plan(
    scenario: Scenario,
    target: ReferenceSource,
    model: PlatformModel,
    plan: PlanLimits,
    n_force_rows: int,
    excluded: Iterable[int],
    fixed_thrust_n: Mapping[int, float] | None = None,
    cone_margin_rad: float = 0.0,
) -> Reconfigured:
    """The plan for the sub-UAVs not in ``excluded`` (see the module doc), kept
    ``cone_margin_rad`` inside their joint cones. ``n_force_rows``: the compiled
    solver's producible rows (0: no W_in); ``target``: the scenario's reference source
    (the terminal sets are made for it)."""
    t0 = time.perf_counter()
    excluded_t, fixed_t, _ = cache_key(excluded, fixed_thrust_n)
    rest = reduced_model(model, excluded_t, dict(fixed_t), cone_margin_rad)
    cfg = gmpc_settings(scenario)
    mg = model.hover_thrust_total_n
    tau = plan.torque_nm  # the full platform's: U's tau_m / thrust_gain_max
    tn, tb = ball_polytope(N_TORQUE_FACETS, tau)
    hover = np.array([0.0, 0.0, -mg, 0.0, 0.0, 0.0])
    alpha = AlphaSocp(rest, alpha_max=1.0 / TORQUE_SHARE)
    share = min(
        alpha.solve(hover, np.concatenate([hover[:3], v]))[0]
        for v in polytope_vertices(tn, tb, np.zeros(3))
    )
    if not math.isfinite(share) or share <= 0.0:
        raise IapError("the active sub-UAVs cannot hold hover: no plan set")
    torque_nm = min(1.0, TORQUE_SHARE * share) * tau
    producible = None
    if n_force_rows:
        tn, tb = ball_polytope(N_TORQUE_FACETS, torque_nm)
        box = force_box_bound_n(mg, plan.force_h_n, plan.force_z_n)
        W = compute_producible_set(rest, tn, tb, box, cfg.producible_force_facets)
        producible = _padded(W, n_force_rows)
    new_plan = dataclasses.replace(plan, torque_nm=torque_nm, producible=producible)
    rot, trans = terminal_sets(scenario, rest, new_plan, target)
    return Reconfigured(
        excluded_t,
        fixed_t,
        cone_margin_rad,
        new_plan,
        rot,
        trans,
        float(share),
        time.perf_counter() - t0,
    )


def _padded(W: ProducibleSet, rows: int) -> ProducibleSet:
    """W with its force facets repeated (redundant rows) up to the compiled row count."""
    k = len(W.force_bounds)
    if k > rows:
        raise IapError(f"the rebuilt producible set has {k} force facets, the solver {rows}")
    idx = np.concatenate([np.arange(k), np.full(rows - k, k - 1, dtype=int)])
    return dataclasses.replace(
        W, force_normals=W.force_normals[idx], force_bounds=W.force_bounds[idx]
    )


def precompute(
    scenario: Scenario,
    target: ReferenceSource,
    model: PlatformModel,
    plan: PlanLimits,
    n_force_rows: int,
    can_exclude: Callable[[int], bool],
    cone_margin_rad: float = 0.0,
    skip: Set[CacheKey] = frozenset(),
) -> dict[CacheKey, Reconfigured]:
    """The single-failure configurations (lost motors) for every sub-UAV whose loss
    keeps rank 6 (``can_exclude(i)``) and a plan set: {cache_key: Reconfigured}.
    ``skip``: cache keys already computed."""
    out: dict[CacheKey, Reconfigured] = {}
    for i in range(model.n):
        if not can_exclude(i) or cache_key([i], None, cone_margin_rad) in skip:
            continue
        try:
            rc = reconfigured_plan(
                scenario, target, model, plan, n_force_rows, [i], None, cone_margin_rad
            )
        except IapError:
            continue
        out[cache_key(rc.excluded, dict(rc.fixed_thrust_n), cone_margin_rad)] = rc
    return out
