"""The documented N -> PX4 normalised thrust map (iap.px4.thrust_map)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from iap.px4.mavlink import Px4Error
from iap.px4.thrust_map import ThrustMap
from iap.scenario.loader import load_scenario


def test_linear_map_is_thrust_over_max_and_clips_to_the_range():
    tm = ThrustMap(thrust_max_n=35.0, curvature=0.0, thrust_min_n=0.5)
    assert tm.normalised(17.5) == pytest.approx(0.5, abs=1e-15)
    assert tm.normalised(35.0) == pytest.approx(1.0, abs=1e-15)
    assert tm.normalised(50.0) == pytest.approx(1.0, abs=1e-15)  # saturates like the plant
    assert tm.normalised(0.0) == pytest.approx(0.5 / 35.0, abs=1e-15)  # clipped up to min
    assert tm.normalised(-3.0) == pytest.approx(0.5 / 35.0, abs=1e-15)


@given(st.floats(-1.0, 1.0), st.floats(0.0, 1.0))
def test_inverse_and_forward_model_round_trip(k, t):
    tm = ThrustMap(thrust_max_n=30.0, curvature=k)
    T = tm.thrust_n(t)
    assert T == pytest.approx(30.0 * (k * t * t + (1 - k) * t), abs=1e-12)
    assert tm.normalised(T) == pytest.approx(t, abs=1e-9)


def test_map_is_monotone_for_every_admissible_curvature():
    T = np.linspace(0.0, 30.0, 301)
    for k in (-1.0, -0.4, 0.0, 0.6, 1.0):
        t = ThrustMap(30.0, k).normalised(T)
        assert np.all(np.diff(t) > 0.0)
        assert t[0] == 0.0 and t[-1] == pytest.approx(1.0)


def test_hover_point_calibration_passes_through_origin_hover_and_max():
    sub = load_scenario("paper-flight").sub_uav[0]  # 1.58 kg, 35 N max
    weight_n = 1.58 * 9.81
    tm = ThrustMap.from_spec(sub, 9.81, hover_throttle=0.55)
    assert tm.thrust_max_n == 35.0 and tm.thrust_min_n == 0.5
    assert tm.curvature == pytest.approx((0.55 - weight_n / 35.0) / (0.55 * 0.45))
    assert tm.thrust_n(0.55) == pytest.approx(weight_n, rel=1e-12)
    assert tm.normalised(weight_n) == pytest.approx(0.55, abs=1e-12)
    assert tm.thrust_n(1.0) == pytest.approx(35.0) and tm.thrust_n(0.0) == 0.0
    # without a hover point: linear
    assert ThrustMap.from_spec(sub, 9.81).curvature == 0.0


def test_hover_point_that_needs_a_non_monotone_map_is_rejected():
    sub = load_scenario("paper-flight").sub_uav[0]  # weight / T_max = 0.443
    with pytest.raises(
        Px4Error, match=r"hover_throttle.*monotone.*t_h in \[0\.254, 0\.665\], got '0\.9"
    ):
        ThrustMap.from_spec(sub, 9.81, hover_throttle=0.9)
    with pytest.raises(Px4Error, match=r"hover_throttle.*\(0, 1\)"):
        ThrustMap.from_spec(sub, 9.81, hover_throttle=1.2)


def test_bad_parameters_name_the_field():
    with pytest.raises(Px4Error, match="curvature"):
        ThrustMap(30.0, 1.5)
    with pytest.raises(Px4Error, match="thrust_max_n"):
        ThrustMap(0.0)
    with pytest.raises(Px4Error, match="thrust_min_n"):
        ThrustMap(30.0, 0.0, 40.0)


def test_thrust_body_is_px4s_frd_vector():
    assert ThrustMap.thrust_body(0.6) == (0.0, 0.0, -0.6)
