"""Full simulator of the IAP: the MP with its sub-UAVs as rigid bodies on spherical joints.

Not the reduced model used by the controllers: besides the platform's Newton-Euler
equations (1)-(2) it integrates every sub-UAV's own attitude dynamics (3), each
sub-UAV's first-order thrust lag with saturation, the joint cone limits and an external
disturbance wrench.

Why the platform block is exact: each joint sits at its sub-UAV's centre of mass and
passes a force but no torque, so eliminating the joint forces leaves the MP plus the
sub-UAVs as point masses at the joints (mass m_t, inertia M_t about the common centre
of mass, eq. 1), and each sub-UAV's rotation obeys (3) with only its own torque.
A joint at its cone limit does pass a torque: this is modelled as a one-sided torsional
spring-damper about the swing axis (stiffness k, damping c); the torque acts on the
sub-UAV and, opposite, on the MP. The contact torque is logged.

State layout: rotations R = [R0, R_1 .. R_n] (world from body), Euclidean
x = [p (3, system COM, world), v (3, world), w0 (3, body), w_1..w_n (3n, own body),
T_1..T_n (n, actual thrust, N)].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from iap.dynamics import kernel
from iap.model.platform import PlatformModel
from iap.so3 import cross


@dataclass
class PlantState:
    R: np.ndarray  # (n + 1, 3, 3): R0 then the sub-UAVs, world from body
    x: np.ndarray  # (9 + 4n,) see the module docstring
    t_s: float = 0.0

    def copy(self) -> PlantState:
        return PlantState(self.R.copy(), self.x.copy(), self.t_s)


@dataclass
class PlantInputs:
    """Held constant over one physics step (zero-order hold)."""

    thrust_cmd_n: np.ndarray  # (n,) before saturation
    sub_torque_nm: np.ndarray  # (n, 3) each sub-UAV's body torque
    disturbance_body: np.ndarray = field(default_factory=lambda: np.zeros(6))  # (F, tau), MP body
    # (n,) thrust targets of failed motors (iap.faults.injection), NaN where healthy;
    # they bypass the saturation. None: every motor follows its command.
    thrust_override_n: np.ndarray | None = None


@dataclass(frozen=True)
class PlantOutputs:
    """Quantities of interest at a state (not needed to integrate, used for logging)."""

    thrust_force_world_n: np.ndarray  # (n, 3) each sub-UAV's actual thrust force
    wrench_applied_body: np.ndarray  # (6,) u0 the sub-UAVs really apply, {F1}
    joint_angle_rad: np.ndarray  # (n,)
    contact_torque_mp_nm: np.ndarray  # (n, 3) torque the joint limits put on the MP, body


class FullPlant:
    """Equations of motion and the fixed-step integration of the whole IAP."""

    def __init__(
        self,
        model: PlatformModel,
        joint_limit_stiffness_nm_per_rad: float = 50.0,
        joint_limit_damping_nms_per_rad: float = 0.5,
    ):
        self.model = model
        self.n = model.n
        self.k_limit = joint_limit_stiffness_nm_per_rad
        self.c_limit = joint_limit_damping_nms_per_rad
        self._m_t = model.mass_total_kg
        self._M_t = model.inertia_total_kgm2
        self._M_t_inv = np.linalg.inv(self._M_t)
        self._M_i = model.sub_inertia_kgm2
        self._M_i_inv = np.linalg.inv(self._M_i)
        self._arm = model.arm_m
        tau = model.motor_time_constant_s
        self._has_lag = tau > 0.0
        self._params = kernel.KernelParams(
            m_t=float(self._m_t),
            g=float(model.gravity_mps2),
            k_limit=float(joint_limit_stiffness_nm_per_rad),
            c_limit=float(joint_limit_damping_nms_per_rad),
            cone_rad=np.ascontiguousarray(model.joint_cone_rad, dtype=float),
            arm=np.ascontiguousarray(model.arm_m, dtype=float),
            M_t=np.ascontiguousarray(self._M_t),
            M_t_inv=np.ascontiguousarray(self._M_t_inv),
            M_i=np.ascontiguousarray(self._M_i),
            M_i_inv=np.ascontiguousarray(self._M_i_inv),
            inv_tau=np.where(self._has_lag, 1.0 / np.where(self._has_lag, tau, 1.0), 0.0),
        )

    # ---- state helpers ----------------------------------------------------------------
    def initial_state(
        self,
        position_mp_m,
        R0,
        velocity_mp_mps=(0.0, 0.0, 0.0),
        angular_velocity_radps=(0.0, 0.0, 0.0),
        sub_attitudes=None,
        thrust_n=None,
    ) -> PlantState:
        """State from the MP centre's position/velocity (the scenario's [initial])."""
        n = self.n
        R0 = np.asarray(R0, dtype=float)
        w0 = np.asarray(angular_velocity_radps, dtype=float)
        wc_world = R0 @ self.model.com_in_mp_m
        p = np.asarray(position_mp_m, dtype=float) + wc_world
        v = np.asarray(velocity_mp_mps, dtype=float) + R0 @ cross(w0, self.model.com_in_mp_m)
        R = np.empty((n + 1, 3, 3))
        R[0] = R0
        R[1:] = R0 if sub_attitudes is None else sub_attitudes
        T = (
            np.full(n, self.model.hover_thrust_total_n / n)
            if thrust_n is None
            else np.asarray(thrust_n, dtype=float)
        )
        x = np.concatenate([p, v, w0, np.zeros(3 * n), T])
        return PlantState(R, x)

    def unpack(self, x: np.ndarray):
        n = self.n
        return x[0:3], x[3:6], x[6:9], x[9 : 9 + 3 * n].reshape(n, 3), x[9 + 3 * n :]

    def mp_position_m(self, state: PlantState) -> np.ndarray:
        """MP centre of mass ({F2} origin) in the world: p - R0 w_c."""
        return state.x[0:3] - state.R[0] @ self.model.com_in_mp_m

    def mp_velocity_mps(self, state: PlantState) -> np.ndarray:
        w0 = state.x[6:9]
        return state.x[3:6] - state.R[0] @ cross(w0, self.model.com_in_mp_m)

    def saturate_thrust(self, thrust_cmd_n: np.ndarray) -> np.ndarray:
        return np.clip(thrust_cmd_n, self.model.thrust_min_n, self.model.thrust_max_n)

    def step(self, state: PlantState, u: PlantInputs, dt: float) -> PlantState:
        """Advance one fixed physics step with RKMK4 (rotations stay on SO(3))."""
        return self.advance(state, u, dt, 1)

    def thrust_targets(
        self, thrust_cmd_n: np.ndarray, thrust_override_n: np.ndarray | None = None
    ) -> np.ndarray:
        """(n,) what each thrust tracks (N): the command saturated, or a failed motor's
        override (finite entries of ``thrust_override_n``, not saturated)."""
        T_target = self.saturate_thrust(np.asarray(thrust_cmd_n, dtype=float))
        if thrust_override_n is not None:
            failed = np.isfinite(thrust_override_n)
            T_target[failed] = thrust_override_n[failed]
        return T_target

    @property
    def has_lag(self) -> np.ndarray:
        """(n,) bool: False where a thrust follows its target at once (no motor lag)."""
        return self._has_lag

    @property
    def params(self) -> kernel.KernelParams:
        """The compiled kernel's constant parameters (mass, inertias, limits, lags)."""
        return self._params

    def advance(self, state: PlantState, u: PlantInputs, dt: float, n_steps: int) -> PlantState:
        """Advance ``n_steps`` fixed steps with the inputs held (compiled loop)."""
        T_target = self.thrust_targets(u.thrust_cmd_n, u.thrust_override_n)
        x = state.x
        if not self._has_lag.all():  # no lag: thrust follows the (saturated) command
            x = x.copy()
            x[9 + 3 * self.n :][~self._has_lag] = T_target[~self._has_lag]
        R_new, x_new = kernel.rkmk4_advance(
            state.R,
            x,
            self.n,
            self._params,
            np.ascontiguousarray(u.sub_torque_nm, dtype=float),
            np.ascontiguousarray(u.disturbance_body, dtype=float),
            T_target,
            float(dt),
            int(n_steps),
        )
        return PlantState(R_new, x_new, state.t_s + n_steps * dt)

    def contact_torque_on_sub_mp_frame(self, state: PlantState) -> np.ndarray:
        """(n, 3) torque of each joint limit on its sub-UAV, MP frame (0 inside the cone)."""
        tau_c = np.zeros((self.n, 3))
        kernel.contact_torques(
            state.R, state.x, self.n, self._params.cone_rad, self.k_limit, self.c_limit, tau_c
        )
        return tau_c

    def joint_angles_rad(self, state: PlantState) -> np.ndarray:
        """Angle between each sub-UAV's thrust axis and the MP's z axis."""
        d_z = np.einsum("j,njk->nk", state.R[0][:, 2], state.R[1:])[:, 2]
        return np.arccos(np.clip(d_z, -1.0, 1.0))

    def outputs(
        self, state: PlantState, contact_torque_on_sub: np.ndarray | None = None
    ) -> PlantOutputs:
        """The logged quantities at ``state``; ``contact_torque_on_sub``: its
        :meth:`contact_torque_on_sub_mp_frame` when the caller has it already."""
        R = state.R
        T = self.unpack(state.x)[4]
        f_world = -T[:, None] * R[1:, :, 2]
        f_body = f_world @ R[0]  # rows: R0^T f_i
        wrench = np.concatenate([f_body.sum(axis=0), cross(self._arm, f_body).sum(axis=0)])
        if contact_torque_on_sub is None:
            contact_torque_on_sub = self.contact_torque_on_sub_mp_frame(state)
        return PlantOutputs(
            thrust_force_world_n=f_world,
            wrench_applied_body=wrench,
            joint_angle_rad=self.joint_angles_rad(state),
            contact_torque_mp_nm=-contact_torque_on_sub,
        )

    # ---- invariants (used by the tests) --------------------------------------------------
    def kinetic_energy_j(self, state: PlantState) -> float:
        _, v, w0, w_sub, _ = self.unpack(state.x)
        rot_sub = np.einsum("ni,nij,nj->", w_sub, self._M_i, w_sub)
        return 0.5 * (self._m_t * v @ v + w0 @ self._M_t @ w0 + rot_sub)

    def angular_momentum_world(self, state: PlantState) -> np.ndarray:
        """About the system's centre of mass, world frame."""
        _, _, w0, w_sub, _ = self.unpack(state.x)
        H = state.R[0] @ (self._M_t @ w0)
        H += np.einsum("nij,njk,nk->i", state.R[1:], self._M_i, w_sub)
        return H
