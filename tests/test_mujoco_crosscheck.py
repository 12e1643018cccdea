"""Cross-check of FullPlant against an independent engine: MuJoCo (RK4, 1 ms).

The MJCF twin (tests/mujoco_model.py) is built from the same PlatformModel: the MP on a
free joint, each sub-UAV a child body on a ball joint at its centre of mass, thrust and
body torques as site motors. Both engines start from the same state and receive the same
zero-order-held inputs at every 1 ms step.

- Inside the joint ranges both are exact multibody models of the same system, so they must
  agree to integration error (asserted: 1e-3 m / 1e-3 rad as specified, and 1e-8 as a
  round-off-level regression bound; measured ~1e-13 over 2 s).
- At a joint limit the contact models differ (ours: one-sided torsional spring-damper
  k, c about the swing axis; MuJoCo: soft constraint solref/solimp), so only a loose bound
  is asserted, with k, c derived from MuJoCo's constraint parameters (see
  ``_equivalent_spring_damper``).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from mujoco_model import MujocoPlatform

from iap.dynamics.full_plant import FullPlant, PlantInputs
from iap.model.platform import PlatformModel
from iap.scenario.schema import PlatformSpec, SubUavSpec
from iap.so3 import exp_so3, log_so3

DT_S = 1e-3
DURATION_S = 2.0
STEPS = int(round(DURATION_S / DT_S))
CONE_DEG = 55.0
QUAD_I = np.diag([0.015, 0.015, 0.028])


def _sub(position, mass=1.58, inertia=QUAD_I):
    return SubUavSpec(
        position_m=tuple(float(v) for v in position),
        mass_kg=mass,
        inertia_kgm2=np.asarray(inertia).tolist(),
        thrust_min_n=0.0,
        thrust_max_n=40.0,
        joint_cone_deg=CONE_DEG,
        motor_time_constant_s=0.0,
    )


def _ring(n, radius_m=0.5, z_m=0.0):
    a = 2.0 * np.pi * np.arange(n) / n
    return np.column_stack([radius_m * np.cos(a), radius_m * np.sin(a), np.full(n, z_m)])


def star3_model() -> PlatformModel:
    mp = PlatformSpec(mass_kg=1.5, inertia_kgm2=np.diag([0.03, 0.03, 0.05]).tolist())
    return PlatformModel.from_specs(mp, [_sub(w) for w in _ring(3)], gravity_mps2=9.81)


def hexagon_model() -> PlatformModel:
    """Six sub-UAVs, unequal masses (w_c != 0), joints 3 cm below the MP centre, an MP
    inertia with products of inertia and one sub-UAV with a non-diagonal inertia."""
    mp_I = np.array([[0.04, 0.004, -0.002], [0.004, 0.035, 0.001], [-0.002, 0.001, 0.06]])
    masses = [2.4, 1.58, 1.58, 1.2, 1.58, 1.58]
    inertias = [QUAD_I] * 6
    inertias[2] = np.array([[0.016, 0.001, 0.0], [0.001, 0.014, -0.0005], [0.0, -0.0005, 0.027]])
    subs = [
        _sub(w, m, inertia)
        for w, m, inertia in zip(_ring(6, z_m=0.03), masses, inertias, strict=True)
    ]
    mp = PlatformSpec(mass_kg=1.5, inertia_kgm2=mp_I.tolist())
    return PlatformModel.from_specs(mp, subs, gravity_mps2=9.81)


def _balanced_hover_thrusts(model: PlatformModel) -> np.ndarray:
    """Vertical thrusts (MP frame) carrying m_t g with no torque about the system COM."""
    l = model.arm_m
    A = np.vstack([np.ones(model.n), l[:, 0], l[:, 1]])
    b = np.array([model.hover_thrust_total_n, 0.0, 0.0])
    return np.linalg.lstsq(A, b, rcond=None)[0]


def _attitude_error_rad(Ra, Rb) -> float:
    return float(np.linalg.norm(log_so3(Ra.T @ Rb)))


class OpenLoopInputs:
    """Thrusts and body torques as functions of time only (identical for both engines).

    Sub-UAV i gets a torque A_i cos(W_i t) about its tangential axis (in its body frame,
    which starts aligned with the MP's). Free, it tilts by th_i(t) = A_i/(I W_i^2)(1 - cos W_i t)
    (peak 2 A_i/(I W_i^2)); A_i < 0 tilts its thrust outwards, which keeps the open-loop
    platform from diverging. Thrusts are hover / cos(th_i) (so the vertical load stays
    roughly balanced) times a small sinusoid, plus small radial and yaw torques whose
    yaw moments cancel across sub-UAVs.
    """

    def __init__(self, model, amp_nm, omega_radps, thrust_var_n, radial_nm, yaw_nm):
        self.model = model
        n = model.n
        a = 2.0 * np.pi * np.arange(n) / n
        self.tang = np.column_stack([-np.sin(a), np.cos(a), np.zeros(n)])
        self.rad = np.column_stack([np.cos(a), np.sin(a), np.zeros(n)])
        self.amp = np.asarray(amp_nm, dtype=float)
        self.w = np.asarray(omega_radps, dtype=float)
        self.tvar = np.asarray(thrust_var_n, dtype=float)
        self.radial = np.asarray(radial_nm, dtype=float)
        self.yaw = np.asarray(yaw_nm, dtype=float)
        self.hover = _balanced_hover_thrusts(model)
        self.inertia_tang = np.einsum("ni,nij,nj->n", self.tang, model.sub_inertia_kgm2, self.tang)
        self.phase = np.arange(n, dtype=float)

    def nominal_tilt_rad(self, t):
        return np.abs(self.amp) / (self.inertia_tang * self.w**2) * (1.0 - np.cos(self.w * t))

    def __call__(self, t):
        tilt = self.nominal_tilt_rad(t)
        f = np.array([0.7, 1.1, 0.5, 0.9, 1.3, 0.6])[: self.model.n]
        T = (self.hover + self.tvar * np.sin(2 * np.pi * f * t + self.phase)) / np.cos(tilt)
        tau = (
            (self.amp * np.cos(self.w * t))[:, None] * self.tang
            + (self.radial * np.sin(3.0 * t))[:, None] * self.rad
            + np.outer(self.yaw * np.sin(2.0 * t + self.phase), [0.0, 0.0, 1.0])
        )
        return T, tau


def _run_pair(model, plant, mjp, state, inputs, steps=STEPS, dt=DT_S):
    """Step both engines with identical ZOH inputs; return a dict of time series."""
    mjp.set_from_plant(plant, state)
    n = model.n
    log = {
        k: []
        for k in (
            "t",
            "pos_err",
            "att_err",
            "swing_ours",
            "swing_mj",
            "total_mj",
            "nefc",
            "contact_ours",
            "contact_mj",
            "R0_ours",
            "R0_mj",
            "w0_ours",
            "w0_mj",
        )
    }
    for k in range(steps):
        t = k * dt
        T, tau = inputs(t)
        assert np.all((T >= model.thrust_min_n) & (T <= model.thrust_max_n)), (t, T)
        # contact torques on the MP (world) at the state the step starts from
        mujoco.mj_forward(mjp.m, mjp.d)
        log["contact_mj"].append(mjp.contact_torque_on_mp_world().sum(axis=0))
        log["contact_ours"].append(state.R[0] @ plant.outputs(state).contact_torque_mp_nm.sum(0))
        state = plant.step(state, PlantInputs(T, tau, np.zeros(6)), dt)
        mjp.step(T, tau)
        log["t"].append(t + dt)
        log["pos_err"].append(np.linalg.norm(plant.mp_position_m(state) - mjp.mp_position_m()))
        log["att_err"].append(_attitude_error_rad(state.R[0], mjp.mp_attitude()))
        log["swing_ours"].append(plant.joint_angles_rad(state))
        log["swing_mj"].append(mjp.joint_swing_angles_rad())
        log["total_mj"].append(mjp.joint_total_angles_rad())
        log["nefc"].append(int(mjp.d.nefc))
        log["R0_ours"].append(state.R[0].copy())
        log["R0_mj"].append(mjp.mp_attitude())
        log["w0_ours"].append(state.x[6:9].copy())
        log["w0_mj"].append(mjp.mp_angular_velocity_body())
    out = {k: np.asarray(v) for k, v in log.items()}
    assert out["swing_ours"].shape[1] == n
    return out


# ---- test 1: joints inside their range ----------------------------------------------


def _star_case():
    model = star3_model()
    plant = FullPlant(model)  # the limit is never reached: k, c irrelevant
    state = plant.initial_state((0.0, 0.0, -1.0), np.eye(3))
    inputs = OpenLoopInputs(
        model,
        amp_nm=[-0.015, -0.012, -0.018],
        omega_radps=[2.5, 2.9, 2.2],
        thrust_var_n=[0.3, 0.2, 0.4],
        radial_nm=[0.004, -0.002, -0.002],
        yaw_nm=[0.001, 0.001, 0.001],
    )
    return model, plant, state, inputs


def _hexagon_case():
    model = hexagon_model()
    plant = FullPlant(model)
    R0 = exp_so3(np.array([0.08, -0.05, 0.3]))
    w0 = np.array([0.05, -0.04, 0.02])
    n = model.n
    rng = np.random.default_rng(7)
    R_sub = np.array([R0 @ exp_so3(rng.normal(scale=0.05, size=3)) for _ in range(n)])
    state = plant.initial_state(
        (1.0, -2.0, -3.0),
        R0,
        (0.4, -0.3, 0.1),
        w0,
        sub_attitudes=R_sub,
        thrust_n=_balanced_hover_thrusts(model),
    )
    # sub-UAV body rates: co-rotating with the MP plus a little of their own
    w_sub = np.array([R_sub[i].T @ R0 @ w0 for i in range(n)]) + rng.normal(scale=0.05, size=(n, 3))
    state.x[9 : 9 + 3 * n] = w_sub.ravel()
    inputs = OpenLoopInputs(
        model,
        amp_nm=[-0.016, -0.012, -0.014, -0.010, -0.015, -0.013],
        omega_radps=[2.5, 2.9, 2.2, 2.7, 2.4, 3.0],
        thrust_var_n=[0.3, 0.2, 0.4, 0.25, 0.35, 0.15],
        radial_nm=[0.002, -0.002, 0.002, -0.002, 0.002, -0.002],
        yaw_nm=[0.001, -0.001, 0.001, -0.001, 0.001, -0.001],
    )
    return model, plant, state, inputs


@pytest.mark.parametrize("case", ["star3", "hexagon6"])
def test_inside_range_matches_mujoco(case):
    model, plant, state, inputs = {"star3": _star_case, "hexagon6": _hexagon_case}[case]()
    if case == "hexagon6":
        assert np.linalg.norm(model.com_in_mp_m) > 0.01  # the COM offset is exercised
    mjp = MujocoPlatform(model, timestep_s=DT_S)
    log = _run_pair(model, plant, mjp, state, inputs)

    cone = np.radians(CONE_DEG)
    rel = np.max(log["swing_ours"], axis=0)
    mp_rot = max(_attitude_error_rad(log["R0_ours"][0], R) for R in log["R0_ours"])
    print(
        f"\n[{case}] max |dp_MP| = {log['pos_err'].max():.3e} m, "
        f"max attitude error = {log['att_err'].max():.3e} rad; max swing per sub-UAV "
        f"{np.round(np.degrees(rel), 1)} deg, MuJoCo total joint angle max "
        f"{np.degrees(log['total_mj'].max()):.1f} deg, MP rotated up to {mp_rot:.3f} rad"
    )
    # the scenario does what it claims: real tilts, inside the cone, no limit active
    assert rel.max() > np.radians(20.0) and rel.min() > np.radians(5.0)
    assert rel.max() < cone
    assert log["total_mj"].max() < cone  # MuJoCo's limit (total angle) not reached either
    assert log["nefc"].max() == 0
    assert np.abs(log["swing_ours"] - log["swing_mj"]).max() < 1e-6
    assert mp_rot > 0.02  # the MP's rotational dynamics (M_t) is exercised
    assert log["pos_err"].max() < 1e-3
    assert log["att_err"].max() < 1e-3
    # Measured ~1e-13: both are 4th-order integrations of the same equations. 1e-3 rad alone
    # would let a 1 % error in M_0 through (it gives 9e-5 rad on the hexagon; dropping the
    # w_c term of M_t gives 6.8e-3 rad), so also hold the agreement near round-off.
    assert log["pos_err"].max() < 1e-8
    assert log["att_err"].max() < 1e-8


# ---- test 2: a joint at its limit -------------------------------------------------------

LIMIT_SOLREF = "0.005 1"  # time constant 5 ms (>= 2 dt), critically damped
LIMIT_SOLIMP = "0.9 0.9 0.001 0.5 2"  # constant impedance d = 0.9
PUSH_NM = 0.08  # on sub-UAV 0 about its body -y (tilts it about the tangential axis)
PUSH_ON_S, PUSH_OFF_S = 0.1, 1.3


def _equivalent_spring_damper(mjp: MujocoPlatform, sub: int, axis_child, cone_rad):
    """k, c of a torsional spring-damper with the same force law as MuJoCo's soft limit.

    For one active scalar constraint MuJoCo's force is f = (a_ref - a0) / (A + R), with
    a_ref = -b v - k r (efc_KBIP), A = J M^-1 J^T and R = (1-d)/d * diagApprox (efc_R). The
    part from a_ref is a spring-damper with K = k/(A+R), C = b/(A+R); the rest, -a0/(A+R),
    cancels a fraction A/(A+R) (~0.91 here) of the free relative acceleration, which ours
    does not (so MuJoCo's static penetration is ~10x smaller; the impact dynamics match).
    Probed with the sub-UAV just past its cone about ``axis_child``.
    """
    d = mjp.d
    mujoco.mj_resetData(mjp.m, d)
    d.qpos[3] = 1.0
    qa = mjp.ball_qposadr[sub]
    q = np.empty(4)
    axis = np.asarray(axis_child, dtype=float) / np.linalg.norm(axis_child)
    mujoco.mju_axisAngle2Quat(q, axis, cone_rad + 1e-5)
    d.qpos[qa : qa + 4] = q
    mujoco.mj_forward(mjp.m, d)
    assert d.nefc == 1
    K, B = np.ravel(d.efc_KBIP)[0], np.ravel(d.efc_KBIP)[1]
    M = np.zeros((mjp.m.nv, mjp.m.nv))
    mujoco.mj_fullM(mjp.m, d, M)
    J = np.ravel(d.efc_J)[: mjp.m.nv]  # dense Jacobian (nv is small)
    A = float(J @ np.linalg.solve(M, J))
    R = float(np.ravel(d.efc_R)[0])
    mujoco.mj_resetData(mjp.m, d)
    return K / (A + R), B / (A + R), A / (A + R)


class LimitInputs(OpenLoopInputs):
    """Star inputs with sub-UAV 0 pushed into its cone by a constant torque."""

    def __init__(self, model):
        super().__init__(
            model,
            amp_nm=[0.0, -0.008, -0.010],
            omega_radps=[2.5, 2.9, 2.2],
            thrust_var_n=[0.0, 0.0, 0.0],
            radial_nm=[0.0, 0.0, 0.0],
            yaw_nm=[0.0, 0.0, 0.0],
        )
        self.cone = np.radians(CONE_DEG)

    def nominal_tilt_rad(self, t):
        tilt = super().nominal_tilt_rad(t)
        s = max(0.0, min(t, PUSH_OFF_S) - PUSH_ON_S)
        tilt[0] = min(0.5 * PUSH_NM / self.inertia_tang[0] * s * s, self.cone)
        return tilt

    def __call__(self, t):
        T, tau = super().__call__(t)
        if PUSH_ON_S <= t < PUSH_OFF_S:
            tau[0] = -PUSH_NM * self.tang[0]  # tang[0] = +y: tilts thrust outwards
        return T, tau


# (solref, solimp, bound on |dp_MP| in m, bound on the attitude error in rad). Bounds are
# ~2.3x the values measured with MuJoCo 3.x/4.0 (printed by the test): 1.07e-2 m and
# 4.3e-3 rad for the first setting, 2.4e-4 m and 3.4e-4 rad for the second. Halving both
# engines' step to 0.5 ms changes the first to 1.06e-2 m / 4.28e-3 rad: the disagreement is
# the contact models', not integration error. It shrinks with 1 - d, as expected, since the
# term of MuJoCo's force law that ours lacks cancels a fraction A/(A+R) of the free
# acceleration (0.914 at d = 0.9, 0.992 at d = 0.99).
LIMIT_CASES = {
    "solref0.005_d0.9": ("0.005 1", "0.9 0.9 0.001 0.5 2", 0.025, 0.010),
    "solref0.002_d0.99": ("0.002 1", "0.99 0.99 0.001 0.5 2", 6e-4, 8e-4),
}


@pytest.mark.parametrize("case", list(LIMIT_CASES))
def test_joint_at_limit_comparable_to_mujoco(case):
    solref, solimp, pos_bound_m, att_bound_rad = LIMIT_CASES[case]
    model = star3_model()
    cone = np.radians(CONE_DEG)
    mjp = MujocoPlatform(model, timestep_s=DT_S, limit_solref=solref, limit_solimp=solimp)
    k, c, absorbed = _equivalent_spring_damper(mjp, 0, [0.0, -1.0, 0.0], cone)
    plant = FullPlant(model, joint_limit_stiffness_nm_per_rad=k, joint_limit_damping_nms_per_rad=c)
    state = plant.initial_state((0.0, 0.0, -1.0), np.eye(3))
    log = _run_pair(model, plant, mjp, state, LimitInputs(model))

    imp_ours = log["contact_ours"].sum(axis=0) * DT_S
    imp_mj = log["contact_mj"].sum(axis=0) * DT_S
    in_contact = np.nonzero(np.linalg.norm(log["contact_ours"], axis=1) > 0)[0]
    i_pre = in_contact[0] - 1  # last sample before the first contact
    t_first = log["t"][i_pre]
    pen_ours = np.degrees(log["swing_ours"][:, 0].max() - cone)
    pen_mj = np.degrees(log["total_mj"][:, 0].max() - cone)
    i_off = int(round(PUSH_OFF_S / DT_S))  # the push ends
    push_dir = np.array([0.0, -1.0, 0.0])  # world direction of the push on sub-UAV 0

    def w_world(engine, i):
        return log[f"R0_{engine}"][i] @ log[f"w0_{engine}"][i]

    dw_ours = (w_world("ours", i_off) - w_world("ours", i_pre)) @ push_dir
    dw_mj = (w_world("mj", i_off) - w_world("mj", i_pre)) @ push_dir
    rot_ours = log_so3(log["R0_ours"][-1])
    rot_mj = log_so3(log["R0_mj"][-1])
    print(
        f"\n[limit {case}] MuJoCo solref {solref!r}, solimp {solimp!r} -> ours k = {k:.1f} "
        f"N m/rad, c = {c:.3f} N m s/rad (MuJoCo also cancels {absorbed:.3f} of the free "
        f"acceleration)\n"
        f"  first contact at t = {t_first:.3f} s; max penetration ours {pen_ours:.4f} deg, "
        f"MuJoCo {pen_mj:.4f} deg\n"
        f"  max |dp_MP| = {log['pos_err'].max():.3e} m (until the push ends "
        f"{log['pos_err'][:i_off].max():.3e}), max attitude error = "
        f"{log['att_err'].max():.3e} rad (until the push ends {log['att_err'][:i_off].max():.3e})\n"
        f"  contact impulse on the MP (world, N m s): ours {np.round(imp_ours, 5)}, "
        f"MuJoCo {np.round(imp_mj, 5)}\n"
        f"  MP spin-up along the push from first contact to the push's end: ours {dw_ours:.4f}, "
        f"MuJoCo {dw_mj:.4f} rad/s; MP rotation vector at 2 s: ours {np.round(rot_ours, 4)}, "
        f"MuJoCo {np.round(rot_mj, 4)}; before contact "
        f"|rot| = {np.linalg.norm(log_so3(log['R0_ours'][i_pre])):.1e} rad"
    )
    # the limit really was hit and held, in both engines, and only by sub-UAV 0
    assert 0.5 < t_first < 0.9
    assert len(in_contact) > 400
    assert np.max(log["nefc"]) == 1
    assert np.max(log["swing_ours"][:, 1:]) < cone and np.max(log["total_mj"][:, 1:]) < cone
    # MuJoCo's total angle is the swing (no twist to speak of), so both limit the same angle
    assert np.abs(log["total_mj"][:, 0] - log["swing_mj"][:, 0]).max() < np.radians(0.1)
    # angular-momentum transfer: the contact passes the push to the MP in both engines, in
    # the same direction (world -y) and with nearly the same impulse ...
    assert imp_ours @ push_dir > 0.05 and imp_mj @ push_dir > 0.05
    assert np.linalg.norm(imp_ours - imp_mj) < 0.02 * np.linalg.norm(imp_mj)
    # ... so the MP, at rest about that axis before, spins up the same way in both
    assert np.linalg.norm(log_so3(log["R0_ours"][i_pre])) < 1e-3
    assert dw_ours > 0.02 and dw_mj > 0.02
    assert dw_ours == pytest.approx(dw_mj, rel=0.1)
    assert rot_ours @ push_dir > 0.05 and rot_mj @ push_dir > 0.05
    # the trajectories agree to a bound well below the contact's effect on the MP (~0.09 rad)
    assert log["pos_err"].max() < pos_bound_m
    assert log["att_err"].max() < att_bound_rad
