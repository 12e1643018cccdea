"""The `lqr` baseline: its gains are the Riccati solutions, it flies, its output is in U."""

import numpy as np
import pytest
import scipy.linalg
from scipy.signal import cont2discrete
from scipy.spatial.transform import Rotation

from iap.analysis.metrics import position_error_m, trajectory_attitude_error_deg
from iap.control.base import PlatformState
from iap.control.registry import CONTROLLER_KINDS, make_controller
from iap.errors import ScenarioError
from iap.model.platform import PlatformModel
from iap.model.wrench_set import WrenchBounds
from iap.reference import Constant, Reference, reference_from_scenario
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.loop import Simulation
from iap.so3 import E3, matrix_from_rotvec


def _controller(**overrides):
    sc = with_overrides(load_scenario("paper-flight"), **({"controller.kind": "lqr"} | overrides))
    model = PlatformModel.from_scenario(sc)
    bounds = WrenchBounds.from_limits(sc.limits, model.mass_total_kg, model.gravity_mps2)
    target = reference_from_scenario(sc, model.com_in_mp_m)
    return make_controller("lqr", sc, model, bounds, target), sc, model, bounds


def _independent_problem(sc, model):
    """A, B, Q, R written out per state, not through iap.control.lqr."""
    s, m, J = sc.controller.lqr, model.mass_total_kg, model.inertia_total_kgm2
    A, B = np.zeros((12, 12)), np.zeros((12, 6))
    for i in range(3):
        A[i, 3 + i] = 1.0  # dp_e/dt = v_e
        A[6 + i, 9 + i] = 1.0  # de_R/dt = e_w (linearised)
        B[3 + i, i] = 1.0 / m  # m_t dv_e/dt = dF
    B[9:, 3:] = np.linalg.inv(J)  # M_t de_w/dt = dtau
    q = [s.position_weight_per_m2] * 3 + [s.velocity_weight_s2_per_m2] * 3
    q += [s.attitude_weight_per_rad2] * 3 + [s.rate_weight_s2_per_rad2] * 3
    r = [s.force_weight_per_n2] * 3 + [s.torque_weight_per_n2m2] * 3
    return A, B, np.diag(q), np.diag(r)


def test_lqr_is_registered_with_its_table():
    assert "lqr" in CONTROLLER_KINDS
    sc = load_scenario("paper-flight")
    assert sc.controller.lqr.design == "discrete"  # a table with defaults, always there
    with pytest.raises(ScenarioError, match="controller.lqr.design"):
        with_overrides(sc, **{"controller.lqr.design": "magic"})
    with pytest.raises(ScenarioError, match="controller.lqr.force_weight_per_n2"):
        with_overrides(sc, **{"controller.lqr.force_weight_per_n2": 0.0})


def test_continuous_gain_is_the_care_solution():
    ctrl, sc, model, _ = _controller(**{"controller.lqr.design": "continuous"})
    A, B, Q, R = _independent_problem(sc, model)
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    np.testing.assert_allclose(ctrl.gain, np.linalg.inv(R) @ B.T @ P, rtol=1e-9, atol=1e-9)
    assert np.linalg.eigvals(A - B @ ctrl.gain).real.max() < 0.0


def test_discrete_gain_is_the_dare_solution_at_the_outer_rate():
    ctrl, sc, model, _ = _controller(**{"controller.rate_hz": 100.0})
    A, B, Q, R = _independent_problem(sc, model)
    dt = 0.01
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(12), np.zeros((12, 6))), dt, method="zoh")
    P = scipy.linalg.solve_discrete_are(Ad, Bd, Q * dt, R * dt)
    K = np.linalg.solve(R * dt + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    np.testing.assert_allclose(ctrl.gain, K, rtol=1e-7, atol=1e-9)
    assert np.abs(np.linalg.eigvals(Ad - Bd @ ctrl.gain)).max() < 1.0


def test_zero_error_gives_the_inverse_dynamics_of_eqs_1_2():
    """At the reference, the wrench makes dv0/dt = a_d and dw0/dt = dw_d (feed-forward)."""
    ctrl, _, model, _ = _controller()
    R = matrix_from_rotvec((0.1, -0.2, 0.05))
    w = np.array([0.1, 0.05, -0.2])
    ref = Reference(
        p_m=np.array([1.0, 2.0, -3.0]),
        R=R,
        v_mps=np.array([0.3, 0.0, -0.1]),
        a_mps2=np.array([0.2, -0.1, 0.05]),
        w_radps=w,
        dw_radps2=np.array([0.05, -0.02, 0.01]),
    )
    out = ctrl.compute(PlatformState(0.0, ref.p_m, ref.v_mps, R, w), Constant(ref))
    m, J, g = model.mass_total_kg, model.inertia_total_kgm2, model.gravity_mps2
    F0, tau0 = out.u0_body[:3], out.u0_body[3:]
    np.testing.assert_allclose(g * E3 + R @ F0 / m, ref.a_mps2, atol=1e-12)  # eq. (1)
    np.testing.assert_allclose(np.linalg.solve(J, tau0 - np.cross(w, J @ w)), ref.dw_radps2)


def test_small_error_closed_loop_converges_inside_u():
    sc = load_scenario("paper-flight")
    tgt = sc.target
    R0 = (
        matrix_from_rotvec(tgt.attitude_rotvec_rad)
        @ Rotation.from_rotvec([0.0, np.radians(5.0), 0.0]).as_matrix()
    )
    sc = with_overrides(
        sc,
        **{
            "controller.kind": "lqr",
            "duration_s": 6.0,
            "initial.position_m": tuple(np.add(tgt.position_m, (0.5, -0.3, 0.2))),
            "initial.attitude_rotvec_rad": tuple(Rotation.from_matrix(R0).as_rotvec()),
        },
    )
    tr = Simulation(sc).run().trajectory
    pos, att = position_error_m(tr), trajectory_attitude_error_deg(tr)
    assert pos[0] > 0.6 and att[0] > 4.9
    assert pos[-1] < 0.01 and att[-1] < 0.1
    assert pos.max() < pos[0] + 0.05  # no excursion away from the target
    assert tr["u_unclipped_excess_max"].max() < 0.0  # small errors: never clipped


def test_output_is_always_inside_u():
    """Random states, up to 15 m and a full turn away: the wrench is in U, and the law's
    own wrench is often not (so it is the projection that keeps it in U)."""
    ctrl, _, _, bounds = _controller()
    rng = np.random.default_rng(12)
    ref = Reference(p_m=np.array([-10.0, -8.0, -2.0]), R=matrix_from_rotvec((-0.35, -0.35, 0.0)))
    outside = 0
    for _ in range(300):
        R = Rotation.random(random_state=rng).as_matrix()
        s = PlatformState(
            0.0, rng.uniform(-15, 15, 3), rng.uniform(-4, 4, 3), R, rng.uniform(-3, 3, 3)
        )
        out = ctrl.compute(s, Constant(ref))
        assert bounds.violation(out.u0_body, R) < 1e-9
        outside += bounds.violation(out.u0_unclipped_body, R) > 1e-6
    assert outside > 250


def test_projection_is_what_keeps_a_large_error_in_u():
    """From the paper's 13 m start the law asks for ~100 N; the output is its projection
    (this fails if the projection is removed), and a wrench inside U is left alone."""
    ctrl, _, _, bounds = _controller()
    ref = Reference(p_m=np.array([-10.0, -8.0, -2.0]), R=np.eye(3))
    far = PlatformState(0.0, np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3))
    out = ctrl.compute(far, Constant(ref))
    assert bounds.violation(out.u0_unclipped_body, np.eye(3)) > 50.0
    assert bounds.violation(out.u0_body, np.eye(3)) == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(out.u0_body, bounds.project(out.u0_unclipped_body, np.eye(3)))
    near = PlatformState(0.0, ref.p_m + 0.01, np.zeros(3), np.eye(3), np.zeros(3))
    out = ctrl.compute(near, Constant(ref))
    np.testing.assert_array_equal(out.u0_body, out.u0_unclipped_body)
