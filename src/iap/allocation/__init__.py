"""Control allocation: the wrench u0 to each sub-UAV's thrust and attitude.

Allocators by name (the scenario's ``[allocation] kind``): ``constrained`` (default:
inside every joint cone and thrust range) and ``min_norm`` (the paper's eq. 7).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from iap.allocation.base import Allocation, Allocator
from iap.allocation.constrained import ConstrainedAllocator
from iap.allocation.min_norm import MinNormAllocator

if TYPE_CHECKING:
    from iap.model.platform import PlatformModel
    from iap.scenario.schema import AllocationConfig

ALLOCATORS: dict[str, type[Allocator]] = {
    ConstrainedAllocator.kind: ConstrainedAllocator,
    MinNormAllocator.kind: MinNormAllocator,
}


def make_allocator(config: AllocationConfig, model: PlatformModel) -> Allocator:
    """The allocator the scenario's ``[allocation]`` table names, for ``model``."""
    if config.kind == ConstrainedAllocator.kind:
        return ConstrainedAllocator(model, torque_weight=config.torque_weight)
    return ALLOCATORS[config.kind](model)


__all__ = ["ALLOCATORS", "Allocation", "Allocator", "make_allocator"]
