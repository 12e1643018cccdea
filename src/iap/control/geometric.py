"""The `geometric` outer controller: the terminal laws (9), (10), (13), (14) on their own.

Attitude (section 3.2.1), with R_e = R_d^T R0 and e_R = 1/2 (R_e - R_e^T)^vee:
    w_d = -k1 e_R                                           (9)
    tau0 = -k2 M_t (w0 - w_d) + w0 x M_t w0 + M_t dw_d/dt    (10)
Position (section 3.2.2), with p_e = p0 - p_d:
    v_d = v_ref - k3 p_e                                     (13)
    F0 = R0^T m_t (-k4 (v0 - v_d) - g e3 + dv_d/dt)          (14)
(14) is written in NED, where gravity is +g e3, so hover is F0 = -R0^T m_t g e3.
Beyond the paper: |v_d - v_ref| is capped at speed_max_mps (``saturate_velocity``) so
the stand-alone law respects the speed bound from large errors; the output is
projected into U.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
import numpy.typing as npt
from pydantic import Field

from iap.control.base import (
    ControllerContext,
    ControllerEntry,
    ControlOutput,
    OuterController,
    PlatformState,
)
from iap.fields import PositiveFloat, StrictBool, StrictModel
from iap.model.platform import PlatformModel
from iap.model.types import FloatArray
from iap.model.wrench_set import WrenchBounds
from iap.reference import Reference, ReferenceSource
from iap.so3 import E3, cross


class GeometricGains(StrictModel):
    """Gains of the terminal laws (9), (10), (13), (14)."""

    k1_per_s: Annotated[PositiveFloat, Field(description="k1 of (9): w_d = -k1 e_R [1/s]")] = 2.0
    k2_per_s: Annotated[
        PositiveFloat, Field(description="k2 of (10): angular-rate error decay [1/s]")
    ] = 6.0
    k3_per_s: Annotated[PositiveFloat, Field(description="k3 of (13): v_d = -k3 p_e [1/s]")] = 0.8
    k4_per_s: Annotated[
        PositiveFloat, Field(description="k4 of (14): velocity error decay [1/s]")
    ] = 3.0
    # Not in the paper: cap |v_d| at speed_max_mps so the stand-alone law respects it.
    saturate_velocity: Annotated[
        StrictBool, Field(description="Cap |v_d| at limits.speed_max_mps (not in the paper)")
    ] = True


def attitude_terminal_law(
    R: FloatArray,
    w: FloatArray,
    R_d: FloatArray,
    M_t: FloatArray,
    k1: float,
    k2: float,
    w_ref: npt.ArrayLike | None = None,
    dw_ref: npt.ArrayLike | None = None,
) -> FloatArray:
    """tau0 of (9)-(10) (body frame, N m), tracking R_d with body rate w_ref.

    With a moving reference (R_d' = R_d w_ref^) the rate command of (9) carries the
    reference's rate, w_d = -k1 e_R + R_e^T w_ref, and (10) its derivative; both reduce
    to the paper's for a constant R_d. Batched: R (..., 3, 3) and w (..., 3) give
    tau (..., 3) (the terminal-set certification evaluates thousands at once).
    """
    w_ref = np.zeros(3) if w_ref is None else np.asarray(w_ref)
    dw_ref = np.zeros(3) if dw_ref is None else np.asarray(dw_ref)
    R_e = np.swapaxes(R_d, -1, -2) @ R
    R_e_T = np.swapaxes(R_e, -1, -2)
    skew = 0.5 * (R_e - R_e_T)
    e_R = np.stack([skew[..., 2, 1], skew[..., 0, 2], skew[..., 1, 0]], axis=-1)
    w_ref_body = (R_e_T @ w_ref[..., None])[..., 0]
    w_d = -k1 * e_R + w_ref_body
    # d/dt e_R = 1/2 (tr(R_e) I - R_e^T) (w0 - R_e^T w_ref)
    tr = np.trace(R_e, axis1=-2, axis2=-1)[..., None, None]
    e_R_dot = (0.5 * (tr * np.eye(3) - R_e_T) @ (w - w_ref_body)[..., None])[..., 0]
    w_d_dot = -k1 * e_R_dot - cross(w, w_ref_body) + (R_e_T @ dw_ref[..., None])[..., 0]
    Mw = w @ M_t.T
    tau: FloatArray = -k2 * (w - w_d) @ M_t.T + cross(w, Mw) + w_d_dot @ M_t.T
    return tau


def position_terminal_law(
    p: FloatArray,
    v: FloatArray,
    R: FloatArray,
    ref: Reference,
    m_t: float,
    g: float,
    k3: float,
    k4: float,
    speed_cap_mps: float | None,
) -> FloatArray:
    """F0 of (13)-(14), body frame (N); optional cap on the commanded relative speed."""
    p_e = p - ref.p_m
    v_rel = v - ref.v_mps
    v_d_rel = -k3 * p_e
    v_d_rel_dot = -k3 * v_rel
    if speed_cap_mps is not None:
        dist = float(np.linalg.norm(p_e))
        if k3 * dist > speed_cap_mps:
            n = p_e / dist
            v_d_rel = -speed_cap_mps * n
            # d/dt (p_e / |p_e|) = (I - n n^T) p_e' / |p_e|
            v_d_rel_dot = -speed_cap_mps * (v_rel - n * (n @ v_rel)) / dist
    v_d = ref.v_mps + v_d_rel
    v_d_dot = ref.a_mps2 + v_d_rel_dot
    F_world = m_t * (-k4 * (v - v_d) - g * E3 + v_d_dot)
    F_body: FloatArray = R.T @ F_world
    return F_body


class GeometricController(OuterController):
    kind = "geometric"

    def __init__(
        self,
        model: PlatformModel,
        bounds: WrenchBounds,
        gains: GeometricGains,
        speed_max_mps: float,
    ):
        self.model, self.bounds, self.gains = model, bounds, gains
        self._M_t = model.inertia_total_kgm2
        self._speed_cap = speed_max_mps if gains.saturate_velocity else None

    def compute(self, state: PlatformState, reference: ReferenceSource) -> ControlOutput:
        ref = reference.at(state.t_s)
        u = terminal_wrench(state, ref, self.model, self.gains, self._speed_cap)
        return ControlOutput(self.bounds.project(u, state.R), u)


def terminal_wrench(
    state: PlatformState,
    ref: Reference,
    model: PlatformModel,
    gains: GeometricGains,
    speed_cap_mps: float | None,
    disturbance: tuple[npt.ArrayLike, npt.ArrayLike] | None = None,
) -> FloatArray:
    """u0 = (F0, tau0) of the terminal laws (13)-(14) and (9)-(10), body frame, unclipped.

    ``disturbance``: an estimate (force world, torque body) the laws cancel, so that
    a constant disturbance leaves no offset (iap.control.disturbance_observer).
    """
    F0 = position_terminal_law(
        state.p_m,
        state.v_mps,
        state.R,
        ref,
        model.mass_total_kg,
        model.gravity_mps2,
        gains.k3_per_s,
        gains.k4_per_s,
        speed_cap_mps,
    )
    tau0 = attitude_terminal_law(
        state.R,
        state.w_radps,
        ref.R,
        model.inertia_total_kgm2,
        gains.k1_per_s,
        gains.k2_per_s,
        ref.w_radps,
        ref.dw_radps2,
    )
    if disturbance is not None:
        d_F_world, d_tau_body = disturbance
        F0 = F0 - state.R.T @ np.asarray(d_F_world)
        tau0 = tau0 - np.asarray(d_tau_body)
    return np.concatenate([F0, tau0])


def make_geometric(
    gains: GeometricGains, model: PlatformModel, bounds: WrenchBounds, context: ControllerContext
) -> GeometricController:
    return GeometricController(model, bounds, gains, context.limits.speed_max_mps)


ENTRY = ControllerEntry(
    kind="geometric",
    settings=GeometricGains,
    factory=make_geometric,
    description="The terminal laws (9), (10), (13), (14) alone, clipped to U "
    "(their gains are also gmpc's terminal laws)",
    knows_speed_bound=True,
)
