"""Allocation without failed sub-UAVs: eq. (7) with their columns of B removed.

With sub-UAV j excluded, f = B_r^T (B_r B_r^T)^-1 u0 over the remaining sub-UAVs (B_r is
B without the three columns of j) and f_j = 0, so the excluded sub-UAV is commanded
zero thrust. Possible only while B_r keeps rank 6, i.e. at least three remaining joints
are not collinear (PAPER-NOTES); with 3 sub-UAVs no exclusion is possible.
"""

from __future__ import annotations

import numpy as np

from iap.allocation.min_norm import MinNormAllocator


class ExcludingAllocator(MinNormAllocator):
    """The minimum-norm allocation (eq. 7) over the sub-UAVs not excluded."""

    def __init__(self, model):
        super().__init__(model)
        self.excluded: list[int] = []  # sub-UAV indices from 0
        self._keep_cols: np.ndarray | None = None
        self._pinv_r: np.ndarray | None = None

    def _reduced(self, excluded):
        keep = [i for i in range(self.model.n) if i not in excluded]
        cols = np.array([3 * i + k for i in keep for k in range(3)], dtype=int)
        B_r = self.model.allocation_matrix[:, cols]
        return cols, B_r

    def can_exclude(self, index: int) -> bool:
        _, B_r = self._reduced([*self.excluded, index])
        return B_r.shape[1] >= 6 and np.linalg.matrix_rank(B_r) == 6

    def exclude(self, index: int) -> bool:
        """Leave sub-UAV ``index`` out of the allocation; False if B would lose rank 6."""
        if index in self.excluded:
            return True
        if not self.can_exclude(index):
            return False
        self.excluded.append(index)
        cols, B_r = self._reduced(self.excluded)
        self._keep_cols = cols
        self._pinv_r = B_r.T @ np.linalg.inv(B_r @ B_r.T)
        return True

    def forces(self, u0_body: np.ndarray) -> np.ndarray:
        if not self.excluded:
            return super().forces(u0_body)
        f = np.zeros(3 * self.model.n)
        f[self._keep_cols] = self._pinv_r @ u0_body
        return f.reshape(self.model.n, 3)
