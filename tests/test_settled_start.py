"""[initial] settled: the run starts from a held hover, the controller's estimators and
integrators converged to the command that held it (HoverTrim)."""

from __future__ import annotations

import numpy as np
import pytest

from iap.control.actuator_lag import ActuatorLag
from iap.control.base import HoverTrim, PlatformState
from iap.control.disturbance_observer import WrenchEstimator
from iap.control.gmpc.plan import PlanLimits
from iap.control.pid import PidController
from iap.model.platform import PlatformModel
from iap.model.wrench_set import WrenchBounds
from iap.reference import Constant, Reference
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.loop import Simulation
from iap.so3 import E3, matrix_from_rotvec

TRIM = HoverTrim(np.array([0.4, -0.3, -55.0]), np.array([0.02, -0.01, 0.03]))


def _state(t: float, R: np.ndarray | None = None) -> PlatformState:
    return PlatformState(t, np.zeros(3), np.zeros(3), np.eye(3) if R is None else R, np.zeros(3))


def test_the_estimate_starts_at_its_fixed_point_for_the_held_command():
    est = WrenchEstimator(
        6.0,
        np.diag([0.5, 0.6, 0.9]),
        9.81,
        ActuatorLag(np.full(3, 0.03), np.full(3, 0.05), 0.0),
        0.3,
    )
    est.reset(TRIM)
    start = (est.d_F.copy(), est.d_T.copy())
    assert start[0] == pytest.approx(-6.0 * 9.81 * E3 - TRIM.force_world_n)
    for k in range(5):  # the platform stays at rest under the held trim: nothing moves
        est.commanded(TRIM.force_world_n, TRIM.torque_body_nm)
        est.update(_state(0.02 * k))
    assert np.allclose(est.d_F, start[0], atol=1e-12) and np.allclose(est.d_T, start[1], atol=1e-12)
    est.reset()  # cold: no estimate
    assert not est.d_F.any() and not est.d_T.any()


def test_pid_integrators_start_where_holding_the_trim_left_them():
    sc = load_scenario("paper-flight")
    model = PlatformModel.from_specs(sc.platform, sc.sub_uav)
    bounds = WrenchBounds.from_limits(sc.limits, model.mass_total_kg, model.gravity_mps2)
    pid = PidController(model, bounds, sc.controller.pid)
    R = matrix_from_rotvec([0.1, -0.2, 0.3])
    trim = HoverTrim(
        R @ np.array([0.5, 0.2, -model.hover_thrust_total_n * 1.05]), np.array([0.01, 0.0, -0.02])
    )
    pid.reset(trim)
    ref = Constant(Reference(np.zeros(3), R))
    u = pid.compute(_state(0.0, R), ref).u0_unclipped_body
    assert np.allclose(R @ u[:3], trim.force_world_n) and np.allclose(u[3:], trim.torque_body_nm)


def test_the_declared_thrust_gain_shrinks_the_plan_so_the_applied_wrench_stays_in_u():
    sc = load_scenario("paper-flight")
    model = PlatformModel.from_specs(sc.platform, sc.sub_uav)
    base = PlanLimits.from_scenario(sc, model)
    tight = PlanLimits.from_scenario(
        with_overrides(sc, **{"controller.gmpc.thrust_gain_max": 1.1}), model
    )
    lead = base.lead_margin_n
    assert tight.force_h_n == pytest.approx((base.force_h_n + lead) / 1.1 - lead)
    assert tight.force_z_n == pytest.approx((base.force_z_n + lead) / 1.1 - lead)
    assert tight.torque_nm == pytest.approx(base.torque_nm / 1.1)


def _hold(settled: bool) -> float:
    """Largest drift [m] over 1.5 s of paper-flight's platform told to hold its start,
    whose controller believes it 15 % lighter, with a thrust gain of 0.93 and a 2.5 N
    body wind."""
    sc = load_scenario("paper-flight")
    ini = sc.initial
    plant = with_overrides(
        sc,
        **{
            "duration_s": 1.5,
            "target.position_m": list(ini.position_m),
            "target.attitude_rotvec_rad": list(ini.attitude_rotvec_rad),
            "simulation.thrust_gain": 0.93,
            "disturbance.force_constant_n": [1.5, -2.0, 0.0],
            "initial.settled": settled,
        },
    )
    ctrl = with_overrides(
        plant,
        **{
            "platform.mass_kg": plant.platform.mass_kg * 0.85,
            "sub_uav": [s.model_dump() | {"mass_kg": s.mass_kg * 0.85} for s in plant.sub_uav],
        },
    )
    res = Simulation(plant, ctrl).run()
    p = np.stack([res.trajectory[f"p_{a}_m"] for a in "xyz"], axis=1)
    return float(np.max(np.linalg.norm(p - p[0], axis=1)))


def test_a_settled_start_holds_a_mismatched_platform_where_a_cold_start_sags():
    settled, cold = _hold(True), _hold(False)
    assert settled < 0.005  # the held command is the true hover: nothing to catch up
    assert cold > 5 * settled and cold > 0.02
