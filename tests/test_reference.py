"""The reference layer (iap.reference): sources, their previews and the override wrapper."""

import numpy as np

from iap.reference import (
    Constant,
    FigureEight,
    Overridden,
    Reference,
    Waypoints,
    extrapolate,
    reference_from_scenario,
)
from iap.scenario.loader import load_scenario, with_overrides
from iap.so3 import exp_so3

AHEAD = [i * 0.05 for i in range(6)]
HELD = Reference(p_m=np.array([1.0, 2.0, -3.0]), R=exp_so3(np.array([0.1, 0.0, 0.2])))


def test_the_scenario_target_gives_its_kind_of_source():
    flight = load_scenario("paper-flight")
    assert isinstance(reference_from_scenario(flight, np.zeros(3)), Constant)
    assert isinstance(reference_from_scenario(load_scenario("track-6d"), np.zeros(3)), FigureEight)
    wps = {
        "kind": "waypoints",
        "waypoints": [
            {"t_s": 0.0, "position_m": [0.0, 0.0, 0.0]},
            {"t_s": 2.0, "position_m": [1.0, 0.0, 0.0]},
        ],
    }
    sc = with_overrides(flight, **{"target.trajectory": wps})
    assert isinstance(reference_from_scenario(sc, np.zeros(3)), Waypoints)


def test_a_constant_previews_one_reference_and_a_trajectory_its_own_future():
    const = Constant(HELD)
    assert all(r is HELD for r in const.preview(3.0, AHEAD)) and const.is_constant
    track = reference_from_scenario(load_scenario("track-6d"), np.array([0.0, 0.0, 0.05]))
    refs = track.preview(5.0, AHEAD)
    assert refs[0] is track.at(5.0) and not track.is_constant
    for a, r in zip(AHEAD, refs, strict=True):
        np.testing.assert_array_equal(r.p_m, track.at(5.0 + a).p_m)


class _Every:
    """A TargetOverride that replaces the reference from t_from on, counting its calls."""

    def __init__(self, t_from, ref):
        self.t_from, self.ref, self.calls = t_from, ref, []

    def reference(self, t_s, ref):
        self.calls.append(t_s)
        return self.ref if t_s >= self.t_from else ref


def test_an_override_is_asked_once_per_instant_and_extrapolated_over_the_horizon():
    moving = Reference(
        p_m=np.zeros(3),
        R=np.eye(3),
        v_mps=np.array([1.0, 0.0, 0.0]),
        w_radps=np.array([0.0, 0.0, 0.5]),
    )
    track = reference_from_scenario(load_scenario("track-6d"), np.zeros(3))
    override = _Every(1.0, moving)
    src = Overridden(track, override)
    kept = zip(src.preview(0.5, AHEAD), track.preview(0.5, AHEAD), strict=True)
    assert all(a is b for a, b in kept)  # not replaced: the source's own preview
    assert src.at(0.5) is track.at(0.5)
    refs = src.preview(1.0, AHEAD)
    assert src.at(1.0) is moving and refs[0] is moving
    for a, r in zip(AHEAD[1:], refs[1:], strict=True):
        np.testing.assert_array_equal(r.p_m, extrapolate(moving, a).p_m)
        np.testing.assert_allclose(r.p_m, [a, 0.0, 0.0])
        np.testing.assert_allclose(r.R, exp_so3(np.array([0.0, 0.0, 0.5 * a])))
    assert override.calls == [0.5, 1.0]  # at and preview at one instant: one call
