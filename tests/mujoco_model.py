"""MuJoCo twin of :class:`iap.dynamics.full_plant.FullPlant`, for cross-check tests.

The same platform is written as MJCF from a :class:`iap.model.platform.PlatformModel`:

- world: NED, so ``gravity="0 0 g"`` (z down, gravity +z); RK4 integrator; contacts
  disabled (``<flag contact="disable"/>`` and every geom ``contype=0 conaffinity=0``);
- the MP: a body with a free joint whose origin is the MP's centre of mass ({F2}), with
  ``<inertial pos="0 0 0" mass=m_0 fullinertia=M_0>``;
- sub-UAV i: a child body at ``pos=w_i`` (MP frame), orientation identity relative to the
  MP (the ball joint's reference), a ball joint at its origin (= its centre of mass),
  ``<inertial pos="0 0 0" mass=m_i fullinertia=M_i>``; damping, armature and
  frictionloss 0; ``limited="true" range="0 cone_deg"`` (``compiler angle="degree"``).
  MuJoCo's ball-joint limit bounds the *total* rotation angle of the joint (swing and
  twist); ours bounds only the swing (angle between the sub-UAV's z axis and the MP's).
  With zero twist they coincide; :meth:`MujocoPlatform.joint_total_angles_rad` reports
  MuJoCo's angle so tests can check the difference;
- inputs: one site per sub-UAV at its origin with the body's orientation and four
  ``<motor>`` actuators on it: thrust ``gear="0 0 -1 0 0 0"`` (a force ctrl along the
  site's -z, i.e. -R_i e3 T_i in the world) and body torques ``gear="0 0 0 1 0 0"``,
  ``"0 0 0 0 1 0"``, ``"0 0 0 0 0 1"``. Site-transmission gears are expressed in the
  site frame, so the controls are directly the sub-UAV's FRD body torque, with no
  rotation by xmat needed (cleaner than xfrc_applied, which is world-frame and at the
  body's COM). Control ranges are unlimited (``ctrllimited="false"``): saturation is the
  caller's business, and the tests keep thrusts inside [thrust_min, thrust_max].

State mapping (MuJoCo's conventions): the free joint's qpos = (MP origin in world,
quaternion wxyz world-from-MP), its qvel = (velocity of the MP origin, *world* frame;
MP angular velocity, *MP body* frame). A ball joint's qpos = quaternion MP-from-sub-UAV,
its qvel = angular velocity of the sub-UAV *relative to the MP*, in the sub-UAV's frame:
omega_rel = omega_i - R_i^T R0 omega_0.
"""

from __future__ import annotations

import mujoco
import numpy as np


def _fmt(a) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(a))


def _fullinertia(M: np.ndarray) -> str:
    M = np.asarray(M, dtype=float)
    # MuJoCo's order: M11 M22 M33 M12 M13 M23
    return _fmt([M[0, 0], M[1, 1], M[2, 2], M[0, 1], M[0, 2], M[1, 2]])


def build_mjcf(
    model,
    timestep_s: float = 1e-3,
    limit_solref: str = "0.02 1",
    limit_solimp: str = "0.9 0.95 0.001 0.5 2",
    joint_limited: bool = True,
) -> str:
    """MJCF text of the IAP described by ``model`` (a PlatformModel)."""
    g = model.gravity_mps2
    subs = []
    acts = []
    for i in range(model.n):
        cone_deg = float(np.degrees(model.joint_cone_rad[i]))
        limited = "true" if joint_limited else "false"
        subs.append(
            f"""
      <body name="sub{i}" pos="{_fmt(model.joint_in_mp_m[i])}">
        <joint name="ball{i}" type="ball" pos="0 0 0" damping="0" armature="0"
               frictionloss="0" limited="{limited}" range="0 {cone_deg!r}"
               solreflimit="{limit_solref}" solimplimit="{limit_solimp}"/>
        <inertial pos="0 0 0" mass="{float(model.sub_mass_kg[i])!r}"
                  fullinertia="{_fullinertia(model.sub_inertia_kgm2[i])}"/>
        <geom type="sphere" size="0.05" contype="0" conaffinity="0" mass="0"/>
        <site name="rotor{i}" pos="0 0 0"/>
      </body>"""
        )
        acts.append(
            f"""
    <motor name="thrust{i}" site="rotor{i}" gear="0 0 -1 0 0 0" ctrllimited="false"/>
    <motor name="tx{i}" site="rotor{i}" gear="0 0 0 1 0 0" ctrllimited="false"/>
    <motor name="ty{i}" site="rotor{i}" gear="0 0 0 0 1 0" ctrllimited="false"/>
    <motor name="tz{i}" site="rotor{i}" gear="0 0 0 0 0 1" ctrllimited="false"/>"""
        )
    return f"""<mujoco model="iap">
  <compiler angle="degree" inertiafromgeom="false" autolimits="false"/>
  <option timestep="{timestep_s!r}" gravity="0 0 {g!r}" integrator="RK4">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <body name="mp" pos="0 0 0">
      <freejoint name="mp_free"/>
      <inertial pos="0 0 0" mass="{float(model.mp_mass_kg)!r}"
                fullinertia="{_fullinertia(model.mp_inertia_kgm2)}"/>
      <geom type="box" size="0.1 0.1 0.02" contype="0" conaffinity="0" mass="0"/>{"".join(subs)}
    </body>
  </worldbody>
  <actuator>{"".join(acts)}
  </actuator>
</mujoco>
"""


def mat2quat(R: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    return q


class MujocoPlatform:
    """A compiled MJCF twin with state mapping to/from FullPlant's conventions."""

    def __init__(self, model, **mjcf_kwargs):
        self.model = model
        self.n = model.n
        self.xml = build_mjcf(model, **mjcf_kwargs)
        self.m = mujoco.MjModel.from_xml_string(self.xml)
        self.d = mujoco.MjData(self.m)
        self._mp = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_BODY, "mp")
        self._sub = [
            mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_BODY, f"sub{i}") for i in range(self.n)
        ]
        ball = [
            mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_JOINT, f"ball{i}") for i in range(self.n)
        ]
        self._qadr = [int(self.m.jnt_qposadr[j]) for j in ball]
        self._vadr = [int(self.m.jnt_dofadr[j]) for j in ball]
        assert self.m.nu == 4 * self.n

    @property
    def ball_qposadr(self) -> list[int]:
        """qpos address of each sub-UAV's ball-joint quaternion."""
        return list(self._qadr)

    @property
    def dt(self) -> float:
        return float(self.m.opt.timestep)

    def set_state(self, p_mp, v_mp, R0, w0_body, R_sub, w_sub_body) -> None:
        """Set from the MP origin's position/velocity (world), attitudes and body rates."""
        d = self.d
        mujoco.mj_resetData(self.m, d)
        R0 = np.asarray(R0, dtype=float)
        w0 = np.asarray(w0_body, dtype=float)
        d.qpos[0:3] = p_mp
        d.qpos[3:7] = mat2quat(R0)
        d.qvel[0:3] = v_mp
        d.qvel[3:6] = w0
        for i in range(self.n):
            Ri = np.asarray(R_sub[i], dtype=float)
            qa, va = self._qadr[i], self._vadr[i]
            d.qpos[qa : qa + 4] = mat2quat(R0.T @ Ri)
            d.qvel[va : va + 3] = np.asarray(w_sub_body[i], dtype=float) - Ri.T @ (R0 @ w0)
        mujoco.mj_forward(self.m, d)

    def set_from_plant(self, plant, state) -> None:
        n = self.n
        self.set_state(
            plant.mp_position_m(state),
            plant.mp_velocity_mps(state),
            state.R[0],
            state.x[6:9],
            state.R[1:],
            state.x[9 : 9 + 3 * n].reshape(n, 3),
        )

    def set_inputs(self, thrust_n, sub_torque_nm) -> None:
        ctrl = np.empty((self.n, 4))
        ctrl[:, 0] = thrust_n
        ctrl[:, 1:] = sub_torque_nm
        self.d.ctrl[:] = ctrl.ravel()

    def step(self, thrust_n, sub_torque_nm) -> None:
        self.set_inputs(thrust_n, sub_torque_nm)
        mujoco.mj_step(self.m, self.d)

    # ---- readouts (valid after mj_forward / mj_step) ---------------------------------
    def mp_position_m(self) -> np.ndarray:
        return self.d.qpos[0:3].copy()

    def mp_attitude(self) -> np.ndarray:
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, self.d.qpos[3:7])
        return R.reshape(3, 3)

    def sub_attitudes(self) -> np.ndarray:
        R0 = self.mp_attitude()
        out = np.empty((self.n, 3, 3))
        Rrel = np.empty(9)
        for i, qa in enumerate(self._qadr):
            q = self.d.qpos[qa : qa + 4] / np.linalg.norm(self.d.qpos[qa : qa + 4])
            mujoco.mju_quat2Mat(Rrel, q)
            out[i] = R0 @ Rrel.reshape(3, 3)
        return out

    def mp_angular_velocity_body(self) -> np.ndarray:
        return self.d.qvel[3:6].copy()

    def joint_swing_angles_rad(self) -> np.ndarray:
        """Same definition as FullPlant.joint_angles_rad: angle of R0^T R_i e3 from e3."""
        R0 = self.mp_attitude()
        d_z = np.einsum("j,njk->nk", R0[:, 2], self.sub_attitudes())[:, 2]
        return np.arccos(np.clip(d_z, -1.0, 1.0))

    def joint_total_angles_rad(self) -> np.ndarray:
        """MuJoCo's ball-limit quantity: the total rotation angle of each joint."""
        out = np.empty(self.n)
        for i, qa in enumerate(self._qadr):
            q = self.d.qpos[qa : qa + 4] / np.linalg.norm(self.d.qpos[qa : qa + 4])
            out[i] = 2.0 * np.arctan2(np.linalg.norm(q[1:]), abs(q[0]))
        return out

    def contact_torque_on_mp_world(self) -> np.ndarray:
        """(n, 3) torque each joint limit puts on the MP, world frame (call mj_forward first).

        The limit's generalized force on a ball joint's dofs is the torque on the child
        (sub-UAV) in the child's frame; the MP receives the opposite.
        """
        qfc = self.d.qfrc_constraint
        out = np.empty((self.n, 3))
        for i, (va, b) in enumerate(zip(self._vadr, self._sub, strict=True)):
            Ri = self.d.xmat[b].reshape(3, 3)
            out[i] = -Ri @ qfc[va : va + 3]
        return out
