"""`iap px4-bridge` end to end: the closed loop mirrored to PX4-like endpoints on loopback."""

import json
import math
import socket
import threading
import time

import numpy as np
import pytest

from iap.analysis.plots import load_trajectory
from iap.cli.app import main
from iap.px4.bridge import LinkSpec, Px4Bridge
from iap.px4.endpoint import Px4LikeEndpoint
from iap.px4.gcs import GcsTargetSource, StickMap
from iap.px4.gcs_send import GcsSender
from iap.px4.mavlink import Signing
from iap.px4.run import run_bridge
from iap.px4.thrust_map import ThrustMap
from iap.reference import Reference
from iap.scenario.loader import load_scenario, with_overrides
from iap.so3 import exp_so3, matrix_from_quat_wxyz

KEY_HEX = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff"


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def wait_until(cond, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not cond():
        time.sleep(0.01)
    return cond()


@pytest.fixture
def endpoints():
    eps = [Px4LikeEndpoint("udpin:127.0.0.1:0", i + 1).start() for i in range(3)]
    yield eps
    for ep in eps:
        ep.close()


def short_flight(duration_s=2.0):
    return with_overrides(load_scenario("paper-flight"), duration_s=duration_s)


def test_every_outer_step_reaches_its_px4_with_the_loops_attitude_command(endpoints, tmp_path):
    links = [LinkSpec(f"udpout:127.0.0.1:{ep.port}", i + 1) for i, ep in enumerate(endpoints)]
    rep = run_bridge(short_flight(), links, tmp_path, realtime=False)
    assert rep["status"] == "completed" and rep["outer_steps"] == 101
    tr = load_trajectory(tmp_path / "trajectory.csv")
    for i, ep in enumerate(endpoints):
        assert wait_until(lambda ep=ep: ep.snapshot()[1]["accepted"] == 101)
        received, counts, _ = ep.snapshot()
        assert counts["wrong_target"] == 0 and counts["bad_frames"] == 0
        # the i-th PX4 got the i-th sub-UAV's commanded attitude of every step, in order
        q_sent = np.array([r.fields["q"] for r in received])
        q_log = np.stack([tr[f"cmd{i + 1}_q_{a}"] for a in "wxyz"], axis=1)
        np.testing.assert_allclose(q_sent, q_log, atol=1e-6)  # float32 wire, 9-digit CSV
        assert all(r.fields["target_system"] == i + 1 for r in received)
        assert all(0.0 < r.fields["thrust"] < 1.0 for r in received)
        st = rep["links"][i]
        assert st["setpoints_sent"] == 101 and st["healthy"]
        assert st["heartbeat_received"] >= 1 and st["attitude_received"] >= 1
        assert st["px4_armed"] and st["px4_offboard"] and st["heartbeat_losses"] == 0
        assert st["attitude_error_mean_deg"] is not None
    saved = json.loads((tmp_path / "px4_bridge.json").read_text())
    assert (
        saved["links"][0]["setpoints_sent"] == 101 and saved["final"]["target_source"] == "scenario"
    )


def test_endpoint_tracks_a_held_setpoint_and_the_bridge_measures_it(endpoints):
    """Hold one attitude; the PX4-like endpoint converges and the reported error drops."""
    ep = endpoints[0]
    R = exp_so3(np.array([0.3, 0.0, 0.5]))
    with Px4Bridge([LinkSpec(f"udpout:127.0.0.1:{ep.port}", 1)], [ThrustMap(35.0)]) as br:

        def settled():
            br.send(R[None], np.array([15.0]))
            st = br.stats()[0]
            return st["attitude_error_last_deg"] is not None and st["attitude_error_last_deg"] < 0.1

        assert wait_until(settled, timeout_s=10.0)
        assert br.stats()[0]["attitude_error_max_deg"] > 1.0  # it started level
    _, _, R_ep = ep.snapshot()
    assert math.degrees(np.arccos(np.clip((np.trace(R_ep.T @ R) - 1) / 2, -1, 1))) < 0.1


def test_signed_run_and_a_gcs_target_in_real_time(tmp_path):
    """Signed links (require), a GCS on its own link, real-time pacing (no timing checks)."""
    key = bytes.fromhex(KEY_HEX)
    eps = [
        Px4LikeEndpoint("udpin:127.0.0.1:0", i + 1, signing=Signing(key, "require")).start()
        for i in range(3)
    ]
    gport = free_udp_port()
    sender = []

    def on_step(t, bridge, gcs):
        if not sender:
            sender.append(GcsSender(f"udpout:127.0.0.1:{gport}"))
            sender[0].send_position_target((0.2, 0.0, -0.1))

    try:
        rep = run_bridge(
            short_flight(0.6),
            [LinkSpec(f"udpout:127.0.0.1:{ep.port}", i + 1) for i, ep in enumerate(eps)],
            tmp_path,
            realtime=True,
            signing=[Signing(key, "require")] * 3,
            gcs_url=f"udpin:127.0.0.1:{gport}",
            on_step=on_step,
        )
        for ep in eps:
            assert wait_until(lambda ep=ep: ep.snapshot()[1]["accepted"] == rep["outer_steps"])
            received, counts, _ = ep.snapshot()
            assert all(r.signed for r in received) and counts["bad_frames"] == 0
    finally:
        for ep in eps:
            ep.close()
        for s in sender:
            s.close()
    assert rep["status"] == "completed" and isinstance(rep["late_steps"], int)
    for st in rep["links"]:
        assert st["signing_mode"] == "require" and st["signing"]["rejected"] == 0
        assert st["signing"]["signed_good"] >= 1 and st["bad_frames"] == 0
    assert rep["gcs"]["position_targets"] == 1
    assert rep["final"]["target_source"] == "gcs"
    assert rep["final"]["target_position_m"] == pytest.approx([0.2, 0.0, -0.1], abs=1e-6)
    rows = (tmp_path / "gcs_target.csv").read_text().splitlines()
    assert rows[0].startswith("t_s,pd_x_m") and len(rows) > 2


# ---- the command line -----------------------------------------------------------------
def test_cli_px4_bridge_runs_and_reports(endpoints, tmp_path, capsys):
    links = ",".join(f"udpout:127.0.0.1:{ep.port}" for ep in endpoints)
    code = main(
        [
            "px4-bridge",
            "paper-flight",
            "--links",
            links,
            "--no-realtime",
            "--duration",
            "1",
            "--hover-throttle",
            "0.5",
            "--out",
            str(tmp_path),
        ]
    )
    out = capsys.readouterr()
    assert code == 0, out.err
    rep = json.loads((tmp_path / "px4_bridge.json").read_text())
    assert [d["setpoints_sent"] for d in rep["links"]] == [51, 51, 51]
    k = rep["links"][0]["thrust_map"]["curvature"]
    assert k == pytest.approx((0.5 - 1.58 * 9.81 / 35.0) / 0.25)
    assert "paper-flight: completed" in out.out


@pytest.mark.parametrize(
    "args, message",
    [
        (["--links", "udpout:127.0.0.1:14540"], "option '--links': expected 3 links"),
        (["--links", "udpout:localhost,b,c"], "option '--links[0]': expected HOST:PORT"),
        (["--links", "a:1,b:2,c:3"], "option '--links[0]': expected udpin:HOST:PORT"),
        (
            [
                "--links",
                "udpout:127.0.0.1:1,udpout:127.0.0.1:2,udpout:127.0.0.1:3",
                "--sysids",
                "1,2",
            ],
            "option '--sysids': expected 3 comma-separated integers",
        ),
        (
            [
                "--links",
                "udpout:127.0.0.1:1,udpout:127.0.0.1:2,udpout:127.0.0.1:3",
                "--signing",
                "require",
            ],
            "option '--signing-key': expected 1 key or 3 keys",
        ),
        (
            [
                "--links",
                "udpout:127.0.0.1:1,udpout:127.0.0.1:2,udpout:127.0.0.1:3",
                "--signing",
                "require",
                "--signing-key",
                "abc",
            ],
            "expected 64 hex digits",
        ),
        (
            [
                "--links",
                "udpout:127.0.0.1:1,udpout:127.0.0.1:2,udpout:127.0.0.1:3",
                "--signing",
                "maybe",
            ],
            "option '--signing': expected one of",
        ),
        (
            [
                "--links",
                "udpout:127.0.0.1:1,udpout:127.0.0.1:2,udpout:127.0.0.1:3",
                "--hover-throttle",
                "0.95",
            ],
            "option '--hover-throttle'",
        ),
        (
            ["--links", "udpout:127.0.0.1:1,udpout:127.0.0.1:2,udpout:127.0.0.1:3", "--speed", "0"],
            "option '--speed'",
        ),
    ],
)
def test_cli_px4_bridge_bad_input_is_one_line(args, message, capsys):
    code = main(["px4-bridge", "paper-flight", *args, "--duration", "0.1"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("error: ") and message in err and err.count("\n") == 1, err


def test_cli_gcs_send_gets_the_echo(capsys):
    src = GcsTargetSource("udpin:127.0.0.1:0", np.zeros(3), StickMap(2.0, math.radians(35.0)))
    ref = Reference(p_m=np.zeros(3), R=np.eye(3))
    stop = threading.Event()

    def serve():
        while not stop.is_set():
            src.reference(0.0, ref)
            time.sleep(0.005)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    try:
        code = main(
            [
                "gcs-send",
                f"udpout:127.0.0.1:{src.port}",
                "--position",
                "1,2,-3",
                "--yaw-deg",
                "45",
                "--wait-ack",
                "5",
            ]
        )
        out = capsys.readouterr().out
        assert code == 0 and "x=1.000 y=2.000 z=-3.000 m, yaw=45.00 deg" in out
        code = main(
            [
                "gcs-send",
                f"udpout:127.0.0.1:{src.port}",
                "--sticks",
                "0,0,500,0",
                "--for",
                "0.1",
                "--wait-ack",
                "5",
            ]
        )
        assert code == 0 and src.counts["manual_controls"] >= 1
    finally:
        stop.set()
        th.join()
        src.close()
    assert src.p_mp_m == pytest.approx([1.0, 2.0, -3.0])
    assert np.allclose(
        src.R_target,
        matrix_from_quat_wxyz([math.cos(math.pi / 8), 0.0, 0.0, math.sin(math.pi / 8)]),
        atol=1e-6,
    )


@pytest.mark.parametrize(
    "args, message",
    [
        (["--position", "1,2"], "option '--position': expected 3 comma-separated"),
        (["--sticks", "1,2,3"], "option '--sticks': expected 4 or 6"),
        ([], "expected at least one"),
        (["--position", "1,2,3", "--signing-key", "zz"], "option '--signing-key'"),
    ],
)
def test_cli_gcs_send_bad_input(args, message, capsys):
    code = main(["gcs-send", "udpout:127.0.0.1:9", *args, "--wait-ack", "0"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: ") and message in err, err


def test_cli_px4_endpoint_serves_for_a_while(capsys):
    port = free_udp_port()
    code = main(["px4-endpoint", "--links", f"udpin:127.0.0.1:{port}", "--duration", "0.2"])
    assert code == 0 and "setpoints" in capsys.readouterr().out


def test_serial_links_take_their_baud_rate_and_a_missing_device_is_one_line(capsys):
    from iap.cli.px4_options import split_links as _split_links
    from iap.px4.mavlink import Px4Error, check_url, open_link

    assert _split_links(["/dev/ttyTHS1,921600,/dev/ttyUSB0", "udpout:127.0.0.1:5"]) == [
        "/dev/ttyTHS1,921600",
        "/dev/ttyUSB0",
        "udpout:127.0.0.1:5",
    ]
    assert check_url("/dev/ttyUSB0,57600", "x") == "/dev/ttyUSB0,57600"
    with pytest.raises(Px4Error, match="integer baud rate"):
        check_url("/dev/ttyUSB0,fast", "x")
    with pytest.raises(Px4Error, match=r"field 'links\[1\]': expected a link that can be opened"):
        open_link("/dev/ttyIAP-NO-SUCH-DEVICE", 200, 191, field="links[1]")
    code = main(
        [
            "px4-bridge",
            "paper-flight",
            "--links",
            "udpout:127.0.0.1:9,/dev/ttyIAP-NO-SUCH-DEVICE,57600,udpout:127.0.0.1:9",
            "--duration",
            "0.1",
            "--no-realtime",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "error: option '--links[1]': expected a link that can be opened" in err
