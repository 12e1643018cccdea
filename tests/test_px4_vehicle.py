"""The ground-station link answers like a vehicle: commands, pings, requests, .tlog files.

The protocol tests drive :class:`GcsTargetSource` with plain pymavlink messages and
read every answer off the wire. The end-to-end test connects MAVSDK (PyPI ``mavsdk``,
the native MAVSDK C++ core in ``libcmavsdk.so``, a standard ground-station library)
to a real-time ``run_bridge`` and goes through connect, offboard start and a position
target; the ground-station link's .tlog then shows one COMMAND_ACK per command.
"""

import math
import select
import socket
import threading
import time

import numpy as np
import pytest

import iap
from iap.px4.bridge import LinkSpec
from iap.px4.endpoint import Px4LikeEndpoint
from iap.px4.gcs import GcsTargetSource, StickMap
from iap.px4.gcs_send import GcsSender
from iap.px4.mavlink import Signing, mavlink2, mavutil, open_link
from iap.px4.run import run_bridge
from iap.px4.vehicle_protocol import PX4_MAIN_MODE_OFFBOARD, px4_custom_mode
from iap.reference import Reference
from iap.scenario.loader import load_scenario, with_overrides

TIMEOUT_S = 5.0  # loopback delivers in microseconds; this only bounds a failure
REF = Reference(p_m=np.array([1.0, 2.0, -3.0]), R=np.eye(3))
ACCEPTED, UNSUPPORTED = mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_UNSUPPORTED
CUSTOM = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture
def link(tmp_path):
    src = GcsTargetSource(
        "udpin:127.0.0.1:0",
        np.zeros(3),
        StickMap(2.0, math.radians(35.0)),
        tlog=tmp_path / "platform.tlog",
    )
    gcs = GcsSender(f"udpout:127.0.0.1:{src.port}", tlog=tmp_path / "station.tlog")
    yield src, gcs
    gcs.close()
    src.close()


def serve(src):
    """Let the platform read what the station sent (as one outer step would)."""
    r, _, _ = select.select([src.conn.port], [], [], TIMEOUT_S)
    assert r, "nothing arrived from the ground station"
    time.sleep(0.005)  # a burst sent together is read together
    src.reference(0.0, REF)


def command_long(gcs, command, *params, target=(1, 1)):
    p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
    gcs.conn.mav.command_long_send(*target, command, 0, *p)


def ack_for(gcs, command):
    """The platform's COMMAND_ACK for ``command`` (fails the test if none comes)."""
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        ack = gcs.wait_for("COMMAND_ACK", 0.05)
        if ack is not None and ack.command == command:
            return ack
    pytest.fail(f"no COMMAND_ACK for command {command} within {TIMEOUT_S} s")


def first_heartbeat(src, gcs):
    """The platform's HEARTBEAT once it has heard the station (its link is udpin)."""
    gcs.heartbeat()
    serve(src)
    hb = gcs.wait_for("HEARTBEAT", TIMEOUT_S)
    assert hb is not None, "no HEARTBEAT from the platform"
    return hb


def test_do_set_mode_offboard_is_accepted_and_shown_in_the_next_heartbeat(link):
    src, gcs = link
    hb = first_heartbeat(src, gcs)
    assert hb.autopilot == mavlink2.MAV_AUTOPILOT_PX4 and (hb.custom_mode >> 16) & 0xFF == 4
    assert hb.base_mode & CUSTOM
    command_long(gcs, mavlink2.MAV_CMD_DO_SET_MODE, CUSTOM | 128, PX4_MAIN_MODE_OFFBOARD, 0)
    serve(src)
    ack = ack_for(gcs, mavlink2.MAV_CMD_DO_SET_MODE)
    assert ack.result == ACCEPTED
    assert (ack.target_system, ack.target_component) == (255, mavlink2.MAV_COMP_ID_MISSIONPLANNER)
    hb = gcs.wait_for("HEARTBEAT", TIMEOUT_S)  # at once, not after the 1 s period
    assert hb.custom_mode == px4_custom_mode(PX4_MAIN_MODE_OFFBOARD)
    assert not src.active  # the mode alone does not replace the scenario's target
    v = src.summary()["vehicle"]
    assert v["mode"] == "OFFBOARD" and v["commands"] == {"MAV_CMD_DO_SET_MODE": {"ACCEPTED": 1}}


def test_other_modes_and_unknown_commands_are_unsupported_by_long_and_int(link):
    src, gcs = link
    command_long(gcs, mavlink2.MAV_CMD_DO_SET_MODE, CUSTOM, 3, 0)  # POSCTL
    serve(src)
    assert ack_for(gcs, mavlink2.MAV_CMD_DO_SET_MODE).result == UNSUPPORTED
    command_long(gcs, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    serve(src)
    assert ack_for(gcs, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM).result == UNSUPPORTED
    gcs.conn.mav.command_int_send(
        1,
        1,
        mavlink2.MAV_FRAME_GLOBAL,
        mavlink2.MAV_CMD_DO_REPOSITION,
        0,
        0,
        -1.0,
        0.0,
        0.0,
        math.nan,
        473977418,
        85455939,
        500.0,
    )
    serve(src)
    assert ack_for(gcs, mavlink2.MAV_CMD_DO_REPOSITION).result == UNSUPPORTED
    gcs.conn.mav.command_int_send(  # DO_SET_MODE works through COMMAND_INT too
        1, 0, 0, mavlink2.MAV_CMD_DO_SET_MODE, 0, 0, CUSTOM, 6.0, 0.0, 0.0, 0, 0, 0.0
    )
    serve(src)
    assert ack_for(gcs, mavlink2.MAV_CMD_DO_SET_MODE).result == ACCEPTED
    assert src.vehicle.offboard
    cmds = src.summary()["vehicle"]["commands"]
    assert cmds == {
        "MAV_CMD_DO_SET_MODE": {"UNSUPPORTED": 1, "ACCEPTED": 1},
        "MAV_CMD_COMPONENT_ARM_DISARM": {"UNSUPPORTED": 1},
        "MAV_CMD_DO_REPOSITION": {"UNSUPPORTED": 1},
    }


def test_request_message_sends_the_ack_then_the_message(link):
    src, gcs = link
    command_long(gcs, mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    command_long(gcs, mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1.0)
    command_long(gcs, mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_HOME_POSITION)
    serve(src)
    got = []
    deadline = time.monotonic() + TIMEOUT_S
    while len(got) < 5 and time.monotonic() < deadline:
        msg = gcs.conn.recv_msg()
        if msg is None:
            time.sleep(0.002)
        elif msg.get_type() in ("COMMAND_ACK", "AUTOPILOT_VERSION"):
            got.append(msg)
    kinds = [(m.get_type(), getattr(m, "command", None), getattr(m, "result", None)) for m in got]
    assert kinds == [
        ("COMMAND_ACK", mavlink2.MAV_CMD_REQUEST_MESSAGE, ACCEPTED),
        ("AUTOPILOT_VERSION", None, None),
        ("COMMAND_ACK", mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, ACCEPTED),
        ("AUTOPILOT_VERSION", None, None),
        ("COMMAND_ACK", mavlink2.MAV_CMD_REQUEST_MESSAGE, UNSUPPORTED),
    ]
    av = got[1]
    assert av.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    major, minor, patch = (int(p) for p in iap.__version__.split(".")[:3])
    assert av.flight_sw_version == major << 24 | minor << 16 | patch << 8  # type 0 = dev
    v = src.summary()["vehicle"]
    assert v["messages_sent_on_request"] == {"AUTOPILOT_VERSION": 2}
    assert v["unsupported_requests"] == {"HOME_POSITION": 1}


def test_ping_is_answered_and_commands_for_others_get_no_ack(link):
    src, gcs = link
    gcs.conn.mav.ping_send(123456789, 42, 0, 0)
    command_long(gcs, mavlink2.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0, target=(7, 1))  # system 7
    command_long(gcs, mavlink2.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0, target=(1, 100))  # a camera
    gcs.conn.mav.param_request_list_send(1, 1)  # no parameter protocol: counted
    gcs.conn.mav.mission_request_list_send(1, 1, mavlink2.MAV_MISSION_TYPE_FENCE)
    serve(src)
    pong = gcs.wait_for("PING", TIMEOUT_S)
    assert (pong.time_usec, pong.seq) == (123456789, 42)
    assert (pong.target_system, pong.target_component) == (255, mavlink2.MAV_COMP_ID_MISSIONPLANNER)
    count = gcs.wait_for("MISSION_COUNT", TIMEOUT_S)
    assert count.count == 0 and count.mission_type == mavlink2.MAV_MISSION_TYPE_FENCE
    assert gcs.wait_for("COMMAND_ACK", 0.2) is None and not src.vehicle.offboard
    v = src.summary()["vehicle"]
    assert v["pings_answered"] == 1 and v["commands_for_others"] == 2 and v["acks_sent"] == 0
    assert v["unsupported_messages"] == {"PARAM_REQUEST_LIST": 1}
    assert v["mission_counts_sent"] == 1


def test_an_accepted_target_puts_the_heartbeat_to_offboard(link):
    src, gcs = link
    assert first_heartbeat(src, gcs).custom_mode != px4_custom_mode(PX4_MAIN_MODE_OFFBOARD)
    gcs.send_position_target((1.0, 0.0, -2.0))
    serve(src)
    hb = gcs.wait_for("HEARTBEAT", TIMEOUT_S)
    assert src.active and hb.custom_mode == px4_custom_mode(PX4_MAIN_MODE_OFFBOARD)


# ---- .tlog ---------------------------------------------------------------------------------
def read_tlog(path):
    log = mavutil.mavlink_connection(str(path))  # what MAVExplorer opens
    out = []
    while True:
        msg = log.recv_match()
        if msg is None:
            return out
        out.append(msg)


def test_both_ends_tlogs_hold_every_packet_with_wall_clock_timestamps(link, tmp_path):
    src, gcs = link
    t_start = time.time()
    gcs.heartbeat()
    gcs.send_position_target((4.0, -1.0, -2.5), yaw_rad=0.5)
    command_long(gcs, mavlink2.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0)
    serve(src)
    ack_for(gcs, mavlink2.MAV_CMD_DO_SET_MODE)
    gcs.close()
    src.close()
    t_end = time.time()
    station = read_tlog(tmp_path / "station.tlog")
    platform = read_tlog(tmp_path / "platform.tlog")
    for log in (station, platform):
        stamps = [m._timestamp for m in log]
        assert stamps == sorted(stamps) and t_start - 1e-3 <= stamps[0] and stamps[-1] <= t_end
    sent_by_station = [m.get_type() for m in station if m.get_srcSystem() == 255]
    assert sent_by_station == ["HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG"]
    received = [m.get_type() for m in platform if m.get_srcSystem() == 255]
    assert received == sent_by_station  # the platform logged what it read, in order
    target = next(m for m in platform if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED")
    assert (target.x, target.y, target.z, target.yaw) == pytest.approx((4.0, -1.0, -2.5, 0.5))
    from_platform = [m.get_type() for m in platform if m.get_srcSystem() == 1]
    assert from_platform == [  # the echo, the ACK, then the heartbeat the station unlocked
        "POSITION_TARGET_LOCAL_NED",
        "ATTITUDE_TARGET",
        "COMMAND_ACK",
        "HEARTBEAT",
    ]
    assert [m.get_type() for m in station if m.get_srcSystem() == 1] == from_platform


def test_signed_packets_are_logged_with_their_signature(tmp_path):
    key = bytes(range(32))
    a = open_link("udpin:127.0.0.1:0", 1, 1, Signing(key), tlog=tmp_path / "a.tlog")
    b = open_link(f"udpout:127.0.0.1:{a.port.getsockname()[1]}", 255, 190, Signing(key))
    b.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    deadline = time.monotonic() + TIMEOUT_S
    while a.recv_msg() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    a.mav.ping_send(1, 2, 255, 190)
    a.close()
    b.close()
    raw = (tmp_path / "a.tlog").read_bytes()
    (rx_hb, tx_ping) = read_tlog(tmp_path / "a.tlog")
    assert rx_hb.get_type() == "HEARTBEAT" and tx_ping.get_type() == "PING"
    n1 = len(rx_hb.get_msgbuf())
    assert len(raw) == 2 * 8 + n1 + len(tx_ping.get_msgbuf())
    for start in (8, 8 + n1 + 8):  # each packet: 0xFD, length, incompat_flags ...
        assert raw[start] == 0xFD and raw[start + 2] & mavlink2.MAVLINK_IFLAG_SIGNED
    assert n1 == 10 + 9 + 2 + 13  # header, HEARTBEAT payload, CRC, signature


# ---- a standard ground-station library: MAVSDK -------------------------------------------
@pytest.mark.parametrize(
    "station_url, platform_url",
    [
        ("udpin://127.0.0.1:{port}", "udpout:127.0.0.1:{port}"),  # the station listens (QGC)
        ("udpout://127.0.0.1:{port}", "udpin:127.0.0.1:{port}"),  # the station sends first
    ],
    ids=["station-listens", "station-sends-first"],
)
def test_mavsdk_connects_starts_offboard_and_flies_a_position_target(
    tmp_path, station_url, platform_url
):
    mavsdk = pytest.importorskip("mavsdk")  # in the test extra; skip only if not installed
    from mavsdk.plugins.offboard import Offboard, OffboardError, PositionNedYaw
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    port = free_udp_port()
    sc = with_overrides(
        load_scenario("paper-flight"),
        duration_s=6.0,
        **{"target.position_m": (0.0, 0.0, 0.0), "target.attitude_rotvec_rad": (0.0, 0.0, 0.0)},
    )
    eps = [Px4LikeEndpoint("udpin:127.0.0.1:0", i + 1).start() for i in range(3)]
    seen: dict = {}
    errors: list = []
    plugins: list = []
    sdk = mavsdk.Mavsdk(
        mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    )

    def station():  # what a MAVSDK user writes, each step bounded by its own timeout
        try:
            connected = sdk.add_any_connection(station_url.format(port=port))
            assert connected == mavsdk.ConnectionResult.SUCCESS, connected
            system = sdk.first_autopilot(5.0)
            assert system is not None, "MAVSDK saw no autopilot HEARTBEAT"
            seen["autopilot"] = system.autopilot_type().name
            telemetry, offboard = Telemetry(system), Offboard(system)
            plugins.extend([telemetry, offboard])  # alive (and streaming) until the run ends
            seen["mode_before"] = FlightMode(telemetry.flight_mode()).name
            offboard.set_position_ned(PositionNedYaw(0.3, -0.2, -0.4, 20.0))  # streamed at 20 Hz
            time.sleep(0.3)
            t0 = time.monotonic()
            seen["start"] = offboard.start().name  # raises OffboardError without an ACK
            seen["start_s"] = time.monotonic() - t0
            deadline = time.monotonic() + 2.0
            while telemetry.flight_mode() != FlightMode.OFFBOARD and time.monotonic() < deadline:
                time.sleep(0.01)
            seen["mode_after"] = FlightMode(telemetry.flight_mode()).name
            time.sleep(0.5)  # fly MAVSDK's target for a while
            try:  # a switch to HOLD: the platform only ever follows the station
                offboard.stop()
                seen["stop"] = "SUCCESS"
            except OffboardError as err:
                seen["stop"] = err.result.name  # UNKNOWN: how MAVSDK maps UNSUPPORTED
        except Exception as err:  # reported by the main thread
            errors.append(err)

    def on_step(t, bridge, gcs):
        if not seen.get("thread"):
            seen["thread"] = threading.Thread(target=station, daemon=True)
            seen["thread"].start()

    try:
        rep = run_bridge(
            sc,
            [LinkSpec(f"udpout:127.0.0.1:{ep.port}", i + 1) for i, ep in enumerate(eps)],
            tmp_path / "out",
            realtime=True,
            gcs_url=platform_url.format(port=port),
            on_step=on_step,
            tlog_dir=tmp_path / "tlog",
        )
        seen["thread"].join(timeout=TIMEOUT_S)
    finally:
        plugins.clear()
        sdk.destroy()
        for ep in eps:
            ep.close()
    assert not errors, errors
    assert seen["autopilot"] == "PX4" and seen["mode_before"] == "MISSION"
    assert seen["start"] == "SUCCESS" and seen["start_s"] < 1.0
    assert seen["mode_after"] == "OFFBOARD" and seen["stop"] == "UNKNOWN"
    g = rep["gcs"]
    assert rep["status"] == "completed" and g["position_targets"] > 10 and g["rejected"] == {}
    assert rep["final"]["target_source"] == "gcs"
    assert rep["final"]["target_position_m"] == pytest.approx([0.3, -0.2, -0.4], abs=1e-6)
    v = g["vehicle"]
    assert v["commands"]["MAV_CMD_DO_SET_MODE"] == {"ACCEPTED": 1, "UNSUPPORTED": 1}
    assert v["messages_sent_on_request"].get("AUTOPILOT_VERSION", 0) >= 1
    # every command MAVSDK sent got exactly one COMMAND_ACK, as the .tlog shows
    log = read_tlog(tmp_path / "tlog" / "gcs.tlog")
    asked = [m.command for m in log if m.get_type() in ("COMMAND_LONG", "COMMAND_INT")]
    acked = [m.command for m in log if m.get_type() == "COMMAND_ACK"]
    assert asked and acked == asked
    assert v["acks_sent"] == len(asked)
    seen.pop("thread")
    print("\nMAVSDK saw:", seen, "\nplatform's GCS summary:", g)


# ---- the PX4 stand-in and the command line ----------------------------------------------
def test_px4_endpoint_answers_commands_and_pings_too():
    with Px4LikeEndpoint("udpin:127.0.0.1:0", 3) as ep:
        gcs = GcsSender(f"udpout:127.0.0.1:{ep.port}", platform_system_id=3)
        gcs.conn.mav.ping_send(99, 7, 0, 0)
        command_long(
            gcs, mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_ATTITUDE, target=(3, 1)
        )
        command_long(gcs, mavlink2.MAV_CMD_NAV_TAKEOFF, target=(3, 1))
        deadline = time.monotonic() + TIMEOUT_S
        got = {}
        while len(got) < 3 and time.monotonic() < deadline:
            ep.step()
            msg = gcs.conn.recv_msg()
            if msg is not None and msg.get_type() in ("PING", "COMMAND_ACK"):
                got[(msg.get_type(), getattr(msg, "command", None))] = msg
            time.sleep(0.002)
        gcs.close()
    assert got[("PING", None)].seq == 7
    assert got[("COMMAND_ACK", mavlink2.MAV_CMD_REQUEST_MESSAGE)].result == ACCEPTED
    assert got[("COMMAND_ACK", mavlink2.MAV_CMD_NAV_TAKEOFF)].result == UNSUPPORTED
    assert ep.vehicle.summary()["messages_sent_on_request"] == {"ATTITUDE": 1}


def test_cli_tlog_on_every_link(tmp_path, capsys):
    from iap.cli.app import main

    tlogs = tmp_path / "tlog"
    eps = [Px4LikeEndpoint("udpin:127.0.0.1:0", i + 1).start() for i in range(3)]
    try:
        links = ",".join(f"udpout:127.0.0.1:{ep.port}" for ep in eps)
        code = main(
            [
                "px4-bridge",
                "paper-flight",
                "--links",
                links,
                "--no-realtime",
                "--duration",
                "1",
                "--gcs",
                "udpin:127.0.0.1:0",
                "--out",
                str(tmp_path / "out"),
                "--tlog",
                str(tlogs),
            ]
        )
    finally:
        for ep in eps:
            ep.close()
    out = capsys.readouterr()
    assert code == 0, out.err
    err = " ".join(out.err.split())  # rich wraps long lines
    assert "GCS link: mode AUTO_MISSION, 0 COMMAND_ACK sent" in err
    assert f".tlog files in {tlogs}" in err
    assert sorted(p.name for p in tlogs.iterdir()) == [
        "gcs.tlog",
        "link-0.tlog",
        "link-1.tlog",
        "link-2.tlog",
    ]
    assert (tlogs / "gcs.tlog").stat().st_size == 0  # udpin, nobody heard: nothing on the wire
    for i in range(3):
        log = read_tlog(tlogs / f"link-{i}.tlog")
        setpoints = [m for m in log if m.get_type() == "SET_ATTITUDE_TARGET"]
        assert len(setpoints) == 51 and all(m.target_system == i + 1 for m in setpoints)
        assert any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == i + 1 for m in log)
    port = free_udp_port()
    code = main(
        [
            "px4-endpoint",
            "--links",
            f"udpin:127.0.0.1:{port}",
            "--duration",
            "0.2",
            "--tlog",
            str(tlogs),
        ]
    )
    assert code == 0 and (tlogs / "endpoint-0.tlog").exists()


def test_an_unwritable_tlog_is_one_line(capsys):
    from iap.cli.app import main

    code = main(
        [
            "gcs-send",
            "udpout:127.0.0.1:9",
            "--position",
            "1,2,3",
            "--wait-ack",
            "0",
            "--tlog",
            "/proc/iap-no-such-dir",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert (
        err.startswith("error: option '--tlog': expected a writable file, got ")
        and "/proc/iap-no-such-dir/gcs-send.tlog" in err
    )
