"""Minimum-norm control allocation (eq. 7).

f = B^T (B B^T)^-1 u0 is the minimum-norm force set with B f = u0 over the kept
sub-UAVs. It ignores the joint cones and the thrust ranges (PAPER-NOTES); the loop
counts how often its solution leaves them. Kept as an option: the paper's allocation,
and the fast path of :class:`iap.allocation.constrained.ConstrainedAllocator`.
"""

from __future__ import annotations

import numpy as np

from iap.allocation.base import Allocator
from iap.model.types import FloatArray


class MinNormAllocator(Allocator):
    kind = "min_norm"

    def _rebuild(self) -> None:
        B_r = self.model.allocation_matrix[:, self._kept_columns(self.excluded)]
        self._pinv: FloatArray = B_r.T @ np.linalg.inv(B_r @ B_r.T)

    def _forces_kept(self, u0_body: FloatArray) -> FloatArray:
        return self._pinv @ u0_body
