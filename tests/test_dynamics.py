"""The full simulator: invariants, order of accuracy, SO(3), actuators, joint limits."""

import numpy as np
import pytest
from conftest import make_model, star_joints

from iap.control.sub_uav_attitude import SubUavAttitudeController
from iap.dynamics.disturbance import DisturbanceModel
from iap.dynamics.full_plant import FullPlant, PlantInputs
from iap.scenario.schema import Disturbance
from iap.so3 import attitude_error_angle_rad, exp_so3, orthonormality_error

ASYM = [(0.5, 0.1, 0.0), (-0.3, 0.45, 0.05), (-0.2, -0.5, -0.02), (0.1, -0.1, 0.1)]


def free_tumbling(relative_rate_radps=0.02, gravity=0.0):
    """Thrust and gravity off; the MP tumbles and the sub-UAVs turn with it, each with a
    small rate of its own relative to the MP (inside their cones unless that is large)."""
    model = make_model(ASYM, [1.58, 1.2, 2.0, 0.9], gravity_mps2=gravity, thrust_min_n=0.0)
    plant = FullPlant(model)
    s = plant.initial_state(
        (1.0, 2.0, 3.0),
        exp_so3([0.3, 0.2, 0.1]),
        (0.2, -0.1, 0.3),
        (0.3, -0.5, 0.8),
        thrust_n=np.zeros(model.n),
    )
    rel = relative_rate_radps * np.random.default_rng(0).normal(size=(model.n, 3))
    for i in range(model.n):  # same world rate as the MP, plus a relative one
        s.x[9 + 3 * i : 12 + 3 * i] = s.R[i + 1].T @ s.R[0] @ s.x[6:9] + rel[i]
    idle = PlantInputs(np.zeros(model.n), np.zeros((model.n, 3)))
    return plant, s, idle


def test_energy_and_angular_momentum_conserved_without_thrust_and_gravity():
    plant, s, idle = free_tumbling()
    E0, H0 = plant.kinetic_energy_j(s), plant.angular_momentum_world(s)
    for _ in range(100):  # 10 s
        s = plant.advance(s, idle, 1e-3, 100)
        assert plant.joint_angles_rad(s).max() < np.radians(50)  # no contact: conservative
    assert abs(plant.kinetic_energy_j(s) / E0 - 1) < 1e-8
    assert np.linalg.norm(plant.angular_momentum_world(s) - H0) / np.linalg.norm(H0) < 1e-8


def test_joint_limit_contact_is_internal_and_dissipative():
    """At the cone limit the joint passes torque: momentum is kept, energy is lost."""
    plant, s, idle = free_tumbling(relative_rate_radps=2.0)
    E0, H0 = plant.kinetic_energy_j(s), plant.angular_momentum_world(s)
    hit = False
    for _ in range(200):
        s = plant.advance(s, idle, 1e-3, 10)
        hit |= bool(np.any(plant.contact_torque_on_sub_mp_frame(s)))
    assert hit
    assert plant.kinetic_energy_j(s) < E0
    assert np.linalg.norm(plant.angular_momentum_world(s) - H0) / np.linalg.norm(H0) < 1e-8


@pytest.mark.slow
def test_rotations_stay_on_so3_for_one_hour():
    plant, s, idle = free_tumbling()
    s = plant.advance(s, idle, 1e-3, 3_600_000)  # 1 h at the default 1 ms step
    assert max(orthonormality_error(R) for R in s.R) < 1e-9
    assert all(np.linalg.det(R) > 0 for R in s.R)


def test_integrator_is_fourth_order():
    """Halving the step divides the error by ~16 (RKMK4), against a fine reference."""
    plant, s0, idle = free_tumbling()
    ref = plant.advance(s0, idle, 1e-4, 10_000)  # 1 s

    def err(dt):
        s = plant.advance(s0, idle, dt, int(round(1.0 / dt)))
        return max(np.abs(s.R - ref.R).max(), np.abs(s.x - ref.x).max())

    e1, e2 = err(0.04), err(0.02)
    assert 12.0 < e1 / e2 < 20.0


def test_hover_is_an_equilibrium():
    model = make_model(star_joints(3), gravity_mps2=9.81)
    plant = FullPlant(model)
    T = np.full(3, model.hover_thrust_total_n / 3)
    s = plant.initial_state((0, 0, -5), np.eye(3), thrust_n=T)
    s = plant.advance(s, PlantInputs(T, np.zeros((3, 3))), 1e-3, 5000)
    np.testing.assert_allclose(plant.mp_position_m(s), [0, 0, -5], atol=1e-9)
    np.testing.assert_allclose(plant.outputs(s).wrench_applied_body[2], -model.hover_thrust_total_n)


def test_thrust_lag_and_saturation():
    model = make_model(star_joints(3), gravity_mps2=0.0, thrust_max_n=30.0, tau_s=0.05)
    plant = FullPlant(model)
    s = plant.initial_state((0, 0, 0), np.eye(3), thrust_n=np.zeros(3))
    cmd = np.array([10.0, 50.0, -5.0])  # the last two saturate at 30 and 0.5 N
    s = plant.advance(s, PlantInputs(cmd, np.zeros((3, 3))), 1e-3, 50)  # one time constant
    T = plant.unpack(s.x)[4]
    np.testing.assert_allclose(T, np.array([10.0, 30.0, 0.5]) * (1 - np.exp(-1)), rtol=1e-6)


def test_sub_uav_attitude_loop_converges_exponentially():
    model = make_model(star_joints(3), gravity_mps2=0.0, thrust_min_n=0.0)
    plant = FullPlant(model)
    ctl = SubUavAttitudeController(model.sub_inertia_kgm2, model.sub_torque_max_nm, 25.0, 0.9)
    s = plant.initial_state((0, 0, 0), np.eye(3), thrust_n=np.zeros(3))
    R_d = np.array(
        [exp_so3([0.3, -0.2, 0.4]), exp_so3([-0.4, 0.1, -1.0]), exp_so3([0.0, 0.5, 2.0])]
    )
    errs = []
    for k in range(400):  # 250 Hz for 1.6 s
        if k % 50 == 0:
            errs.append(
                max(attitude_error_angle_rad(a, b) for a, b in zip(s.R[1:], R_d, strict=True))
            )
        tau = ctl.torque(s.R[1:], plant.unpack(s.x)[3], R_d)
        s = plant.advance(s, PlantInputs(np.zeros(3), tau), 1e-3, 4)
    assert errs[-1] < 1e-4 * errs[0]
    above_noise = [e for e in errs if e > 1e-7]  # arccos resolves ~1e-8 rad
    assert all(b < a for a, b in zip(above_noise, above_noise[1:], strict=False)), errs


def test_disturbance_is_seeded_and_bounded_by_its_parts():
    cfg = Disturbance(
        force_constant_n=(1.0, 0.0, 0.0),
        force_random_walk_n_per_sqrt_s=0.5,
        gust_rate_per_s=0.5,
        gust_force_peak_n=3.0,
        gust_duration_s=1.0,
    )

    def series(seed):
        d = DisturbanceModel(cfg, 20.0, seed)
        return np.array([d.step(k * 1e-3, 1e-3) for k in range(20_000)])

    a, b, c = series(1), series(1), series(2)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert np.mean(a[:, 0]) == pytest.approx(1.0, abs=1.0)
    assert np.all(np.abs(a[:, 3:]) == 0.0)  # no torque configured
