"""Control allocation: the wrench u0 to each sub-UAV's thrust and attitude.

Allocators by name (the scenario's ``[allocation] kind``): ``constrained`` (default:
inside every joint cone and thrust range) and ``min_norm`` (the paper's eq. 7).
"""

from __future__ import annotations

from iap.allocation.base import Allocation, Allocator
from iap.allocation.constrained import ConstrainedAllocator
from iap.allocation.min_norm import MinNormAllocator

ALLOCATORS: dict[str, type[Allocator]] = {
    ConstrainedAllocator.kind: ConstrainedAllocator,
    MinNormAllocator.kind: MinNormAllocator,
}


def make_allocator(config, model, rotation_lead_s: float = 0.0) -> Allocator:
    """The allocator the scenario's ``[allocation]`` table names, for ``model``;
    ``rotation_lead_s``: see :attr:`Allocator.rotation_lead_s` (the caller knows the
    sub-UAVs' identified lag; 0 when ``config.rotation_lead`` is off)."""
    if config.kind == ConstrainedAllocator.kind:
        a: Allocator = ConstrainedAllocator(model, torque_weight=config.torque_weight)
    else:
        a = ALLOCATORS[config.kind](model)
    a.rotation_lead_s = rotation_lead_s if config.rotation_lead else 0.0
    return a


__all__ = ["ALLOCATORS", "Allocation", "Allocator", "make_allocator"]
