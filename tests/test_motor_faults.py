"""Motor faults ([[fault]]): injected at the plant, detected from telemetry, reconfigured.

Closed-loop runs (gmpc unless said otherwise; docs/faults.md):

- paper-sim (6 sub-UAVs, its obstacle kept) whose sub-UAV 1 loses its motor at
  t = 5 s: detected, excluded, the MPC re-parametrised for five; converges with no
  joint contact and, from one second after the detection on, the applied wrench
  inside U (0.01);
- paper-flight (3 sub-UAVs) losing one: two cannot keep rank(B) = 6, the controlled
  descent is commanded, and it cannot stay controlled -- shown with numbers;
- a motor stuck at a thrust: detected as stuck, excluded with its force fixed;
- no detection in fault-free paper-flight and paper-sim;
- the 4-sub-UAV layout of tests/test_fault_handling.py with the geometric law and a
  [bus]: a motor fault goes through the same reconfiguration as a dead node.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from iap.analysis.metrics import (
    max_input_violation_between,
    summarize,
    tilt_deg,
    violation_episode,
)
from iap.errors import ScenarioError
from iap.faults.motor_detector import MotorFaultDetector
from iap.model.platform import PlatformModel
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.loop import Simulation


def _fly(sc):
    sim = Simulation(sc)
    result = sim.run()
    return sim, result.trajectory, summarize(result, sim.model, sim.bounds)


def _paper_sim_losing(sub_uav: int, **overrides):
    """paper-sim over 14 s with ``sub_uav``'s motor lost at 5 s."""
    return with_overrides(
        load_scenario("paper-sim"),
        duration_s=14.0,
        fault=[{"sub_uav": sub_uav, "at_s": 5.0, "kind": "thrust_lost"}],
        **overrides,
    )


def _assert_flown_around(sim, tr, s, entry):
    """Converged on the rest, no joint contact, inside U from detection + 1 s on."""
    assert s["status"] == "converged", s["message"]
    assert s["joint_limit_contact_s"] == 0.0
    assert max_input_violation_between(tr, sim.bounds, entry["detected_at_s"] + 1.0) <= 0.01


def _motor_entry(s, sub_uav):
    (entry,) = [f for f in s["faults"] if f.get("kind") and f["node"] == sub_uav]
    return entry


# ---- the detector alone ------------------------------------------------------------------
def _detector(**cfg):
    model = PlatformModel.from_scenario(load_scenario("paper-flight"))
    c = dict(
        thrust_residual_n=2.0,
        thrust_residual_fraction=0.2,
        release_fraction=0.5,
        persistence_s=0.1,
    )
    return MotorFaultDetector(model, SimpleNamespace(**(c | cfg))), model


def _lagged(T, target, h, tau=0.03):
    return target + (T - target) * math.exp(-h / tau)


def test_detector_silent_on_the_model_and_fires_after_the_persistence():
    det, model = _detector()
    h, T = 0.004, np.full(3, 20.0)
    setpoint = np.full(3, 20.0)
    fired = []
    for k in range(200):  # 0.8 s; setpoints jump every 20 ms, thrust follows the lag
        t = k * h
        if k % 5 == 0:  # new setpoints (some beyond thrust_max: saturated)
            setpoint = 24.0 + 14.0 * np.sin(np.array([1.0, 2.0, 3.0]) * t * 10)
        fired += det.update(t, T, setpoint)  # T(t), then the setpoint held from t
        T = np.array([_lagged(T[i], np.clip(setpoint[i], 0.5, 35.0), h) for i in range(3)])
    assert fired == [] and det.peak_ratio.max() < 1e-6
    # sub-UAV 2's motor dies: its thrust spins down to 0 while its setpoint stays
    t_fail = 200 * h
    for k in range(200, 300):
        t = k * h
        fired += det.update(t, T, setpoint)
        target = np.clip(setpoint, 0.5, 35.0)
        target[1] = 0.0
        T = np.array([_lagged(T[i], target[i], h) for i in range(3)])
    (d,) = fired
    assert d.index == 1 and d.kind == "thrust_lost"
    assert t_fail + 0.1 <= d.t_s <= t_fail + 0.1 + 0.02  # over the threshold within ~5 ms


def test_detector_persistence_and_hysteresis():
    det, _ = _detector()
    h, sp = 0.004, np.full(3, 20.0)
    thr = 2.0 + 0.2 * 20.0  # 6 N at 20 N expected
    t, fired = 0.0, []

    def feed(meas_dev, steps):
        nonlocal t
        out = []
        for _ in range(steps):
            out += det.update(t, sp + np.array([0.0, meas_dev, 0.0]), sp)
            t += h
        return out

    fired += feed(0.0, 5)
    fired += feed(1.5 * thr, 20)  # 80 ms over the threshold: not yet
    fired += feed(0.2 * thr, 1)  # below the release level: the timer resets
    fired += feed(1.5 * thr, 20)
    assert fired == []
    fired += feed(0.7 * thr, 30)  # between release and threshold: the timer is kept
    fired += feed(1.5 * thr, 6)  # 80 + 24 ms over in total: fires
    assert [d.index for d in fired] == [1]
    # a thrust-gain error of 10 % (campaign mismatch) is far below the threshold
    det2, _ = _detector()
    for k in range(100):
        assert not det2.update(k * h, 1.1 * np.full(3, 30.0), np.full(3, 30.0))
    assert det2.peak_ratio.max() < 0.5


# ---- the scenario's tables ---------------------------------------------------------------
def test_fault_tables_are_validated_with_one_named_line(tmp_path):
    sc = load_scenario("paper-flight")
    bad = [
        ({"fault": [{"sub_uav": 4, "at_s": 1.0, "kind": "thrust_lost"}]}, "fault[0].sub_uav"),
        ({"fault": [{"sub_uav": 1, "at_s": 1.0, "kind": "stuck"}]}, "fault[0].kind"),
        (
            {"fault": [{"sub_uav": 1, "at_s": 1.0, "kind": "thrust_lost", "stuck_thrust_n": 2.0}]},
            "fault[0].stuck_thrust_n",
        ),
        (
            {
                "fault": [
                    {"sub_uav": 1, "at_s": 1.0, "kind": "thrust_stuck", "stuck_thrust_n": 99.0}
                ]
            },
            "fault[0].stuck_thrust_n",
        ),
        (
            {
                "fault": [
                    {"sub_uav": 1, "at_s": 1.0, "kind": "thrust_lost"},
                    {"sub_uav": 1, "at_s": 2.0, "kind": "thrust_lost"},
                ]
            },
            "fault[1].sub_uav",
        ),
        ({"fault_detection": {"persistence_s": "0.1"}}, "fault_detection.persistence_s"),
        ({"fault_detection": {"thrust_residual_n": -1.0}}, "fault_detection.thrust_residual_n"),
    ]
    for overrides, field in bad:
        with pytest.raises(ScenarioError, match=re.escape(f"field '{field}")):
            with_overrides(sc, **overrides)
    exported = tmp_path / "paper-flight.toml"
    code = subprocess.run(
        [sys.executable, "-m", "iap.cli.app", "scenarios", "--export", "paper-flight"],
        cwd=tmp_path,
        capture_output=True,
    ).returncode
    assert code == 0 and exported.exists()
    path = tmp_path / "bad.toml"
    path.write_text(
        exported.read_text() + '\n[[fault]]\nsub_uav = 9\nat_s = 1.0\nkind = "thrust_lost"\n'
    )
    r = subprocess.run(
        [sys.executable, "-m", "iap.cli.app", "check", str(path)], capture_output=True, text=True
    )
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1] == (
        f"error: {path}: field 'fault[0].sub_uav': expected a sub-UAV number 1..3, got 9"
    )


# ---- closed loop -------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["paper-flight", "paper-sim"])
def test_no_false_detection_without_a_fault(name):
    """Both detectors run (source "both"): neither may fire."""
    sim, tr, s = _fly(with_overrides(load_scenario(name), **{"fault_detection.source": "both"}))
    fd = s["fault_detection"]
    assert fd["detected"] == [] and fd["motion"]["detected"] == [] and s["faults"] == []
    print(
        f"{name}: telemetry, peak |residual| / threshold per sub-UAV "
        f"{np.round(fd['peak_residual_over_threshold'], 6).tolist()}; motion, peak "
        f"shortfall / threshold {np.round(fd['motion']['peak_shortfall_over_threshold'], 3)}"
        f", peak |wrench residual| {fd['motion']['peak_residual_norm']:.3f}"
    )
    assert max(fd["peak_residual_over_threshold"]) < fd["release_fraction"]
    assert max(fd["motion"]["peak_shortfall_over_threshold"]) < 1.0
    assert s["status"] == "converged", s["message"]


def test_paper_sim_loss_found_from_the_platforms_motion_alone():
    """No thrust telemetry (source "motion"): the wrench residual of the platform's
    measured motion, isolated over B's columns, finds sub-UAV 1."""
    sc = _paper_sim_losing(1, **{"fault_detection.source": "motion"})
    sim, tr, s = _fly(sc)
    entry = _motor_entry(s, 1)
    assert entry["detected_as"] == "thrust_lost" and 5.0 < entry["detected_at_s"] <= 5.25
    assert "the platform's motion" in s["fault_detection"]["reactions"][0]["cause"]
    assert s["fault_detection"]["detected"] == []  # the telemetry comparison is off
    _assert_flown_around(sim, tr, s, entry)
    print(f"paper-sim, sub-UAV 1 lost at 5 s, from motion only: {entry['reaction']}")


def test_paper_sim_losing_sub_uav_1_at_5_s_converges_on_five():
    sc = _paper_sim_losing(1)
    sim, tr, s = _fly(sc)
    entry = _motor_entry(s, 1)
    det = entry["detected_at_s"]
    assert det is not None and 5.0 < det <= 5.0 + 0.2
    assert entry["detected_as"] == "thrust_lost"
    assert entry["reaction"].startswith("excluded and rebuilt")
    assert entry["injected"] in s["message"] and "motor faults:" in s["message"]
    (reaction,) = s["fault_detection"]["reactions"]
    rebuild = reaction["rebuild"]
    assert rebuild["certified"] and rebuild["excluded_sub_uavs"] == [1]
    assert s["status"] == "converged", s["message"]
    assert s["final_position_error_m"] <= 0.1 and s["final_attitude_error_deg"] <= 2.0
    assert s["joint_limit_contact_s"] == 0.0
    after = max_input_violation_between(tr, sim.bounds, det + 1.0)
    assert after <= 0.01
    assert s["fault_detection"]["max_input_violation_from_reaction_plus_1s"] == after
    episode = violation_episode(tr, sim.bounds, 5.0 - 1e-9)
    margin = _largest_excess(sim, tr, 5.0, det + 1.0)
    print(
        f"paper-sim, sub-UAV 1 lost at 5 s: detected at {det:.3f} s "
        f"(delay {det - 5.0:.3f} s), rebuild {s['solver']['reconfiguration_time_s'][0]:.2f} s"
        f" (wall clock), torque bound "
        f"{rebuild['torque_nm']:.3f} N m; applied wrench beyond U by more than 0.01: "
        f"{episode}; largest excess over U in [5 s, detection + 1 s]: {margin:.3f} "
        f"(<= 0: inside); after detection + 1 s: {after:.4f}; settling "
        f"{s['settling_time_s']} s, final {s['final_position_error_m']:.4f} m / "
        f"{s['final_attitude_error_deg']:.3f} deg, max joint {s['max_joint_angle_deg']:.2f} "
        f"deg, clearance {s['min_obstacle_clearance_m']:.3f} m"
    )
    late = tr["t_s"] > det + 0.3
    assert np.all(tr["thrust1_n"][late] < 0.5)  # the lost motor really is at 0


def _largest_excess(sim, tr, t0, t1):
    """Largest excess of the applied wrench over any bound of U (negative: inside)."""
    from iap.so3 import matrix_from_quat_wxyz

    cols = [f"u_app_{c}" for c in ("fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm")]
    out = -math.inf
    for j in np.flatnonzero((tr["t_s"] >= t0) & (tr["t_s"] <= t1)):
        q = [tr[c][j] for c in ("q_w", "q_x", "q_y", "q_z")]
        u = np.array([tr[c][j] for c in cols])
        out = max(out, float(sim.bounds.excess(u, matrix_from_quat_wxyz(q)).max()))
    return out


def test_paper_sim_motor_stuck_is_detected_and_flown_around():
    sc = with_overrides(
        load_scenario("paper-sim"),
        duration_s=14.0,
        fault=[{"sub_uav": 2, "at_s": 5.0, "kind": "thrust_stuck", "stuck_thrust_n": 8.0}],
    )
    sim, tr, s = _fly(sc)
    entry = _motor_entry(s, 2)
    assert entry["detected_as"] == "thrust_stuck" and 5.0 < entry["detected_at_s"] <= 5.2
    assert entry["reaction"].startswith("excluded and rebuilt")
    # the allocation counts its stuck thrust as a fixed force (along the MP's -z)
    f2 = sim.allocator.fixed_force_body_n[1]
    assert abs(-f2[2] - 8.0) < 0.5 and abs(f2[0]) + abs(f2[1]) == 0.0
    _assert_flown_around(sim, tr, s, entry)
    late = tr["t_s"] > entry["detected_at_s"] + 0.3
    assert np.all(np.abs(tr["thrust2_n"][late] - 8.0) < 0.05)
    print(f"paper-sim, sub-UAV 2 stuck at 8 N from 5 s: {entry['reaction']}")


def test_paper_flight_losing_a_motor_descends_but_two_cannot_hold_attitude():
    sc = with_overrides(
        load_scenario("paper-flight"),
        duration_s=5.0,
        fault=[{"sub_uav": 1, "at_s": 3.0, "kind": "thrust_lost"}],
    )
    sim, tr, s = _fly(sc)
    entry = _motor_entry(s, 1)
    assert entry["detected_at_s"] is not None and entry["detected_at_s"] <= 3.2
    assert entry["reaction"].startswith("controlled descent")
    assert "rank(B) = 6" in entry["reaction"]
    descent = s["fault_detection"]["reactions"][0]
    assert descent["reaction"] == "controlled_descent"
    # Physically impossible to stay controlled: sub-UAVs 2 and 3 sit on the line
    # x = -0.25 m of the MP, so their forces have no moment about that line while the
    # weight, at the centre of mass 0.25 m away, has. Any thrust that carries the
    # weight pitches the platform; no thrust is a free fall.
    m = sim.model
    B = m.allocation_matrix[:, 3:]  # sub-UAVs 2 and 3
    assert np.linalg.matrix_rank(B) == 5
    axis = m.joint_in_mp_m[2] - m.joint_in_mp_m[1]
    axis /= np.linalg.norm(axis)
    lever = np.cross(axis, m.com_in_mp_m - m.joint_in_mp_m[1])
    d = float(np.linalg.norm(lever))
    torque = d * m.hover_thrust_total_n  # the pitch torque while carrying the weight
    inertia = float(axis @ m.inertia_total_kgm2 @ axis)
    bound = math.radians(2.0 * sc.limits.tilt_max_deg)
    t_tilt = math.sqrt(2.0 * bound / (torque / inertia))
    v_max = sc.fault_detection.descent_speed_mps + 0.5
    t_fall = v_max / m.gravity_mps2
    print(
        f"paper-flight without sub-UAV 1: rank(B) = 5; carrying the weight pitches it "
        f"with {torque:.1f} N m about the line of joints 2-3 (lever {d:.3f} m, inertia "
        f"{inertia:.3f} kg m^2): 2 x tilt_max in {t_tilt:.2f} s; carrying nothing, "
        f"{v_max:g} m/s of descent in {t_fall:.2f} s. Closed loop: {s['message']}"
    )
    assert d > 0.2 and t_tilt < 0.6 and t_fall < 0.2
    # what the run does: the status says so (no fake landing)
    assert s["status"] == "lost_control", s["message"]
    tilt = tilt_deg(tr)
    assert tilt.max() > 2.0 * sc.limits.tilt_max_deg or tr["v_z_mps"].max() > v_max


def _four_sub_uavs(**overrides):
    """tests/test_fault_handling.py's 4-sub-UAV layout (sub-UAV 2 at the hub: the one
    whose loss the other three survive), holding hover at the start."""
    sc = load_scenario("paper-flight")
    subs = [u.model_dump() for u in sc.sub_uav]
    hub = dict(subs[0], position_m=[0.0, 0.0, 0.0])
    base = {
        "sub_uav": [subs[0], hub, subs[1], subs[2]],
        "platform.mass_kg": 1.0,
        "target.position_m": [0.0, 0.0, 0.0],
        "target.attitude_rotvec_rad": [0.0, 0.0, 0.0],
        "duration_s": 4.0,
    }
    return with_overrides(sc, **(base | overrides))


def test_precomputed_single_failures_switch_without_a_rebuild():
    """[fault_detection] precompute: gmpc computes every single-failure plan before the
    run (here only the hub's loss keeps rank 6); the detection then only switches."""
    sc = _four_sub_uavs(
        **{
            "fault_detection.precompute": True,
            "fault": [{"sub_uav": 2, "at_s": 1.0, "kind": "thrust_lost"}],
        }
    )
    sim, tr, s = _fly(sc)
    entry = _motor_entry(s, 2)
    assert entry["reaction"].endswith("controller rebuilt (precomputed)")
    assert s["solver"]["reconfigurations"][0]["cached"] is True
    assert s["status"] == "converged", s["message"]
    assert s["joint_limit_contact_s"] == 0.0
    print(f"4 sub-UAVs, precomputed: switch {s['solver']['reconfiguration_time_s'][0]:.4f} s")


def test_four_sub_uavs_geometric_with_a_bus_exclude_a_failed_motor():
    """The geometric law needs the exclusion only; the bus's and the motor detector's
    failures share the reconfiguration (no MPC to rebuild here)."""
    sc = _four_sub_uavs(
        **{
            "controller.kind": "geometric",
            "bus": {},
            "fault": [{"sub_uav": 2, "at_s": 0.5, "kind": "thrust_lost"}],
        }
    )
    sim, tr, s = _fly(sc)
    entry = _motor_entry(s, 2)
    assert entry["reaction"].startswith("excluded at")  # nothing to rebuild
    assert s["bus"]["failed_sub_uavs"] == []  # the bus saw nothing: the node still talks
    assert sim.allocator.excluded == [1]
    assert s["status"] == "converged", s["message"]
    assert tilt_deg(tr).max() <= 2.0 * sc.limits.tilt_max_deg
