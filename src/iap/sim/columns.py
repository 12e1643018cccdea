"""The trajectory log's columns, each declared once: name, unit, description, value.

A :class:`Column` is one quantity: a single column, or one per part (``parts`` fill the
``{}`` of its name: axes, quaternion components, wrench components). A
:class:`ColumnGroup` logs its columns once, or once per sub-UAV (names numbered from 1
through ``{i}``). :data:`LAYOUT` is the CSV's order (a contract: README, "Outputs");
:func:`column_names`, :func:`row` and :func:`column_docs` all read it.

Values come from :class:`StepFacts`, what the loop knows at an outer step. Frames:
world NED, MP body {F1}; quaternions world from body, scalar first.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np

from iap.model.types import FloatArray
from iap.so3 import quats_wxyz_from_matrices

if TYPE_CHECKING:
    from iap.allocation.base import Allocation
    from iap.control.base import ControlOutput
    from iap.dynamics.full_plant import PlantOutputs, PlantState
    from iap.model.wrench_set import WrenchBounds

XYZ = ("x", "y", "z")
WXYZ = ("w", "x", "y", "z")
WRENCH_SUFFIXES = ("fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm")


@dataclass(frozen=True)
class StepFacts:
    """One outer step as the log sees it (arrays as the loop holds them)."""

    t_s: float
    state: PlantState  # iap.dynamics.full_plant state: .x, .R (R[0] the MP, R[1:] sub-UAVs)
    p_mp_m: FloatArray  # MP centre position, world (m)
    v_mp_mps: FloatArray  # MP centre velocity, world (m/s)
    out: ControlOutput  # the outer controller's ControlOutput
    alloc: Allocation  # the allocation's result
    disturbance: FloatArray  # (6,) disturbance applied over the last chunk, MP body
    target_mp: tuple[FloatArray, FloatArray]  # MP-centre target: position m, attitude (3x3)
    outputs: PlantOutputs  # the plant's outputs at ``state`` (FullPlant.outputs)
    thrust_n: FloatArray  # (n,) each sub-UAV's actual thrust (N)
    bounds: WrenchBounds  # the wrench bounds U (WrenchBounds)

    @cached_property
    def quats_wxyz(self) -> FloatArray:
        """(n + 2, 4) the logged attitudes as quaternions (world from body, scalar first):
        the MP's, the target's, then each sub-UAV's command; one conversion for all."""
        R = np.concatenate([self.state.R[:1], self.target_mp[1][None], self.alloc.attitude_cmd])
        return quats_wxyz_from_matrices(R)


@dataclass(frozen=True)
class Column:
    """One logged quantity. ``value(facts)`` (``value(facts, i)`` in a per-sub-UAV group,
    i from 0) gives its number or, with ``parts``, one number per part."""

    name: str  # "{}": each part; "{i}": the sub-UAV's number (from 1)
    unit: str  # "" when unitless
    description: str
    value: Callable[..., object]
    parts: tuple[str, ...] = ()

    def names(self, i: int | None = None) -> list[str]:
        """Its column names (``i``: the sub-UAV's number in a per-sub-UAV group)."""
        return _expand(self.name, self.parts, **({} if i is None else {"i": i}))

    @property
    def doc_key(self) -> str:
        """The name with its parts as ``*`` (``p_*_m``, ``cmd{i}_q_*``)."""
        return self.name.replace("{}", "*")

    @property
    def doc(self) -> str:
        return f"{self.description} ({self.unit})" if self.unit else self.description


@dataclass(frozen=True)
class ColumnGroup:
    """Columns logged together: once, or (``per_sub_uav``) for each sub-UAV in turn."""

    columns: tuple[Column, ...]
    per_sub_uav: bool = False

    def names(self, n_sub_uavs: int) -> list[str]:
        if not self.per_sub_uav:
            return [name for c in self.columns for name in c.names()]
        subs = range(1, n_sub_uavs + 1)
        return [name for i in subs for c in self.columns for name in c.names(i)]


def _expand(name: str, parts: tuple[str, ...], **fmt: object) -> list[str]:
    if not parts:
        return [name.format(**fmt)]
    return [name.format(p, **fmt) for p in parts]


def _info_column(
    name: str, description: str, unit: str = "", parts: tuple[str, ...] = ()
) -> Column:
    """A per-step fact an optimising controller reports in ControlOutput.info under the
    column's own names (NaN for the other controllers)."""
    names = _expand(name, parts)

    def value(f: StepFacts) -> list[float]:
        return [float(f.out.info.get(c, math.nan)) for c in names]

    return Column(name, unit, description, value, parts)


def _R0(f: StepFacts) -> FloatArray:
    R0: FloatArray = f.state.R[0]
    return R0


PLATFORM = ColumnGroup(
    (
        Column("t_s", "s", "time", lambda f: f.t_s),
        Column(
            "p_{}_m", "m", "MP centre of mass ({F2} origin), world NED", lambda f: f.p_mp_m, XYZ
        ),
        Column(
            "q_{}",
            "",
            "MP attitude quaternion, world from body, scalar first",
            lambda f: f.quats_wxyz[0],
            WXYZ,
        ),
        Column("v_{}_mps", "m/s", "MP centre velocity, world", lambda f: f.v_mp_mps, XYZ),
        Column("w_{}_radps", "rad/s", "MP angular velocity, body", lambda f: f.state.x[6:9], XYZ),
        Column(
            "u_cmd_{}",
            "N, N m",
            "wrench u0 commanded by the outer controller, body {F1}",
            lambda f: f.out.u0_body,
            WRENCH_SUFFIXES,
        ),
        Column(
            "u_app_{}",
            "N, N m",
            "wrench the sub-UAVs really applied (B f_actual), body {F1}",
            lambda f: f.outputs.wrench_applied_body,
            WRENCH_SUFFIXES,
        ),
    )
)

SUB_UAV = ColumnGroup(
    (
        Column(
            "f{i}_{}_n",
            "N",
            "sub-UAV i's actual thrust force, world",
            lambda f, i: f.outputs.thrust_force_world_n[i],
            XYZ,
        ),
        Column("thrust{i}_n", "N", "sub-UAV i's actual thrust", lambda f, i: f.thrust_n[i]),
        Column(
            "joint{i}_deg",
            "deg",
            "angle of sub-UAV i's thrust axis from the MP's z axis",
            lambda f, i: np.degrees(f.outputs.joint_angle_rad[i]),
        ),
        Column(
            "cmd{i}_q_{}",
            "",
            "attitude commanded to sub-UAV i, world from body, scalar first",
            lambda f, i: f.quats_wxyz[2 + i],
            WXYZ,
        ),
    ),
    per_sub_uav=True,
)

OUTCOME = ColumnGroup(
    (
        Column(
            "d_{}",
            "N, N m",
            "external disturbance applied, MP body",
            lambda f: f.disturbance,
            WRENCH_SUFFIXES,
        ),
        Column("pd_{}_m", "m", "target position (MP centre), world", lambda f: f.target_mp[0], XYZ),
        Column(
            "qd_{}",
            "",
            "target attitude quaternion, world from body",
            lambda f: f.quats_wxyz[1],
            WXYZ,
        ),
        Column(
            "u_excess_{}",
            "N m, N, N",
            "excess of u_cmd over the torque / horizontal / vertical bound of U, <= 0 inside",
            lambda f: f.bounds.excess(f.out.u0_body, _R0(f)),
            ("torque_nm", "fh_n", "fz_n"),
        ),
        Column(
            "u_unclipped_excess_max",
            "",
            "largest excess of the controller's wrench before projection into U",
            lambda f: f.bounds.excess(f.out.u0_unclipped_body, _R0(f)).max(),
        ),
        Column(
            "contact_torque_norm_nm",
            "N m",
            "sum of the joint-limit torque norms on the MP",
            lambda f: np.linalg.norm(f.outputs.contact_torque_mp_nm, axis=1).sum(),
        ),
        Column(
            "alloc_residual_max",
            "N or N m",
            "largest entry of u_cmd - B f: what the allocation could not produce",
            lambda f: float(np.max(np.abs(f.alloc.residual_body))),
        ),
    )
)

CONTROLLER = ColumnGroup(
    (
        _info_column("solve_time_ms", "the MPC's solve time this step, NaN for the others", "ms"),
        _info_column(
            "terminal_exact", "1 if the MPC's terminal constraints held exactly (no slack), else 0"
        ),
        _info_column(
            "fallback", "0 MPC solution applied, 1 shifted previous solution, 2 terminal laws"
        ),
        _info_column("dhat_f{}_n", "the MPC's disturbance estimate: force, world", "N", XYZ),
        _info_column("dhat_t{}_nm", "the MPC's disturbance estimate: torque, body", "N m", XYZ),
    )
)

#: the CSV's column order
LAYOUT = (PLATFORM, SUB_UAV, OUTCOME, CONTROLLER)

#: per-step facts an optimising controller reports (ControlOutput.info, same names)
CONTROLLER_COLUMNS = tuple(CONTROLLER.names(0))


def column_names(n_sub_uavs: int) -> list[str]:
    """The trajectory log's columns in order, for ``n_sub_uavs`` sub-UAVs."""
    return [name for g in LAYOUT for name in g.names(n_sub_uavs)]


#: one value call of a row: the column's value, the sub-UAV (None: not per sub-UAV),
#: and the row's slice it fills
_Slot = tuple[Callable[..., Any], int | None, int, int]  # a number or parts: ArrayLike


@functools.cache
def _row_slots(n_sub_uavs: int) -> tuple[tuple[_Slot, ...], int]:
    """Every value call of a row in :func:`column_names` order, and the row's width."""
    slots: list[_Slot] = []
    start = 0
    for g in LAYOUT:
        for i in range(n_sub_uavs) if g.per_sub_uav else (None,):
            for c in g.columns:
                width = len(c.parts) or 1
                slots.append((c.value, i, start, start + width))
                start += width
    return tuple(slots), start


def row(facts: StepFacts, n_sub_uavs: int) -> FloatArray:
    """One log row, in :func:`column_names` order (floats): each column's number, or
    its parts' numbers in order, written into its slice of a preallocated row."""
    slots, width = _row_slots(n_sub_uavs)
    out = np.empty(width)
    for value, i, start, stop in slots:
        out[start:stop] = value(facts) if i is None else value(facts, i)
    return out


def column_docs() -> dict[str, str]:
    """Column pattern -> description with unit (docs, reports)."""
    return {c.doc_key: c.doc for g in LAYOUT for c in g.columns}
