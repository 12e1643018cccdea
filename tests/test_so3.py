"""SO(3) tools: exp/log round trips near 0 and near pi, errors, quaternions."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from iap import so3

# Compile (or load) the numba kernels behind the quaternion and minimal-rotation
# conversions before hypothesis times its examples (200 ms deadline each).
so3.quats_wxyz_from_matrices(np.eye(3)[None])
so3.rotations_minimal_from_e3(so3.E3[None])

unit = st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 1e-3)


def _axis(v):
    v = np.array(v)
    return v / np.linalg.norm(v)


@settings(max_examples=300)
@given(unit, st.floats(0.0, 1e-3))
def test_exp_log_round_trip_near_identity(v, angle):
    phi = _axis(v) * angle
    R = so3.exp_so3(phi)
    assert so3.orthonormality_error(R) < 1e-15
    np.testing.assert_allclose(so3.log_so3(R), phi, atol=1e-15, rtol=1e-12)


@settings(max_examples=300)
@given(unit, st.floats(np.pi - 1e-2, np.pi - 1e-9))
def test_exp_log_round_trip_near_pi(v, angle):
    phi = _axis(v) * angle
    R = so3.exp_so3(phi)
    back = so3.log_so3(R)
    # log is unique below pi; compare rotations and the vector itself
    np.testing.assert_allclose(so3.exp_so3(back), R, atol=1e-12)
    np.testing.assert_allclose(back, phi, atol=1e-6)


@given(unit, st.floats(0.0, np.pi))
def test_log_exp_round_trip_all_angles(v, angle):
    R = so3.exp_so3(_axis(v) * angle)
    np.testing.assert_allclose(so3.exp_so3(so3.log_so3(R)), R, atol=1e-12)


def test_log_at_exactly_pi():
    for axis in np.eye(3):
        R = so3.exp_so3(np.pi * axis)
        phi = so3.log_so3(R)
        assert abs(np.linalg.norm(phi) - np.pi) < 1e-12
        np.testing.assert_allclose(so3.exp_so3(phi), R, atol=1e-12)


@given(st.tuples(*[st.floats(-10, 10)] * 3), st.tuples(*[st.floats(-10, 10)] * 3))
def test_hat_is_cross_product_and_vee_inverts_it(a, b):
    a, b = np.array(a), np.array(b)
    np.testing.assert_allclose(so3.hat(a) @ b, np.cross(a, b), atol=1e-12)
    np.testing.assert_allclose(so3.vee(so3.hat(a)), a)


@given(unit, st.floats(0.0, np.pi / 2 - 1e-3))
def test_attitude_error_is_sine_of_angle_about_the_axis(v, angle):
    """e_R of section 3.2.1 for R = R_d exp(angle a^) is sin(angle) a (body frame)."""
    R_d = so3.exp_so3([0.3, -0.2, 1.0])
    a = _axis(v)
    R = R_d @ so3.exp_so3(angle * a)
    np.testing.assert_allclose(so3.attitude_error(R, R_d), np.sin(angle) * a, atol=1e-12)
    assert abs(so3.attitude_error_angle_rad(R, R_d) - angle) < 1e-7


@given(unit, st.floats(0.0, np.pi))
def test_quaternion_round_trip_scalar_first(v, angle):
    R = so3.exp_so3(_axis(v) * angle)
    q = so3.quat_wxyz_from_matrix(R)
    assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
    assert abs(q[0] - np.cos(angle / 2)) < 1e-9  # scalar first
    np.testing.assert_allclose(so3.matrix_from_quat_wxyz(q), R, atol=1e-12)
    np.testing.assert_allclose(so3.quat_wxyz_from_xyzw(so3.quat_xyzw_from_wxyz(q)), q)


@given(unit)
def test_minimal_rotation_maps_e3_without_twist(v):
    d = _axis(v)
    R = so3.rotation_minimal_from_e3(d)
    np.testing.assert_allclose(R @ so3.E3, d, atol=1e-12)
    # least angle: the rotation angle equals the angle between e3 and d
    angle = np.linalg.norm(so3.log_so3(R))
    assert abs(angle - np.arccos(np.clip(d[2], -1, 1))) < 1e-7


def test_batched_minimal_rotations_are_rodrigues_of_the_axis_angle():
    """The compiled batch (the allocation's sub-UAV attitudes) against exp_so3 of the
    axis-angle it stands for, including d = e3 and d = -e3."""
    rng = np.random.default_rng(7)
    d = rng.normal(size=(500, 3))
    d = np.concatenate([d / np.linalg.norm(d, axis=1, keepdims=True), [so3.E3, -so3.E3]])
    R = so3.rotations_minimal_from_e3(d)
    for di, Ri in zip(d, R, strict=True):
        axis = np.cross(so3.E3, di)
        s = np.linalg.norm(axis)
        if s < 1e-12:
            expected = np.eye(3) if di[2] > 0 else np.diag([1.0, -1.0, -1.0])
        else:
            expected = so3.exp_so3(axis / s * np.arctan2(s, di[2]))
        np.testing.assert_allclose(Ri, expected, atol=1e-14)


def _same_bits(a, b) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


def test_batched_quaternions_are_the_single_ones_bit_for_bit():
    """The log converts its attitudes in one call (iap.sim.columns)."""
    rng = np.random.default_rng(5)
    for k in range(200):
        R = np.array([so3.exp_so3(rng.normal(size=3) * 1.5) for _ in range(1 + k % 8)])
        if k % 3 == 0:  # one off SO(3): converted on its own too
            R[-1] += 1e-6 * rng.normal(size=(3, 3))
        single = np.array([so3.quat_wxyz_from_matrix(Ri) for Ri in R])
        assert _same_bits(so3.quats_wxyz_from_matrices(R), single)


def test_compiled_quaternions_are_scipys_bit_for_bit():
    """The compiled conversion (iap.so3_kernels) is scipy's Markley arithmetic: on
    rotation matrices, including the branches near pi and the identity, every bit."""
    R = Rotation.random(5000, random_state=3).as_matrix()
    R = np.concatenate([R, [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0])]])
    R = np.concatenate([R, [so3.exp_so3(np.array([0.3, -0.2, np.pi - 1e-9]))]])
    q = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]
    assert _same_bits(so3.quats_wxyz_from_matrices(R), np.where(q[:, :1] >= 0, q, -q))


def test_cross_is_numpys_bit_for_bit():
    rng = np.random.default_rng(6)
    for shape in [(3,), (6, 3), (2, 4, 3)]:
        a, b = rng.normal(size=shape), rng.normal(size=shape)
        assert _same_bits(so3.cross(a, b), np.cross(a, b))
    assert _same_bits(so3.cross(so3.E3, np.array([0.0, -0.0, 1.0])), np.cross(so3.E3, [0, -0.0, 1]))
