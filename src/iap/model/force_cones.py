"""Each sub-UAV's admissible force as conic constraints (the convex inner set).

Sub-UAV i pushes on the MP with f_i (body frame {F1}, eq. 5). It can produce f_i when
its thrust axis -f_i/|f_i| lies in the joint cone of half-angle c_i around the MP's
+z body axis and thrust_min_i <= |f_i| <= thrust_max_i. The minimum thrust makes that
set nonconvex; every planner and allocator here uses the convex inner set

    a_i = -f_i,z >= thrust_min_i,   ||(f_i,x, f_i,y)|| <= tan(c_i) a_i,   ||f_i|| <= thrust_max_i

(the two cones are exact; a_i >= thrust_min_i implies |f_i| >= thrust_min_i, so the
inner set lies in the true one). This module writes those constraints once, in
Clarabel's form A x + s = b, s in K, for the f block of a larger variable vector, so
the capability check, the producible-set computation and the allocator share them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import clarabel
import numpy as np

from iap.model.platform import PlatformModel
from iap.model.types import FloatArray

# Cones at or beyond a half-space: the inner set keeps only a_i >= thrust_min.
CONE_VACUOUS_RAD = math.pi / 2 - 1e-9


@dataclass(frozen=True)
class ConeRows:
    """Rows of A, entries of b and the cone list for the f block (dense, small)."""

    A: FloatArray  # (m, n_var)
    b: FloatArray  # (m,)
    cones: list[Any]  # Clarabel cone objects, in row order: nonnegatives first, then SOCs
    n_nonneg: int  # rows in the leading nonnegative cone (thrust_min rows)


def sub_uav_force_cones(
    thrust_min_n: FloatArray,
    thrust_max_n: FloatArray,
    joint_cone_rad: FloatArray,
    n_var: int,
    f_offset: int = 0,
) -> ConeRows:
    """Constraints putting f (3n entries from ``f_offset``) in the inner set of the n
    sub-UAVs whose thrust ranges and cones are given.

    Returns rows in the order: n nonnegative rows (f_i,z <= -thrust_min_i), then per
    sub-UAV a SOC(3) for the joint cone (skipped for cones >= 90 deg), then per
    sub-UAV a SOC(4) for the maximum thrust. The caller stacks them after its own
    zero/nonnegative rows (Clarabel needs each cone's rows contiguous).
    """
    n = len(thrust_min_n)
    rows: list[FloatArray] = []
    b: list[float] = []
    nn = np.zeros((n, n_var))
    for i in range(n):
        nn[i, f_offset + 3 * i + 2] = 1.0
        b.append(-float(thrust_min_n[i]))
    rows.append(nn)
    cones: list[Any] = []
    for i in range(n):
        c = float(joint_cone_rad[i])
        if c >= CONE_VACUOUS_RAD:
            continue
        soc = np.zeros((3, n_var))
        soc[0, f_offset + 3 * i + 2] = math.tan(c)  # s0 = tan(c) a_i = -tan(c) f_iz
        soc[1, f_offset + 3 * i] = -1.0
        soc[2, f_offset + 3 * i + 1] = -1.0
        rows.append(soc)
        b.extend([0.0] * 3)
        cones.append(clarabel.SecondOrderConeT(3))
    for i in range(n):
        soc = np.zeros((4, n_var))
        soc[1:, f_offset + 3 * i : f_offset + 3 * i + 3] = -np.eye(3)
        rows.append(soc)
        b.extend([float(thrust_max_n[i]), 0.0, 0.0, 0.0])
        cones.append(clarabel.SecondOrderConeT(4))
    return ConeRows(np.vstack(rows), np.array(b), cones, n)


def model_force_cones(model: PlatformModel, n_var: int, f_offset: int = 0) -> ConeRows:
    """:func:`sub_uav_force_cones` for every sub-UAV of ``model``."""
    return sub_uav_force_cones(
        model.thrust_min_n, model.thrust_max_n, model.joint_cone_rad, n_var, f_offset
    )


def inner_set_excess(
    f_body: FloatArray,
    thrust_min_n: FloatArray,
    thrust_max_n: FloatArray,
    joint_cone_rad: FloatArray,
) -> FloatArray:
    """(n,) largest violation of each sub-UAV's inner-set constraints (<= 0 inside), N."""
    f = np.asarray(f_body, dtype=float).reshape(len(thrust_min_n), 3)
    a = -f[:, 2]
    lateral = np.hypot(f[:, 0], f[:, 1])
    vacuous = joint_cone_rad >= CONE_VACUOUS_RAD
    tan_c = np.tan(np.minimum(joint_cone_rad, CONE_VACUOUS_RAD))
    cone = np.where(vacuous, -np.inf, lateral - tan_c * a)
    excess: FloatArray = np.maximum.reduce(
        [thrust_min_n - a, cone, np.linalg.norm(f, axis=1) - thrust_max_n]
    )
    return excess
