"""Platform model (eqs. 1-5), the wrench set U (eq. 6) and the allocation (eq. 7)."""

import numpy as np
import pytest
from conftest import make_model, star_joints
from hypothesis import given, settings
from hypothesis import strategies as st

from iap.allocation.min_norm import MinNormAllocator
from iap.errors import ModelError
from iap.model.wrench_set import WrenchBounds
from iap.so3 import E3, exp_so3


def point_mass_inertia_about_com(model) -> np.ndarray:
    """Independent route: parallel-axis theorem, sum m (|r|^2 I - r r^T) about the COM."""
    masses = np.concatenate([[model.mp_mass_kg], model.sub_mass_kg])
    pts = np.vstack([np.zeros(3), model.joint_in_mp_m])
    com = (masses[:, None] * pts).sum(0) / masses.sum()
    J = model.mp_inertia_kgm2 + model.mp_mass_kg * (com @ com * np.eye(3) - np.outer(com, com))
    for m, r in zip(model.sub_mass_kg, model.joint_in_mp_m - com, strict=True):
        J = J + m * (r @ r * np.eye(3) - np.outer(r, r))
    return J


joints = st.lists(st.tuples(*[st.floats(-1.0, 1.0)] * 3), min_size=3, max_size=8)


@settings(max_examples=100, deadline=None)
@given(joints, st.data())
def test_inertia_matches_point_masses(js, data):
    masses = data.draw(st.lists(st.floats(0.2, 3.0), min_size=len(js), max_size=len(js)))
    try:
        model = make_model(js, masses)
    except ModelError:
        return  # collinear draw
    np.testing.assert_allclose(
        model.inertia_total_kgm2, point_mass_inertia_about_com(model), atol=1e-12
    )
    np.testing.assert_allclose(
        model.com_in_mp_m * model.mass_total_kg,
        (model.sub_mass_kg[:, None] * model.joint_in_mp_m).sum(0),
    )


def test_paper_masses(star3):
    assert star3.mass_total_kg == pytest.approx(6.24)  # Table 1
    np.testing.assert_allclose(star3.com_in_mp_m, 0.0, atol=1e-15)


def test_rank_of_B_and_pseudo_inverse(skewed4):
    B = skewed4.allocation_matrix
    assert B.shape == (6, 12) and np.linalg.matrix_rank(B) == 6
    np.testing.assert_allclose(B @ skewed4.allocation_pinv, np.eye(6), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.tuples(*[st.floats(-100, 100)] * 6))
def test_allocation_reproduces_wrench(u):
    model = make_model(star_joints(5, 0.6))
    alloc = MinNormAllocator(model)
    f = alloc.forces(np.array(u))
    np.testing.assert_allclose(model.allocation_matrix @ f.ravel(), u, atol=1e-9)


def test_allocation_is_minimum_norm(skewed4):
    """Any other solution f + null(B) is longer."""
    u = np.array([1.0, -2.0, -60.0, 0.5, -0.3, 0.2])
    f = MinNormAllocator(skewed4).forces(u).ravel()
    _, _, Vt = np.linalg.svd(skewed4.allocation_matrix)
    for z in Vt[6:]:
        assert np.linalg.norm(f + 0.1 * z) > np.linalg.norm(f)


def test_allocation_attitudes_reproduce_thrust_vectors(star3):
    R0 = exp_so3([0.2, -0.1, 0.7])
    a = MinNormAllocator(star3).allocate(np.array([3.0, -2.0, -58.0, 0.4, -0.2, 0.1]), R0)
    for i in range(3):
        f_world = -a.thrust_n[i] * a.attitude_cmd[i] @ E3  # thrust along -R_i e3
        np.testing.assert_allclose(f_world, R0 @ a.force_body_n[i], atol=1e-9)
    assert not a.outside_cone.any() and not a.outside_thrust_range.any()


def test_allocation_flags_cone_and_thrust_range(star3):
    hover = np.array([0, 0, -star3.hover_thrust_total_n, 0, 0, 0])
    big_side = hover + np.array([120.0, 0, 0, 0, 0, 0])  # atan(40 / 20.4) = 63 deg
    a = MinNormAllocator(star3).allocate(big_side, np.eye(3))
    assert a.outside_cone.any()
    a = MinNormAllocator(star3).allocate(np.zeros(6), np.eye(3))
    assert a.outside_thrust_range.all()  # 0 N is below thrust_min


def test_collinear_joints_rejected():
    with pytest.raises(ModelError, match="non-collinear"):
        make_model([(0, 0, 0), (0.5, 0, 0), (1.0, 0, 0)])


@pytest.mark.parametrize("frame", ["world", "body"])
def test_wrench_projection_lands_in_U_and_is_idempotent(frame):
    b = WrenchBounds(6.0, 20.0, 20.0, 61.2, frame)
    rng = np.random.default_rng(1)
    for _ in range(200):
        R0 = exp_so3(rng.normal(size=3) * 0.5)
        u = rng.normal(size=6) * 50 + b.hover_wrench_body(R0)
        p = b.project(u, R0)
        assert b.violation(p, R0) < 1e-9
        np.testing.assert_allclose(b.project(p, R0), p, atol=1e-9)
        if b.violation(u, R0) == 0:
            np.testing.assert_allclose(p, u)


def test_world_frame_bound_is_centred_on_hover():
    b = WrenchBounds(6.0, 20.0, 20.0, 61.2, "world")
    R0 = exp_so3([0.5, 0.0, 0.0])
    hover = b.hover_wrench_body(R0)
    assert b.violation(hover, R0) == 0.0
    np.testing.assert_allclose(R0 @ hover[:3], [0, 0, -61.2], atol=1e-12)
    # the same body-frame wrench read in the body frame violates the horizontal bound
    # (PAPER-NOTES: the prototype's target tilt is infeasible in the body reading)
    tilted = np.concatenate([R0.T @ [0, 0, -61.2], np.zeros(3)])
    assert WrenchBounds(6.0, 20.0, 20.0, 61.2, "body").violation(tilted, R0) > 9.0
