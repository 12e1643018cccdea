"""The `pid` baseline: small-error steps settle inside U, anti-windup, registry, schema."""

import numpy as np
import pytest

from iap.control.base import PlatformState
from iap.control.registry import CONTROLLER_KINDS, make_controller
from iap.errors import ScenarioError
from iap.model.platform import PlatformModel
from iap.model.wrench_set import WrenchBounds
from iap.reference import Constant, Reference, reference_from_scenario
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.loop import Simulation
from iap.so3 import matrix_from_rotvec


def _step(**overrides):
    sc = load_scenario("paper-flight")
    tgt = sc.target
    ini = {
        "controller.kind": "pid",
        "duration_s": 8.0,
        "initial.position_m": tuple(np.add(tgt.position_m, (0.5, 0.0, 0.0))),
        "initial.attitude_rotvec_rad": tgt.attitude_rotvec_rad,
    }
    sc = with_overrides(sc, **(ini | overrides))
    sim = Simulation(sc)
    return sim, sim.run()


def test_pid_is_registered():
    assert "pid" in CONTROLLER_KINDS


def test_small_position_step_settles_without_clipping():
    sim, r = _step()
    tr = r.trajectory
    err = np.linalg.norm(
        np.stack([tr[f"p_{a}_m"] - tr[f"pd_{a}_m"] for a in "xyz"], axis=1), axis=1
    )
    assert err[-1] < 0.1  # inside the settling band (the slow integral pole finishes later)
    overshoot = max(0.0, -(tr["p_x_m"] - tr["pd_x_m"]).min()) / 0.5
    assert overshoot < 0.25  # docs/pid-baseline.md: 16 % for this design
    assert tr["u_unclipped_excess_max"].max() < 0.0  # tuned for small errors: inside U


def test_small_attitude_step_settles():
    sc = load_scenario("paper-flight")
    Rd = matrix_from_rotvec(sc.target.attitude_rotvec_rad)
    from scipy.spatial.transform import Rotation

    R0 = Rd @ Rotation.from_rotvec([np.radians(5.0), 0, 0]).as_matrix()
    rv = tuple(Rotation.from_matrix(R0).as_rotvec())
    sim, r = _step(
        **{"initial.position_m": sc.target.position_m, "initial.attitude_rotvec_rad": rv}
    )
    from iap.analysis.metrics import trajectory_attitude_error_deg

    att = trajectory_attitude_error_deg(r.trajectory)
    assert att[-1] < 0.05 and att.max() <= 5.0 + 1e-6


def test_integral_removes_a_steady_disturbance():
    """A constant force: PD alone would keep an offset; the integral removes it."""
    sim, r = _step(**{"disturbance.force_constant_n": (3.0, 0.0, 0.0), "duration_s": 25.0})
    tr = r.trajectory
    assert abs(tr["p_x_m"][-1] - tr["pd_x_m"][-1]) < 0.05
    sim0, r0 = _step(
        **{
            "disturbance.force_constant_n": (3.0, 0.0, 0.0),
            "duration_s": 25.0,
            "controller.pid.position_ki_per_s3": 0.0,
        }
    )
    tr0 = r0.trajectory
    assert abs(tr0["p_x_m"][-1] - tr0["pd_x_m"][-1]) > 0.1


def _controller(anti_windup):
    sc = with_overrides(
        load_scenario("paper-flight"),
        **{"controller.kind": "pid", "controller.pid.anti_windup": anti_windup},
    )
    model = PlatformModel.from_scenario(sc)
    bounds = WrenchBounds.from_limits(sc.limits, model.mass_total_kg, model.gravity_mps2)
    target = reference_from_scenario(sc, model.com_in_mp_m)
    return make_controller("pid", sc, model, bounds, target), bounds


@pytest.mark.parametrize("mode", ["back_calculation", "clamping", "none"])
def test_anti_windup_bounds_the_integral_under_saturation(mode):
    """Held 13 m away for 20 s (always clipped): the integral grows only without anti-windup."""
    ctrl, bounds = _controller(mode)
    ref = Constant(Reference(p_m=np.array([-10.0, -8.0, -2.0]), R=np.eye(3)))
    history = []
    for k in range(1000):
        s = PlatformState(k * 0.02, np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3))
        out = ctrl.compute(s, ref)
        assert bounds.violation(out.u0_body, np.eye(3)) < 1e-9
        history.append(np.linalg.norm(ctrl.integral_position_mps2))
    integral, half_way = history[-1], history[499]
    if mode == "none":
        assert integral > 50.0 and integral > 1.9 * half_way  # ~ ki 13 m t: winds up
    elif mode == "clamping":
        assert integral == 0.0  # clipped from the first step: never integrates
    else:  # back-calculation: converges to ki |e| T_t - (kp |e| - |a_clipped|) bounded
        assert integral < 15.0 and abs(integral - half_way) < 0.05 * integral  # T_t = 2.8 s
    ctrl.reset()
    assert not ctrl.integral_position_mps2.any()


def test_bad_pid_field_names_itself():
    with pytest.raises(ScenarioError, match="controller.pid.anti_windup"):
        with_overrides(load_scenario("paper-flight"), **{"controller.pid.anti_windup": "magic"})
