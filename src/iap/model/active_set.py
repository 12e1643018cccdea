"""The platform as the planners see it when some sub-UAVs no longer fly.

A failed sub-UAV stays on the platform: its mass, inertia and joint are unchanged (the
model's m_t, M_t, w_c and B stay as they are). What changes is what it can push: a
lost motor nothing (its thrust range becomes [0, 0]), a stuck one exactly its stuck
thrust along the MP's -z body axis (range [T, T], cone 0: excluded sub-UAVs are
commanded level with the MP, iap.allocation.base). Every SOCP built from the model's
force sets (iap.model.force_cones: capability, producible set, hover check) then
works over the active sub-UAVs only.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING

import numpy as np

from iap.model.platform import PlatformModel

if TYPE_CHECKING:
    from iap.scenario.schema import Scenario


def reduced_model(
    model: PlatformModel,
    excluded: Iterable[int],
    fixed_thrust_n: Mapping[int, float] | None = None,
    cone_margin_rad: float = 0.0,
) -> PlatformModel:
    """``model`` with the sub-UAVs in ``excluded`` (indices from 0) pushing nothing, or
    their fixed thrust from ``fixed_thrust_n`` (index -> N) along -z of the MP; the
    others' joint cones narrowed by ``cone_margin_rad`` (kept at least 1 deg)."""
    out = np.zeros(model.n, dtype=bool)
    out[list(excluded)] = True
    fixed = np.zeros(model.n)
    for i, T in (fixed_thrust_n or {}).items():
        fixed[i] = T
    return dataclasses.replace(
        model,
        thrust_min_n=np.where(out, fixed, model.thrust_min_n),
        thrust_max_n=np.where(out, fixed, model.thrust_max_n),
        joint_cone_rad=np.where(
            out, 0.0, np.maximum(model.joint_cone_rad - cone_margin_rad, np.radians(1.0))
        ),
    )


def planning_model(scenario: Scenario, model: PlatformModel | None = None) -> PlatformModel:
    """The platform as the controller side plans it: ``model`` (default: the
    scenario's) with every joint cone narrowed by ``allocation.cone_margin_deg``.

    The allocation and the producible set use these cones; the plant keeps the
    physical ones. The margin is what a sub-UAV's thrust axis overshoots its commanded
    direction while it trails the turning MP (up to 2.9 deg in the initial-condition
    campaign, docs/gmpc.md "Joint-cone margin")."""
    base = PlatformModel.from_scenario(scenario) if model is None else model
    return reduced_model(base, [], None, np.radians(scenario.allocation.cone_margin_deg))
