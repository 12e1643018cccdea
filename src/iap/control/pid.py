"""The `pid` outer controller: the cascaded PID a practitioner would build (baseline).

It sees only the state and the reference; it knows nothing of the MPC, the speed bound
or the obstacles. Two decoupled loops, both PID on an acceleration, scaled by the
nominal model (m_t, M_t) so the gains read as closed-loop coefficients:

Position (world NED, p_e = p0 - p_d, v_e = v0 - v_ref):
    a = a_ref - kp p_e - kd v_e - I_p,        dI_p/dt = ki p_e + aw_p
    F0 = R0^T m_t (a - g e3)                  (gravity feed-forward: hover is -m_t g e3)
Attitude (body, e_R = 1/2 (R_d^T R0 - R0^T R_d)^vee as in section 3.2.1):
    alpha = -kp e_R - kd w0 - I_R,            dI_R/dt = ki e_R + aw_R
    tau0 = M_t alpha
The wrench u = (F0, tau0) is clipped to U (Euclidean projection, eq. 6). Anti-windup
``aw`` against that clip (``[controller.pid] anti_windup``):
- ``back_calculation``: aw = -(a_clipped - a) / T_t (likewise for alpha; T_t per loop),
  which pulls each integral back until the unclipped command meets the clipped one;
- ``clamping``: aw = -ki e while that loop's output is clipped (the integral holds);
- ``none``: aw = 0 (the integrals wind up; kept to show what windup does).
The integrals advance by forward Euler over the time between two calls.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from iap.control.base import (
    ControllerContext,
    ControllerEntry,
    ControlOutput,
    HoverTrim,
    OuterController,
    PlatformState,
)
from iap.fields import NonNegFloat, PositiveFloat, StrictModel
from iap.model.platform import PlatformModel
from iap.model.types import FloatArray
from iap.model.wrench_set import WrenchBounds
from iap.reference import ReferenceSource
from iap.so3 import E3, vee

# Relative change below which the clip to U counts as "not clipped" (round-off of the
# projection's frame changes).
_CLIP_TOL = 1e-9


class PidGains(StrictModel):
    """Cascaded PID baseline (`pid`); tuning and step responses in docs/pid-baseline.md.

    Gains act on accelerations (the controller scales them by its model's m_t and M_t),
    so each loop is a double integrator with closed-loop polynomial
    s^3 + kd s^2 + kp s + ki = (s + w)^2 (s + 0.2 w): w = 1.2 rad/s (position) and
    4 rad/s (attitude), integral pole at 0.2 w.
    """

    position_kp_per_s2: Annotated[
        PositiveFloat, Field(description="Position loop proportional gain, w^2 + 0.4 w^2 [1/s^2]")
    ] = 2.016
    position_ki_per_s3: Annotated[
        NonNegFloat, Field(description="Position loop integral gain, 0.2 w^3 [1/s^3]")
    ] = 0.3456
    position_kd_per_s: Annotated[
        NonNegFloat, Field(description="Position loop derivative gain, 2.2 w [1/s]")
    ] = 2.64
    attitude_kp_per_s2: Annotated[
        PositiveFloat, Field(description="Attitude loop proportional gain [1/s^2]")
    ] = 22.4
    attitude_ki_per_s3: Annotated[
        NonNegFloat, Field(description="Attitude loop integral gain [1/s^3]")
    ] = 12.8
    attitude_kd_per_s: Annotated[
        NonNegFloat, Field(description="Attitude loop derivative gain [1/s]")
    ] = 8.8
    # Anti-windup against the clip to U: back-calculation (Astrom & Hagglund) with a
    # tracking time constant T_t = sqrt(Ti Td) per loop, clamping (hold a loop's
    # integral while its output is clipped), or none (kept to show windup).
    anti_windup: Annotated[
        Literal["back_calculation", "clamping", "none"],
        Field(description="Anti-windup against the clip to U: back_calculation, clamping or none"),
    ] = "back_calculation"
    position_antiwindup_time_constant_s: Annotated[
        PositiveFloat,
        Field(
            description="Anti-windup tracking time constant, position (sqrt(Ti Td) = 2.77 s) [s]"
        ),
    ] = 2.8
    attitude_antiwindup_time_constant_s: Annotated[
        PositiveFloat,
        Field(
            description="Anti-windup tracking time constant, attitude (sqrt(Ti Td) = 0.83 s) [s]"
        ),
    ] = 0.8


class PidController(OuterController):
    kind = "pid"

    def __init__(self, model: PlatformModel, bounds: WrenchBounds, gains: PidGains):
        self.model, self.bounds, self.gains = model, bounds, gains
        self._m_t = model.mass_total_kg
        self._g = model.gravity_mps2
        self._M_t = model.inertia_total_kgm2
        self._M_t_inv = np.asarray(np.linalg.inv(self._M_t), dtype=np.float64)  # same array
        self.reset()

    def reset(self, trim: HoverTrim | None = None) -> None:
        """``trim``: the integrators start where holding the platform at rest left them:
        F = m_t (-I_p - g e3) = F_trim and M_t (-I_R) = tau_trim (a loop without
        integral gain has no integrator: it stays at zero)."""
        self.integral_position_mps2: FloatArray = np.zeros(3)  # I_p, world
        self.integral_attitude_radps2: FloatArray = np.zeros(3)  # I_R, body
        self._t_prev_s: float | None = None
        if trim is None:
            return
        if self.gains.position_ki_per_s3 > 0.0:
            F = np.asarray(trim.force_world_n)
            self.integral_position_mps2 = -F / self._m_t - self._g * E3
        if self.gains.attitude_ki_per_s3 > 0.0:
            self.integral_attitude_radps2 = -self._M_t_inv @ np.asarray(trim.torque_body_nm)

    def compute(self, state: PlatformState, reference: ReferenceSource) -> ControlOutput:
        ref = reference.at(state.t_s)
        g = self.gains
        dt = 0.0 if self._t_prev_s is None else max(0.0, state.t_s - self._t_prev_s)
        self._t_prev_s = state.t_s

        p_e = state.p_m - ref.p_m
        v_e = state.v_mps - ref.v_mps
        a_cmd = (
            ref.a_mps2
            - g.position_kp_per_s2 * p_e
            - g.position_kd_per_s * v_e
            - self.integral_position_mps2
        )
        e_R = vee(ref.R.T @ state.R)
        alpha_cmd = (
            -g.attitude_kp_per_s2 * e_R
            - g.attitude_kd_per_s * state.w_radps
            - self.integral_attitude_radps2
        )
        F_world = self._m_t * (a_cmd - self._g * E3)
        u = np.concatenate([state.R.T @ F_world, self._M_t @ alpha_cmd])
        u_clipped = self.bounds.project(u, state.R)

        # What the clipped wrench means as accelerations, to compare with the commands.
        a_clipped = state.R @ u_clipped[:3] / self._m_t + self._g * E3
        alpha_clipped = self._M_t_inv @ u_clipped[3:]
        di_p = g.position_ki_per_s3 * p_e
        di_R = g.attitude_ki_per_s3 * e_R
        self.integral_position_mps2 += dt * (
            di_p + self._antiwindup(a_clipped, a_cmd, di_p, g.position_antiwindup_time_constant_s)
        )
        self.integral_attitude_radps2 += dt * (
            di_R
            + self._antiwindup(
                alpha_clipped, alpha_cmd, di_R, g.attitude_antiwindup_time_constant_s
            )
        )
        info = {
            "integral_position_mps2": self.integral_position_mps2.copy(),
            "integral_attitude_radps2": self.integral_attitude_radps2.copy(),
        }
        return ControlOutput(u_clipped, u, info)

    def _antiwindup(
        self,
        clipped: FloatArray,
        commanded: FloatArray,
        integrand: FloatArray,
        tracking_time_s: float,
    ) -> FloatArray:
        """Correction added to one loop's integrand (accelerations, per s)."""
        mode = self.gains.anti_windup
        gap = clipped - commanded
        if mode == "back_calculation":
            # I enters the command with a minus sign: dI = -gap / T_t moves the command
            # towards the clipped value.
            return -gap / tracking_time_s
        if mode == "clamping":
            is_clipped = np.linalg.norm(gap) > _CLIP_TOL * (1.0 + np.linalg.norm(commanded))
            return -integrand if is_clipped else np.zeros(3)
        return np.zeros(3)


def make_pid(
    gains: PidGains, model: PlatformModel, bounds: WrenchBounds, context: ControllerContext
) -> PidController:
    return PidController(model, bounds, gains)


#: What each anti-windup mode did while the command was clipped (iap compare's diagnosis).
WINDUP_SENTENCES = {
    "none": "windup: no anti-windup, so the integrals kept growing while the command was "
    "clipped and unwind only after the error changes sign (overshoot)",
    "clamping": "windup: clamping held the integrals while the command was clipped, so "
    "what drove the platform was the saturated proportional-derivative action",
    "back_calculation": "windup: back-calculation pulled the integrals back towards what U "
    "allows while the command was clipped, so what drove the platform was the "
    "saturated proportional-derivative action",
}

ENTRY = ControllerEntry(
    kind="pid",
    settings=PidGains,
    factory=make_pid,
    description="Cascaded PID on accelerations, clipped to U, blind to the speed bound "
    "(the paper's baseline, docs/pid-baseline.md)",
    explain=lambda gains: WINDUP_SENTENCES[gains.anti_windup],
)
