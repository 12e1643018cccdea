"""Targets from a ground station on loopback: position/attitude messages and sticks."""

import math
import select
import time

import numpy as np
import pytest

from iap.px4.frames import euler_321_from_matrix, matrix_from_euler_321, yaw_rad
from iap.px4.gcs import INT16_INVALID, GcsTargetSource, StickMap
from iap.px4.gcs_send import GcsSender
from iap.px4.mavlink import mavlink2
from iap.reference import Reference
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.link import MirroredLink
from iap.sim.loop import Simulation
from iap.so3 import attitude_error_angle_rad, exp_so3, matrix_from_quat_wxyz, tilt_rad

TIMEOUT_S = 5.0
COM_M = np.array([0.02, -0.01, 0.03])  # a system COM off the MP centre, in {F2}
R_REF = exp_so3(np.array([0.1, 0.0, 0.4]))
REF = Reference(p_m=np.array([1.0, 2.0, -3.0]) + R_REF @ COM_M, R=R_REF)  # MP at (1, 2, -3)


@pytest.fixture
def link():
    src = GcsTargetSource(
        "udpin:127.0.0.1:0", COM_M, StickMap(2.0, math.radians(35.0), deadband=0.05)
    )
    gcs = GcsSender(f"udpout:127.0.0.1:{src.port}")
    yield src, gcs
    gcs.close()
    src.close()


def wait_readable(src, timeout_s=TIMEOUT_S):
    """Block until a datagram waits on the source's socket (delivery, not timing)."""
    r, _, _ = select.select([src.conn.port], [], [], timeout_s)
    assert r, "nothing arrived from the ground station"


def mp_target(ref: Reference) -> np.ndarray:
    return ref.p_m - ref.R @ COM_M


def test_scenario_reference_passes_through_until_a_target_comes(link):
    src, _ = link
    out = src.reference(0.0, REF)
    assert out is REF and not src.active


def test_position_target_with_yaw_moves_the_target_and_is_echoed(link):
    src, gcs = link
    gcs.send_position_target((4.0, -1.0, -2.5), yaw_rad=1.2)
    wait_readable(src)
    out = src.reference(0.5, REF)
    assert src.active and src.counts["position_targets"] == 1
    np.testing.assert_allclose(mp_target(out), [4.0, -1.0, -2.5], atol=1e-6)  # float32 wire
    np.testing.assert_allclose(out.p_m, [4.0, -1.0, -2.5] + out.R @ COM_M, atol=1e-6)
    assert yaw_rad(out.R) == pytest.approx(1.2, abs=1e-6)
    roll0, pitch0, _ = euler_321_from_matrix(R_REF)
    roll, pitch, _ = euler_321_from_matrix(out.R)
    assert (roll, pitch) == pytest.approx((roll0, pitch0), abs=1e-12)  # tilt kept
    np.testing.assert_array_equal(out.v_mps, 0.0)
    echo = gcs.wait_for("POSITION_TARGET_LOCAL_NED", TIMEOUT_S)
    assert echo is not None and echo.coordinate_frame == mavlink2.MAV_FRAME_LOCAL_NED
    assert (echo.x, echo.y, echo.z) == pytest.approx((4.0, -1.0, -2.5), abs=1e-6)
    assert echo.yaw == pytest.approx(1.2, abs=1e-6)
    hb = gcs.wait_for("HEARTBEAT", TIMEOUT_S)
    assert hb is not None and hb.get_srcSystem() == 1


def test_offset_frame_and_ignored_axes(link):
    src, gcs = link
    gcs.send_position_target((0.5, 0.0, 0.0), frame=mavlink2.MAV_FRAME_LOCAL_OFFSET_NED)
    wait_readable(src)
    out = src.reference(0.0, REF)
    np.testing.assert_allclose(mp_target(out), [1.5, 2.0, -3.0], atol=1e-6)
    gcs.send_position_target((9.0, 9.0, -7.0), ignore_axes=(True, True, False))  # only z
    wait_readable(src)
    out = src.reference(0.02, REF)
    np.testing.assert_allclose(mp_target(out), [1.5, 2.0, -7.0], atol=1e-6)
    assert attitude_error_angle_rad(out.R, R_REF) < 1e-12  # no yaw given: attitude kept


def test_attitude_target_sets_the_whole_attitude(link):
    src, gcs = link
    R_d = exp_so3(np.array([0.2, -0.3, 0.9]))
    gcs.send_attitude_target(R_d)
    wait_readable(src)
    out = src.reference(0.0, REF)
    assert src.counts["attitude_targets"] == 1
    assert attitude_error_angle_rad(out.R, R_d) < 1e-6
    np.testing.assert_allclose(mp_target(out), [1.0, 2.0, -3.0], atol=1e-12)  # position kept
    echo = gcs.wait_for("ATTITUDE_TARGET", TIMEOUT_S)
    np.testing.assert_allclose(
        echo.q, [float(c) for c in src.summary()["final_target_q_wxyz"]], atol=1e-7
    )


def test_rejections_do_not_take_over_and_say_why(link):
    src, gcs = link
    other = GcsSender(f"udpout:127.0.0.1:{src.port}", platform_system_id=9)
    other.send_position_target((5.0, 5.0, 5.0))  # addressed to system 9, not us
    wait_readable(src)
    assert src.reference(0.0, REF) is REF and src.rejected == {"not_for_this_system": 1}
    other.close()
    gcs.send_attitude_target(exp_so3(np.array([math.radians(50.0), 0.0, 0.0])))  # > 35 deg
    wait_readable(src)
    assert src.reference(0.0, REF) is REF and src.rejected["tilt"] == 1
    warn = gcs.wait_for("STATUSTEXT", TIMEOUT_S)
    assert warn is not None and "tilt 50.0 deg > 35.0" in warn.text
    gcs.conn.mav.set_position_target_local_ned_send(
        0, 1, 1, mavlink2.MAV_FRAME_BODY_NED, 0, 1.0, 1.0, 1.0, *[0.0] * 8
    )
    wait_readable(src)
    assert src.reference(0.0, REF) is REF and src.rejected["frame"] == 1
    gcs.conn.mav.set_position_target_local_ned_send(
        0, 1, 1, mavlink2.MAV_FRAME_LOCAL_NED, 0, math.nan, 1.0, 1.0, *[0.0] * 8
    )
    wait_readable(src)
    assert src.reference(0.0, REF) is REF and src.rejected["non_finite"] == 1
    assert not src.active


# ---- sticks --------------------------------------------------------------------------------
def test_stick_axis_shaping():
    sm = StickMap(2.0, math.radians(35.0), deadband=0.1)
    assert sm.axis(0) == 0.0 and sm.axis(99) == 0.0  # inside the deadband
    assert sm.axis(1000) == 1.0 and sm.axis(-1000) == -1.0 and sm.axis(5000) == 1.0
    assert sm.axis(550) == pytest.approx((0.55 - 0.1) / 0.9)
    assert sm.axis(INT16_INVALID) == 0.0
    assert sm.throttle(500) == 0.0 and sm.throttle(1000) == 1.0 and sm.throttle(0) == -1.0
    assert sm.throttle(800) == pytest.approx((0.6 - 0.1) / 0.9)


def test_stick_commands_heading_frame_and_speed_cap():
    sm = StickMap(2.0, math.radians(35.0), yaw_rate_max_radps=0.5, tilt_rate_max_radps=0.25)
    v, rates = sm.commands(np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]), yaw_rad=math.pi / 2)
    np.testing.assert_allclose(v, [0.0, 2.0, 0.0], atol=1e-12)  # forward = east at yaw 90
    v, rates = sm.commands(np.array([1.0, 1.0, 1.0, -1.0, 0.5, -0.5]), yaw_rad=0.0)
    assert np.linalg.norm(v) == pytest.approx(2.0)  # capped
    np.testing.assert_allclose(v, 2.0 * np.array([1.0, 1.0, -1.0]) / math.sqrt(3.0))  # climb: -z
    np.testing.assert_allclose(rates, [-0.125, 0.125, -0.5])  # roll, pitch, yaw


def test_manual_control_moves_the_target_by_the_documented_map(link):
    src, gcs = link
    gcs.send_manual_control(x=1000, y=0, z=500, r=525)  # full forward, yaw a little right
    wait_readable(src)
    out0 = src.reference(10.0, REF)  # takes over at the current reference, no motion yet
    np.testing.assert_allclose(mp_target(out0), [1.0, 2.0, -3.0], atol=1e-12)
    out1 = src.reference(10.5, REF)  # 0.5 s of simulated time with the sticks held
    yaw0 = yaw_rad(R_REF)
    sm = src.sticks_map
    yaw_rate = sm.axis(525) * sm.yaw_rate_max_radps
    np.testing.assert_allclose(
        mp_target(out1) - mp_target(out0),
        0.5 * 2.0 * np.array([math.cos(yaw0), math.sin(yaw0), 0.0]),
        atol=1e-12,
    )
    np.testing.assert_allclose(out1.v_mps, 2.0 * np.array([math.cos(yaw0), math.sin(yaw0), 0.0]))
    assert yaw_rad(out1.R) - yaw0 == pytest.approx(0.5 * yaw_rate, abs=1e-12)
    assert src.counts["manual_controls"] == 1


def test_pitch_and_roll_sticks_stop_at_the_tilt_limit():
    src = GcsTargetSource(
        "udpin:127.0.0.1:0",
        np.zeros(3),
        StickMap(2.0, math.radians(20.0), tilt_rate_max_radps=math.radians(10.0), deadband=0.0),
    )
    gcs = GcsSender(f"udpout:127.0.0.1:{src.port}")
    level = Reference(p_m=np.zeros(3), R=np.eye(3))
    gcs.send_manual_control(x=0, y=0, z=500, r=0, s=1000)  # full nose-up pitch rate
    wait_readable(src)
    src.reference(0.0, level)
    out = src.reference(1.0, level)
    assert euler_321_from_matrix(out.R)[1] == pytest.approx(math.radians(10.0), abs=1e-12)
    for k in range(2, 6):
        out = src.reference(float(k), level)
    assert tilt_rad(out.R) <= math.radians(20.0) + 1e-12
    assert tilt_rad(out.R) == pytest.approx(math.radians(20.0), abs=1e-12)
    gcs.close()
    src.close()


def test_sticks_time_out_to_centred():
    src = GcsTargetSource(
        "udpin:127.0.0.1:0", np.zeros(3), StickMap(2.0, math.radians(35.0), timeout_s=0.2)
    )
    gcs = GcsSender(f"udpout:127.0.0.1:{src.port}")
    level = Reference(p_m=np.zeros(3), R=np.eye(3))
    gcs.send_manual_control(x=1000, y=0, z=500, r=0)
    wait_readable(src)
    src.reference(0.0, level)
    time.sleep(0.6)  # three times the stick timeout without MANUAL_CONTROL
    out = src.reference(1.0, level)
    np.testing.assert_array_equal(out.p_m, 0.0)
    gcs.close()
    src.close()


# ---- the closed loop ----------------------------------------------------------------------
def hover_scenario(duration_s):
    sc = load_scenario("paper-flight")
    return with_overrides(
        sc,
        duration_s=duration_s,
        **{"target.position_m": (0.0, 0.0, 0.0), "target.attitude_rotvec_rad": (0.0, 0.0, 0.0)},
    )


def test_position_target_sent_mid_run_moves_the_closed_loop_there():
    sim = Simulation(hover_scenario(10.0))
    src = GcsTargetSource.for_simulation(sim, "udpin:127.0.0.1:0")
    gcs = GcsSender(f"udpout:127.0.0.1:{src.port}")
    sent = []

    def on_setpoints(t, R_cmd, thrust_cmd):
        if not sent and t >= 1.0:
            gcs.send_position_target((1.0, 0.5, -0.5), yaw_rad=0.3)
            wait_readable(src)
            sent.append(t)

    res = sim.run(link=MirroredLink(sim.link, on_setpoints), target=src)
    gcs.close()
    src.close()
    assert res.counters.error is None and res.counters.diverged_reason is None
    assert src.history[0][0] == pytest.approx(sent[0] + 0.02)  # in force from the next step
    tr = res.trajectory
    before = tr["t_s"] <= sent[0]
    assert np.all(np.abs(tr["p_x_m"][before]) < 0.01)  # held the scenario's target
    p_end = np.array([tr[f"p_{a}_m"][-1] for a in "xyz"])
    np.testing.assert_allclose(p_end, [1.0, 0.5, -0.5], atol=0.05)
    q_end = [tr[f"q_{a}"][-1] for a in "wxyz"]
    R_end = matrix_from_euler_321(0.0, 0.0, 0.3)
    assert math.degrees(attitude_error_angle_rad(matrix_from_quat_wxyz(q_end), R_end)) < 1.0


def test_sticks_drive_the_closed_loop_by_the_integrated_target():
    sim = Simulation(hover_scenario(9.0))
    src = GcsTargetSource.for_simulation(sim, "udpin:127.0.0.1:0", deadband=0.05)
    gcs = GcsSender(f"udpout:127.0.0.1:{src.port}")

    def on_setpoints(t, R_cmd, thrust_cmd):  # full right stick from 1 s to 2 s, then centred
        if 1.0 <= t < 2.0 - 1e-9:
            gcs.send_manual_control(x=0, y=1000, z=500, r=0)
            wait_readable(src)
        elif abs(t - 2.0) < 1e-9:
            gcs.send_manual_control(x=0, y=0, z=500, r=0)
            wait_readable(src)

    res = sim.run(link=MirroredLink(sim.link, on_setpoints), target=src)
    gcs.close()
    src.close()
    hist = np.array(src.history)
    # the sticks were read at the 50 steps from 1.02 s (the step after the first
    # message) to 2.0 s, each integrated over the 0.02 s since the previous step, at
    # 2 m/s east: the target moved 50 x 0.04 m
    assert hist[0, 0] == pytest.approx(1.02)
    assert hist[-1, 2] == pytest.approx(50 * 0.04, abs=1e-9)
    np.testing.assert_allclose(hist[-1, [1, 3]], [0.0, 0.0], atol=1e-12)
    moving = hist[:, 9] > 0.0
    np.testing.assert_allclose(hist[moving, 9], 2.0)  # v feed-forward = full stick east
    tr = res.trajectory
    assert tr["p_y_m"][-1] == pytest.approx(hist[-1, 2], abs=0.05)
