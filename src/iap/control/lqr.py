"""The `lqr` outer controller: an error-state LQR on SO(3) x R^3, projected into U (baseline).

Model (eqs. (1)-(2), NED world, FRD body; PAPER-NOTES "Frames and signs"):
    dp0/dt = v0,    m_t dv0/dt = m_t g e3 + R0 F0,
    dR0/dt = R0 w0^,    M_t dw0/dt = tau0 - w0 x M_t w0.
Error state x = (p_e, v_e, e_R, e_w) in R^12, about the reference (p_d, v_d, R_d, w_d):
    p_e = p0 - p_d,  v_e = v0 - v_d,  e_R = vee(log(R_d^T R0)),  e_w = w0 - R_e^T w_d
with R_e = R_d^T R0 (e_w is the body-frame rate error). Write the inputs as deviations
from the feed-forward that holds the reference,
    F = R0 F0 = m_t (a_d - g e3) + dF                    (gravity and a_d feed-forward)
    tau0 = w0 x M_t w0 + M_t (R_e^T dw_d - w0 x R_e^T w_d) + dtau
so that, exactly for (p_e, v_e, e_w) and to first order for e_R (d e_R/dt = e_w + O(|e|^2)),
    dx/dt = A x + B (dF, dtau),   A = blkdiag(N, N),  N = [[0, I], [0, 0]],
    B = blkdiag([0; I / m_t], [0; M_t^-1]).
The gain K (6 x 12) minimises the infinite-horizon cost of x^T Q x + du^T R du, with
Q = diag(q_p I, q_v I, q_R I, q_w I) and R = diag(r_F I, r_tau I) from
``[controller.lqr]``: the continuous Riccati equation (scipy's solve_continuous_are), or
the discrete one (solve_discrete_are) of the zero-order-hold model at the outer rate,
with the cost integrated over a period (Q dt, R dt; the default). K is computed once,
from the controller's model (m_t, M_t); du = -K x. The wrench u0 = (F0, tau0) is then
projected into U (eq. (6)) by the Euclidean projection of iap.model.wrench_set.
Like the PID, it knows nothing of the speed bound, the obstacles or the joint cones.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
import scipy.linalg
from pydantic import Field

from iap.control.base import (
    ControllerContext,
    ControllerEntry,
    ControlOutput,
    OuterController,
    PlatformState,
)
from iap.fields import PositiveFloat, StrictModel
from iap.model.platform import PlatformModel
from iap.model.types import FloatArray
from iap.model.wrench_set import WrenchBounds
from iap.reference import Reference, ReferenceSource
from iap.so3 import E3, log_so3


class LqrSettings(StrictModel):
    """Weights of the error-state LQR (`lqr`): Q on (p_e, v_e, e_R, e_w), R on (dF, dtau).

    The defaults give the paper's prototype (paper-flight, m_t = 6.24 kg) a position loop
    of 1.3 rad/s (damping 0.84) and a roll/pitch loop of 3.8 rad/s, about the PID
    baseline's bandwidths; heavier platforms respond slower (docs/lqr.md).
    """

    position_weight_per_m2: Annotated[
        PositiveFloat, Field(description="q_p: weight on |p_e|^2 [1/m^2]")
    ] = 1.0
    velocity_weight_s2_per_m2: Annotated[
        PositiveFloat, Field(description="q_v: weight on |v_e|^2 [s^2/m^2]")
    ] = 0.5
    force_weight_per_n2: Annotated[
        PositiveFloat, Field(description="r_F: weight on |dF|^2, F about m_t (a_d - g e3) [1/N^2]")
    ] = 0.01
    attitude_weight_per_rad2: Annotated[
        PositiveFloat,
        Field(description="q_R: weight on |e_R|^2, e_R = vee(log(R_d^T R0)) [1/rad^2]"),
    ] = 4.0
    rate_weight_s2_per_rad2: Annotated[
        PositiveFloat, Field(description="q_w: weight on |e_w|^2, e_w = w0 - R_e^T w_d [s^2/rad^2]")
    ] = 0.1
    torque_weight_per_n2m2: Annotated[
        PositiveFloat, Field(description="r_tau: weight on |dtau|^2 [1/(N m)^2]")
    ] = 0.05
    design: Annotated[
        Literal["discrete", "continuous"],
        Field(
            description="Riccati equation: discrete (zero-order hold at controller.rate_hz) "
            "or continuous"
        ),
    ] = "discrete"


def error_model(mass_kg: float, inertia_kgm2: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(A, B) of the linearised error dynamics above: 12 states, 6 inputs (dF, dtau)."""
    Z, eye = np.zeros((3, 3)), np.eye(3)
    N = np.block([[Z, eye], [Z, Z]])
    A = scipy.linalg.block_diag(N, N)
    B = np.zeros((12, 6))
    B[3:6, 0:3] = eye / mass_kg
    B[9:12, 3:6] = np.linalg.inv(inertia_kgm2)
    return A, B


def weights(s: LqrSettings) -> tuple[FloatArray, FloatArray]:
    """(Q, R) of the cost: Q on (p_e, v_e, e_R, e_w), R on (dF, dtau)."""
    q = [
        s.position_weight_per_m2,
        s.velocity_weight_s2_per_m2,
        s.attitude_weight_per_rad2,
        s.rate_weight_s2_per_rad2,
    ]
    r = [s.force_weight_per_n2, s.torque_weight_per_n2m2]
    return np.diag(np.repeat(q, 3)), np.diag(np.repeat(r, 3))


def zero_order_hold(A: FloatArray, B: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """Exact discretisation of dx/dt = A x + B u with u held over dt_s."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * dt_s)
    return E[:n, :n], E[:n, n:]


def lqr_gain(
    A: FloatArray, B: FloatArray, Q: FloatArray, R: FloatArray, dt_s: float | None
) -> FloatArray:
    """K with du = -K x: continuous (dt_s None) or discrete (ZOH at dt_s, cost Q dt, R dt)."""
    if dt_s is None:
        P = scipy.linalg.solve_continuous_are(A, B, Q, R)
        return np.linalg.solve(R, B.T @ P)
    Ad, Bd = zero_order_hold(A, B, dt_s)
    Qd, Rd = Q * dt_s, R * dt_s
    P = scipy.linalg.solve_discrete_are(Ad, Bd, Qd, Rd)
    return np.linalg.solve(Rd + Bd.T @ P @ Bd, Bd.T @ P @ Ad)


def error_state(state: PlatformState, ref: Reference) -> FloatArray:
    """x = (p_e, v_e, e_R, e_w) of the module docstring (m, m/s, rad, rad/s)."""
    R_e = ref.R.T @ state.R
    return np.concatenate(
        [
            state.p_m - ref.p_m,
            state.v_mps - ref.v_mps,
            log_so3(R_e),
            state.w_radps - R_e.T @ ref.w_radps,
        ]
    )


class LqrController(OuterController):
    kind = "lqr"

    def __init__(self, model: PlatformModel, bounds: WrenchBounds, gain: FloatArray):
        self.model, self.bounds, self.gain = model, bounds, gain
        self._m_t = model.mass_total_kg
        self._g = model.gravity_mps2
        self._M_t = model.inertia_total_kgm2

    def compute(self, state: PlatformState, reference: ReferenceSource) -> ControlOutput:
        ref = reference.at(state.t_s)
        du = -self.gain @ error_state(state, ref)
        R, w = state.R, state.w_radps
        R_e_T = R.T @ ref.R  # the reference's rate and its derivative, in the body frame
        w_d_body, dw_d_body = R_e_T @ ref.w_radps, R_e_T @ ref.dw_radps2
        F_world = self._m_t * (ref.a_mps2 - self._g * E3) + du[:3]
        tau = np.cross(w, self._M_t @ w) + self._M_t @ (dw_d_body - np.cross(w, w_d_body)) + du[3:]
        u = np.concatenate([R.T @ F_world, tau])
        return ControlOutput(self.bounds.project(u, R), u)


def make_lqr(
    settings: LqrSettings, model: PlatformModel, bounds: WrenchBounds, context: ControllerContext
) -> LqrController:
    """Gains once, from the controller's model and the weights (discrete: at rate_hz)."""
    A, B = error_model(model.mass_total_kg, model.inertia_total_kgm2)
    Q, R = weights(settings)
    dt_s = 1.0 / context.rate_hz if settings.design == "discrete" else None
    return LqrController(model, bounds, lqr_gain(A, B, Q, R, dt_s))


ENTRY = ControllerEntry(
    kind="lqr",
    settings=LqrSettings,
    factory=make_lqr,
    description="Error-state LQR on SO(3) x R^3 about the reference, gravity and "
    "reference feed-forward, projected into U, blind to the speed bound (docs/lqr.md)",
)
