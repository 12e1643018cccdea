"""The PX4 bridge against plain pymavlink endpoints on loopback UDP: every field.

The endpoints here are raw pymavlink connections (not iap's Px4LikeEndpoint), so the
test decodes what the bridge put on the wire independently of the bridge's code.
"""

import math
import time

import numpy as np
import pytest

from iap.px4.bridge import TYPE_MASK_ATTITUDE_AND_THRUST, LinkSpec, Px4Bridge
from iap.px4.frames import euler_321_from_matrix, matrix_from_euler_321
from iap.px4.mavlink import Signing, mavlink2, mavutil, open_link
from iap.px4.thrust_map import ThrustMap
from iap.so3 import exp_so3

TIMEOUT_S = 5.0  # generous: loopback delivers in microseconds
KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def raw_endpoint(system_id, signing=None):
    """A pymavlink peer listening on a free loopback port, speaking as a PX4 autopilot."""
    conn = open_link("udpin:127.0.0.1:0", system_id, 1, signing)
    return conn, conn.port.getsockname()[1]


def learn_peer(conn, timeout_s=TIMEOUT_S):
    """A udpin link replies only to senders it has read from: read until it knows one."""
    deadline = time.monotonic() + timeout_s
    while not conn.clients and time.monotonic() < deadline:
        conn.recv_msg()
        time.sleep(0.002)
    assert conn.clients, "the bridge never reached the endpoint"


def recv(conn, msg_type, timeout_s=TIMEOUT_S):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=msg_type, blocking=False)
        if msg is not None:
            return msg
        time.sleep(0.002)
    return None


def poll_until(bridge, cond, timeout_s=TIMEOUT_S):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        bridge.poll()
        if cond():
            return True
        time.sleep(0.005)
    return False


def px4_heartbeat(conn, offboard=True):
    conn.mav.heartbeat_send(
        mavlink2.MAV_TYPE_QUADROTOR,
        mavlink2.MAV_AUTOPILOT_PX4,
        mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_SAFETY_ARMED,
        (6 if offboard else 3) << 16,
        mavlink2.MAV_STATE_ACTIVE,
    )


@pytest.fixture
def three_links():
    eps = [raw_endpoint(i + 1) for i in range(3)]
    maps = [ThrustMap(35.0, 0.0, 0.5), ThrustMap(30.0, 0.3, 0.0), ThrustMap(35.0, -0.2, 0.5)]
    bridge = Px4Bridge(
        [LinkSpec(f"udpout:127.0.0.1:{p}", i + 1) for i, (_, p) in enumerate(eps)], maps
    )
    yield bridge, [c for c, _ in eps], maps
    bridge.close()
    for c, _ in eps:
        c.close()


def test_set_attitude_target_every_field(three_links):
    bridge, conns, maps = three_links
    R = np.stack(
        [exp_so3(np.array(v)) for v in ([0.3, -0.2, 0.1], [0.0, 0.0, 0.0], [-0.4, 0.5, 2.5])]
    )
    T = np.array([20.0, 12.0, 40.0])  # the last beyond its range: clipped to 35 N
    t_before = time.monotonic()
    bridge.send(R, T)
    elapsed_ms = (time.monotonic() - t_before) * 1000.0 + bridge.time_boot_ms(t_before)
    for i, conn in enumerate(conns):
        msg = recv(conn, "SET_ATTITUDE_TARGET")
        assert msg is not None, f"link {i}: nothing received"
        assert msg._msgbuf[0] == 0xFD  # MAVLink 2 frame
        assert (msg.get_srcSystem(), msg.get_srcComponent()) == (200, 191)
        assert (msg.target_system, msg.target_component) == (i + 1, 1)
        assert msg.type_mask == TYPE_MASK_ATTITUDE_AND_THRUST == 0b111  # rates ignored
        assert 0 <= msg.time_boot_ms <= elapsed_ms + 1.0
        assert (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate) == (0.0, 0.0, 0.0)
        # q is (w, x, y, z) of R (world NED from body FRD), w >= 0, float32 on the wire
        w, x, y, z = msg.q
        assert w >= 0.0 and math.isclose(w * w + x * x + y * y + z * z, 1.0, abs_tol=1e-6)
        R_wire = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )  # Hamilton, active: maps body vectors to world
        np.testing.assert_allclose(R_wire, R[i], atol=2e-7)
        expected_t = (
            np.clip(T[i], maps[i].thrust_min_n, maps[i].thrust_max_n) / maps[i].thrust_max_n
        )
        if maps[i].curvature == 0.0:
            assert msg.thrust == pytest.approx(expected_t, abs=1e-7)
        assert maps[i].thrust_n(msg.thrust) == pytest.approx(
            min(T[i], maps[i].thrust_max_n), rel=1e-6
        )
    st = bridge.stats()
    assert [s["setpoints_sent"] for s in st] == [1, 1, 1]
    assert [s["thrust_clipped"] for s in st] == [0, 0, 1]


def test_quaternion_order_and_sign_on_a_known_rotation(three_links):
    bridge, conns, _ = three_links
    yaw90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # nose east
    roll_neg = exp_so3(np.array([-0.5, 0.0, 0.0]))
    bridge.send(np.stack([yaw90, roll_neg, np.eye(3)]), np.array([10.0, 10.0, 10.0]))
    q0 = recv(conns[0], "SET_ATTITUDE_TARGET").q
    q1 = recv(conns[1], "SET_ATTITUDE_TARGET").q
    q2 = recv(conns[2], "SET_ATTITUDE_TARGET").q
    np.testing.assert_allclose(q0, [math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)], atol=1e-7)
    np.testing.assert_allclose(q1, [math.cos(0.25), -math.sin(0.25), 0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(q2, [1.0, 0.0, 0.0, 0.0], atol=1e-7)


def test_time_boot_ms_does_not_go_back_and_heartbeat_goes_out(three_links):
    bridge, conns, _ = three_links
    hb = recv(conns[0], "HEARTBEAT")  # sent when the bridge opened its links
    assert hb is not None
    assert hb.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb.autopilot == mavlink2.MAV_AUTOPILOT_INVALID
    assert hb.system_status == mavlink2.MAV_STATE_ACTIVE
    times = []
    for _ in range(5):
        bridge.send(np.stack([np.eye(3)] * 3), np.full(3, 15.0))
        times.append(recv(conns[0], "SET_ATTITUDE_TARGET").time_boot_ms)
        time.sleep(0.003)
    assert times == sorted(times) and times[-1] > times[0]


def test_attitude_and_heartbeat_read_back_with_tracking_error(three_links):
    bridge, conns, _ = three_links
    R_cmd = exp_so3(np.array([0.2, -0.1, 0.7]))
    bridge.send(np.stack([R_cmd, np.eye(3), np.eye(3)]), np.full(3, 15.0))
    for c in conns:
        learn_peer(c)
        px4_heartbeat(c)
    assert poll_until(bridge, lambda: all(s["healthy"] for s in bridge.stats()))
    st = bridge.stats()[0]
    assert st["heartbeat_received"] == 1 and st["px4_armed"] and st["px4_offboard"]
    # the PX4 reports exactly the command, then one 10 deg off about its body x axis
    roll, pitch, yaw = euler_321_from_matrix(R_cmd)
    conns[0].mav.attitude_send(100, roll, pitch, yaw, 0.0, 0.0, 0.0)
    R_off = R_cmd @ exp_so3(np.array([math.radians(10.0), 0.0, 0.0]))
    conns[0].mav.attitude_send(120, *euler_321_from_matrix(R_off), 0.0, 0.0, 0.0)
    assert poll_until(bridge, lambda: bridge.stats()[0]["attitude_received"] == 2)
    st = bridge.stats()[0]
    assert st["attitude_error_max_deg"] == pytest.approx(10.0, abs=1e-3)
    assert st["attitude_error_last_deg"] == pytest.approx(10.0, abs=1e-3)
    assert st["attitude_error_mean_deg"] == pytest.approx(5.0, abs=1e-3)
    px4_heartbeat(conns[1], offboard=False)
    assert poll_until(bridge, lambda: bridge.stats()[1]["heartbeat_received"] == 2)
    assert bridge.stats()[1]["px4_offboard"] is False


def test_messages_from_another_system_are_foreign():
    conn, port = raw_endpoint(7)  # answers as system 7, but the link expects system 3
    with Px4Bridge([LinkSpec(f"udpout:127.0.0.1:{port}", 3)], [ThrustMap(30.0)]) as bridge:
        bridge.send(np.eye(3)[None], np.array([10.0]))
        assert recv(conn, "SET_ATTITUDE_TARGET").target_system == 3
        learn_peer(conn)
        px4_heartbeat(conn)
        conn.mav.attitude_send(1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        assert poll_until(bridge, lambda: bridge.stats()[0]["foreign_received"] == 2)
        st = bridge.stats()[0]
        assert st["heartbeat_received"] == 0 and st["attitude_received"] == 0
        assert not st["healthy"]
    conn.close()


def test_heartbeat_loss_is_counted_once_per_outage():
    conn, port = raw_endpoint(1)
    timeout_s = 0.2
    with Px4Bridge(
        [LinkSpec(f"udpout:127.0.0.1:{port}", 1)],
        [ThrustMap(30.0)],
        heartbeat_timeout_s=timeout_s,
    ) as bridge:
        bridge.send(np.eye(3)[None], np.array([10.0]))
        recv(conn, "SET_ATTITUDE_TARGET")
        learn_peer(conn)
        for outage in (1, 2):
            px4_heartbeat(conn)
            assert poll_until(bridge, lambda: bridge.stats()[0]["healthy"])
            time.sleep(3 * timeout_s)  # silence well beyond the timeout
            bridge.poll()
            st = bridge.stats()[0]
            assert not st["healthy"] and st["heartbeat_losses"] == outage
    conn.close()


# ---- signing -----------------------------------------------------------------------------
def _signed_pair(bridge_signing, endpoint_signing):
    conn, port = raw_endpoint(1, endpoint_signing)
    bridge = Px4Bridge(
        [LinkSpec(f"udpout:127.0.0.1:{port}", 1)], [ThrustMap(30.0)], signing=[bridge_signing]
    )
    learn_peer(conn)  # the bridge's opening HEARTBEAT (accepted or not)
    return bridge, conn


def test_signed_link_accepted_both_ways():
    bridge, conn = _signed_pair(Signing(KEY, "require"), Signing(KEY, "require"))
    bridge.send(np.eye(3)[None], np.array([10.0]))
    msg = recv(conn, "SET_ATTITUDE_TARGET")
    assert msg is not None and msg._signed
    assert conn.mav.signing.goodsig_count >= 1
    px4_heartbeat(conn)
    conn.mav.attitude_send(5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert poll_until(bridge, lambda: bridge.stats()[0]["attitude_received"] == 1)
    st = bridge.stats()[0]
    assert st["heartbeat_received"] == 1 and st["signing"]["signed_good"] == 2
    assert st["signing"]["rejected"] == 0 and st["bad_frames"] == 0
    bridge.close()
    conn.close()


@pytest.mark.parametrize("endpoint_key", [None, OTHER_KEY], ids=["unsigned", "wrong-key"])
def test_bridge_requiring_signatures_rejects_unsigned_and_wrong_key(endpoint_key):
    ep_signing = None if endpoint_key is None else Signing(endpoint_key, "sign")
    bridge, conn = _signed_pair(Signing(KEY, "require"), ep_signing)
    px4_heartbeat(conn)
    conn.mav.attitude_send(5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert poll_until(bridge, lambda: bridge.stats()[0]["bad_frames"] == 2)
    st = bridge.stats()[0]
    assert st["heartbeat_received"] == 0 and st["attitude_received"] == 0 and not st["healthy"]
    assert st["signing"]["rejected"] == 2
    assert st["signing"]["signed_bad"] == (0 if endpoint_key is None else 2)
    # RADIO_STATUS is the one message a radio injects unsigned: still accepted
    conn.disable_signing()
    conn.mav.radio_status_send(200, 190, 100, 80, 70, 0, 0)
    assert poll_until(bridge, lambda: bridge.stats()[0]["other_received"] == 1)
    bridge.close()
    conn.close()


@pytest.mark.parametrize("bridge_key", [None, OTHER_KEY], ids=["unsigned", "wrong-key"])
def test_px4_requiring_signatures_rejects_the_bridge_without_the_key(bridge_key):
    bridge_signing = None if bridge_key is None else Signing(bridge_key, "require")
    bridge, conn = _signed_pair(bridge_signing, Signing(KEY, "require"))
    bridge.send(np.eye(3)[None], np.array([10.0]))
    got = recv(conn, "SET_ATTITUDE_TARGET", timeout_s=0.5)
    assert got is None
    assert conn.mav.signing.reject_count >= 2  # the opening HEARTBEAT and the setpoint
    bridge.close()
    conn.close()


def test_sign_mode_accepts_unsigned_and_counts_it():
    bridge, conn = _signed_pair(Signing(KEY, "sign"), None)
    px4_heartbeat(conn)
    assert poll_until(bridge, lambda: bridge.stats()[0]["heartbeat_received"] == 1)
    assert bridge.stats()[0]["signing"]["unsigned_accepted"] == 1
    bridge.close()
    conn.close()


def test_mavlink2_is_selected():
    assert mavutil.mavlink.WIRE_PROTOCOL_VERSION == "2.0"
    assert mavutil.current_dialect == "common"


def test_euler_321_round_trip_matches_px4_convention():
    R = matrix_from_euler_321(0.1, -0.2, 2.0)
    Rz = exp_so3(np.array([0.0, 0.0, 2.0]))
    Ry = exp_so3(np.array([0.0, -0.2, 0.0]))
    Rx = exp_so3(np.array([0.1, 0.0, 0.0]))
    np.testing.assert_allclose(R, Rz @ Ry @ Rx, atol=1e-14)
    np.testing.assert_allclose(euler_321_from_matrix(R), (0.1, -0.2, 2.0), atol=1e-12)
