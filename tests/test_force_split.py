"""The disturbance force in a thrust-to-mass error, a world-fixed and a body-fixed part
(iap.control.force_split): which part a force is learnt into once the MP turns and its
force changes, the prediction at a planned attitude, and the sum's first-order
response at a fixed one."""

from __future__ import annotations

import math

import numpy as np
import pytest

from iap.control.actuator_lag import ActuatorLag
from iap.control.base import HoverTrim, PlatformState
from iap.control.disturbance_observer import WrenchEstimator
from iap.control.force_split import ForceSplitFilter
from iap.so3 import E3, matrix_from_rotvec

T, TAU = 0.02, 0.3
WEIGHT_N = 60.0


def _filter() -> ForceSplitFilter:
    return ForceSplitFilter(T, TAU, noise_n=0.5, prior_n=2.0, gain_prior=0.15, weight_n=WEIGHT_N)


def _force(t: float) -> np.ndarray:
    """A hover force that speeds up and brakes sideways and climbs and sinks (with a
    constant vertical force the gain error along gravity and a world-fixed vertical
    force would look the same)."""
    return np.array(
        [8.0 * math.sin(0.7 * t), 5.0 * math.cos(0.45 * t), -WEIGHT_N + 6 * math.sin(0.3 * t)]
    )


def _turning(t: float) -> np.ndarray:
    """An attitude that keeps turning about a changing axis (yaw, and a tilt that comes
    and goes): about one fixed axis a force's component along it would not tell the
    parts apart."""
    return matrix_from_rotvec([0.0, 0.0, 0.8 * t]) @ matrix_from_rotvec([0.6 * math.sin(t), 0, 0])


@pytest.mark.parametrize("part", ["world", "body", "gamma"])
def test_each_part_is_learnt_apart_while_the_mp_turns_and_its_force_changes(part):
    f = _filter()
    d, gamma = np.array([1.5, -2.0, 0.7]), -0.12
    f.reset(np.zeros(3), np.eye(3), _force(0.0))
    for k in range(1500):  # 30 s
        R, F = _turning(k * T), _force(k * T)
        z = {"world": d, "body": R @ d, "gamma": gamma * F}[part]
        f.update(z, R, F, T)
    world = d if part == "world" else np.zeros(3)
    body = d if part == "body" else np.zeros(3)
    # the world part along gravity and gamma share the little the vertical force varies:
    # they are learnt slowly, their sum (below) at once
    assert np.allclose(f.world_part[:2], world[:2], atol=0.1)
    assert np.allclose(f.body_part, body, atol=0.1)
    assert f.gamma == pytest.approx(gamma if part == "gamma" else 0.0, abs=0.02)
    R_plan, F_plan = matrix_from_rotvec([0.0, 0.4, 2.5]), np.array([3.0, -4.0, -56.0])
    expected = {"world": d, "body": R_plan @ d, "gamma": gamma * F_plan}[part]  # not flown
    assert np.allclose(f.total(R_plan, F_plan), expected, atol=0.2)
    stack = f.force_world(np.stack([np.eye(3), R_plan]))  # one row per planned attitude
    assert stack.shape == (2, 3) and np.allclose(stack[1], f.force_world(R_plan))


def test_at_a_fixed_attitude_the_sum_is_the_first_order_observer():
    """A step in the measured force: after the prior has settled, the sum closes the gap
    by the first-order observer's L = 1 - exp(-T / tau_obs) per step (to 2 %)."""
    f = _filter()
    R = matrix_from_rotvec([0.2, -0.1, 0.5])
    F = np.array([0.0, 0.0, -WEIGHT_N])
    f.reset(np.zeros(3), R, F)
    for _ in range(3000):  # the covariance reaches its steady state
        f.update(np.zeros(3), R, F, T)
    z = np.array([0.0, 0.0, 3.0])
    gaps = []
    for _ in range(20):
        f.update(z, R, F, T)
        gaps.append(np.linalg.norm(z - f.total(R, F)))
    ratio = gaps[-1] / gaps[-2]
    assert ratio == pytest.approx(math.exp(-T / TAU), rel=0.02)


def test_the_split_estimator_starts_at_the_held_commands_fixed_point_and_stays():
    """With the split the settled start is unchanged: the estimate is the fixed point of
    the held trim, seen at the first attitude, and does not move at rest."""
    R0 = matrix_from_rotvec([0.3, 0.1, -1.0])
    trim = HoverTrim(np.array([0.4, -0.3, -55.0]), np.array([0.02, -0.01, 0.03]))
    lag = ActuatorLag(np.full(3, 0.03), np.full(3, 0.05), 0.0)
    est = WrenchEstimator(6.0, np.diag([0.5, 0.6, 0.9]), 9.81, lag, TAU, _filter())
    est.reset(trim)
    fixed_point = -6.0 * 9.81 * E3 - trim.force_world_n
    for k in range(50):
        est.commanded(trim.force_world_n, trim.torque_body_nm)
        est.update(PlatformState(T * k, np.zeros(3), np.zeros(3), R0, np.zeros(3)))
    assert np.allclose(est.d_F, fixed_point, atol=1e-9)
    # the plan's mass and force give the same acceleration at the held force
    m_plan, F_plan = est.plan_mass(), est.plan_force(R0[None], mass_apart=True)[0]
    a_plan = (trim.force_world_n + F_plan) / m_plan
    assert np.allclose(a_plan, (trim.force_world_n + fixed_point) / 6.0, atol=1e-9)
    # along gravity, mostly the thrust-to-mass error (its prior is the larger there)
    assert est.split.gamma * trim.force_world_n[2] / fixed_point[2] > 0.8
