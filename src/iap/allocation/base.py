"""What every control allocation shares: u0 -> f_i -> (R_i, T_i), and exclusion.

An allocator chooses the body-frame forces f_i of the sub-UAVs on the MP with
B f = u0 (eq. 5; f_i = -gamma_i, the paper's Lambda = -f). Each f_i then becomes a
thrust T_i = |f_i| along the sub-UAV's -z axis, so its body z axis in the MP frame is
d_i = -f_i / |f_i|, and the commanded attitude is the rotation of least angle from
the MP's attitude that takes e3 to d_i (zero twist: the yaw that keeps the sub-UAV's
rotation relative to the MP minimal), R_i = R0 exp(theta_i a_i^).

A failed sub-UAV can be excluded (f_j = 0, commanded zero thrust) while the remaining
joints keep rank(B) = 6, i.e. at least three of them are not collinear (PAPER-NOTES);
one that comes back is re-admitted with ``include`` (the bus's re-admission rule is in
docs/swarmlink.md, "Failure detection and reaction").

To add an allocator: subclass :class:`Allocator`, implement ``_forces_kept`` (the
forces of the sub-UAVs still in use) and ``_rebuild`` (after an exclusion), and
register it in :data:`iap.allocation.ALLOCATORS`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from iap.model.platform import PlatformModel
from iap.model.types import BoolArray, FloatArray, IntArray
from iap.so3 import E3, rotations_minimal_from_e3

# Below this thrust (N) the direction of f_i is meaningless: keep the sub-UAV level.
_MIN_DIRECTION_THRUST_N = 1e-6


@dataclass(frozen=True)
class Allocation:
    force_body_n: FloatArray  # (n, 3) f_i
    thrust_n: FloatArray  # (n,) T_i commanded
    attitude_cmd: FloatArray  # (n, 3, 3) R_i commanded, world from sub-UAV body
    joint_angle_rad: FloatArray  # (n,) angle of d_i from the MP's z axis
    outside_cone: BoolArray  # (n,) bool
    outside_thrust_range: BoolArray  # (n,) bool
    # u0 - B f (body: N, N m): what the allocation could not produce (0 when exact)
    residual_body: FloatArray = field(default_factory=lambda: np.zeros(6))


class Allocator(ABC):
    kind: ClassVar[str] = ""

    def __init__(self, model: PlatformModel) -> None:
        self.model = model
        self.model_full = model  # self.model with the cones narrowed: set_cone_margin
        self.excluded: list[int] = []  # sub-UAV indices from 0
        self.fixed_force_body_n: dict[int, FloatArray] = {}  # excluded, still pushing
        self.kept: IntArray = np.arange(model.n)
        self._rebuild()
        rotations_minimal_from_e3(E3[None])  # compiled (or loaded) now, not in a step

    # ---- exclusion --------------------------------------------------------------------
    def _kept_columns(self, excluded: Collection[int]) -> IntArray:
        keep = [i for i in range(self.model.n) if i not in excluded]
        return np.array([3 * i + k for i in keep for k in range(3)], dtype=int)

    def can_exclude(self, index: int) -> bool:
        B_r = self.model.allocation_matrix[:, self._kept_columns([*self.excluded, index])]
        return B_r.shape[1] >= 6 and bool(np.linalg.matrix_rank(B_r) == 6)

    def exclude(self, index: int, fixed_force_body_n: npt.ArrayLike | None = None) -> bool:
        """Leave sub-UAV ``index`` out of the allocation; False if B would lose rank 6.

        ``fixed_force_body_n``: the force it still pushes with (3,), body frame (a motor
        stuck at a thrust: iap.faults); the others then produce u0 less its wrench.
        Default: none (f = 0)."""
        if index in self.excluded:
            return True
        if not self.can_exclude(index):
            return False
        if fixed_force_body_n is not None:
            self.fixed_force_body_n[index] = np.asarray(fixed_force_body_n, dtype=float)
        self.excluded.append(index)
        self.kept = np.array([i for i in range(self.model.n) if i not in self.excluded])
        self._rebuild()
        return True

    def include(self, index: int) -> bool:
        """Re-admit an excluded sub-UAV ``index`` (always possible: rank only grows).
        False if it was not excluded."""
        if index not in self.excluded:
            return False
        self.excluded.remove(index)
        self.fixed_force_body_n.pop(index, None)
        self.kept = np.array([i for i in range(self.model.n) if i not in self.excluded])
        self._rebuild()
        return True

    def set_cone_margin(self, margin_rad: float) -> None:
        """Keep every sub-UAV ``margin_rad`` inside its joint cone from now on (after a
        reconfiguration the rest work at their cones; iap.faults). 0: the full cones.
        The outside-cone flags stay against the full cones."""
        from iap.model.active_set import reduced_model

        self.model = reduced_model(self.model_full, [], None, margin_rad)
        self._rebuild()

    # ---- the allocation ---------------------------------------------------------------
    @abstractmethod
    def _rebuild(self) -> None:
        """Prepare for the sub-UAVs in ``self.kept`` (called at start and on exclusion)."""

    @abstractmethod
    def _forces_kept(self, u0_body: FloatArray) -> FloatArray:
        """(3 len(kept),) forces of the kept sub-UAVs for u0."""

    def forces(self, u0_body: npt.ArrayLike) -> FloatArray:
        """(n, 3) f, excluded sub-UAVs at zero (or at their fixed force)."""
        f = np.zeros((self.model.n, 3))
        u = np.asarray(u0_body, dtype=float)
        for i, f_i in self.fixed_force_body_n.items():  # what a stuck sub-UAV still pushes
            f[i] = f_i
            u = u - self.model.allocation_matrix[:, 3 * i : 3 * i + 3] @ f_i
        f[self.kept] = self._forces_kept(u).reshape(-1, 3)
        return f

    def allocate(self, u0_body: npt.ArrayLike, R0: FloatArray) -> Allocation:
        m = self.model_full
        f = self.forces(u0_body)
        T = np.linalg.norm(f, axis=1)
        pointed = T >= _MIN_DIRECTION_THRUST_N  # the others are kept level with the MP
        d = -f / np.where(pointed, T, 1.0)[:, None]
        angle = np.where(pointed, np.arccos(np.clip(d[:, 2], -1.0, 1.0)), 0.0)
        R_cmd = R0 @ rotations_minimal_from_e3(np.where(pointed[:, None], d, E3))
        live = np.ones(m.n, dtype=bool)
        live[self.excluded] = False
        return Allocation(
            force_body_n=f,
            thrust_n=T,
            attitude_cmd=R_cmd,
            joint_angle_rad=angle,
            outside_cone=live & (angle > m.joint_cone_rad + 1e-9),
            outside_thrust_range=live & ((T < m.thrust_min_n - 1e-9) | (T > m.thrust_max_n + 1e-9)),
            residual_body=np.asarray(u0_body, dtype=float) - m.allocation_matrix @ f.ravel(),
        )
