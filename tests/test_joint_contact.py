"""The joint cones at the plant while the MP turns fast: the plan's roll and pitch rate
bound (iap.control.gmpc.plan.tilt_rate_bound_radps; docs/gmpc.md "Roll and pitch rate
bound") and the terminal set inside it (iap.control.gmpc.terminal.rate_level).

Start 951 of the initial-condition campaign (``--randomize initial``, seed 1) reached
55.29 deg against 55 deg stops before the bound: its sub-UAV 3, held at its narrowed
cone (52 deg), trailed the MP turning at 2.8 rad/s. Start 437 of the mismatch campaign
(``initial,mismatch,disturbance``) reached 55.25 deg at 2.2 rad/s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from iap.analysis.runner import simulate
from iap.campaign.sampling import CampaignSpec, build_run
from iap.control.gmpc.plan import tilt_rate_bound_radps
from iap.control.gmpc.terminal import rate_level
from iap.scenario.loader import load_scenario


@pytest.mark.parametrize(
    ("groups", "start"), [(("initial",), 951), (("initial", "mismatch", "disturbance"), 437)]
)
def test_fast_turning_start_stays_off_the_joint_stops(groups, start):
    base = load_scenario("paper-flight")
    spec = CampaignSpec(base.model_dump(mode="json"), 1, groups, {})
    run = build_run(spec, start)
    summary, _ = simulate(run.scenario, plots=False, controller_scenario=run.controller_scenario)
    cone_deg = min(s.joint_cone_deg for s in base.sub_uav)
    assert summary["converged"]
    assert summary["joint_limit_contact_s"] == 0.0
    assert summary["max_joint_angle_deg"] <= cone_deg - base.allocation.cone_margin_deg
    assert summary["max_input_violation"] <= 0.01
    assert summary["max_speed_mps"] <= base.limits.speed_max_mps + 0.01


def test_the_rate_bound_is_the_cone_margin_over_the_sub_uav_trail():
    sc = load_scenario("paper-flight")
    sub = sc.sub_uav_control
    trail_s = 2 * sub.damping_ratio / sub.natural_frequency_radps + 1 / sc.controller.rate_hz
    expected = math.radians(sc.allocation.cone_margin_deg) / trail_s
    assert tilt_rate_bound_radps(sc) == pytest.approx(expected, rel=1e-12)
    no_margin = sc.model_copy(
        update={"allocation": sc.allocation.model_copy(update={"cone_margin_deg": 0.0})}
    )
    assert tilt_rate_bound_radps(no_margin) == math.inf
    gmpc = sc.controller.gmpc.model_copy(update={"tilt_rate_max_radps": 1.5})
    given = sc.model_copy(update={"controller": sc.controller.model_copy(update={"gmpc": gmpc})})
    assert tilt_rate_bound_radps(given) == 1.5


def test_every_rate_on_the_terminal_set_is_inside_the_bound():
    """Sample Omega_r's boundary at the level rate_level returns (rates w = -k1 e_R +
    R_e^T w_ref + w_e, the attitude error and w_e splitting the level at random): no
    sample's roll and pitch rate exceeds the bound, and the largest comes close to it
    (the bound is the triangle inequality's, not loose by a factor)."""
    k1, h11, w_ref = 2.5, 1.0, np.array([0.0, 0.1, 0.0])
    bound = 0.57
    eps = rate_level(bound, k1, h11, 0.1, 0.1)
    assert 0 < eps < 1
    rng = np.random.default_rng(0)
    share = rng.uniform(0, 1, 20000)
    phi = np.arccos(1 - share * eps)
    axis = rng.normal(size=(20000, 3))
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    w_e_dir = rng.normal(size=(20000, 3))
    w_e_dir /= np.linalg.norm(w_e_dir, axis=1)[:, None]
    w_e = w_e_dir * np.sqrt(2 * (1 - share) * eps / h11)[:, None]
    e_R = np.sin(phi)[:, None] * axis
    R_e_T = Rotation.from_rotvec(-phi[:, None] * axis).as_matrix()
    w = -k1 * e_R + R_e_T @ w_ref + w_e
    rates = np.hypot(w[:, 0], w[:, 1])
    assert rates.max() <= bound + 1e-12
    assert rates.max() >= 0.7 * bound
    assert rate_level(math.inf, k1, h11, 0.0, 0.0) == math.inf
    assert rate_level(0.05, k1, h11, 0.1, 0.1) == 0.0
    assert rate_level(0.57, k1, h11, 2.0, 0.0) > 0  # a fast yaw alone leaves room
