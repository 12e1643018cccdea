"""`iap px4-bridge`, `iap px4-endpoint`, `iap gcs-send`: the PX4 / MAVLink side.

pymavlink is imported only when one of these commands runs, so the other subcommands
do not pay for it (docs/px4-bridge.md has the frames, fields and SITL commands).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import typer
from rich.table import Table

from iap.cli.console import new_console, sim_progress
from iap.cli.errors import OptionError, options
from iap.cli.options import CONTROLLER_HELP
from iap.scenario.loader import load_with_options


def _split(values: list[str] | None) -> list[str]:
    """Items of a repeatable, comma-separable option."""
    out: list[str] = []
    for v in values or []:
        out += [s.strip() for s in v.split(",") if s.strip()]
    return out


def _split_links(values: list[str] | None) -> list[str]:
    """Link addresses; a number right after a serial device is its baud rate."""
    out: list[str] = []
    for item in _split(values):
        if item.isdigit() and out and out[-1].startswith("/dev/") and "," not in out[-1]:
            out[-1] += "," + item
        else:
            out.append(item)
    return out


def _ints(text: str | None, n: int, field: str, default: list[int]) -> list[int]:

    if text is None:
        return default
    items = [s.strip() for s in text.split(",")]
    if len(items) != n or not all(s.isdigit() for s in items):
        raise OptionError(field, f"{n} comma-separated integers (one per link)", text)
    return [int(s) for s in items]


def _floats(text: str, n: int, field: str) -> list[float]:

    try:
        vals = [float(s) for s in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise OptionError(field, f"{n} comma-separated finite numbers", text)
    return vals


def _signings(mode: str, keys: list[str] | None, n: int, field: str = "--signing-key"):
    """One Signing per link (or None each) from the mode and 1 or n keys."""
    from iap.px4.mavlink import SIGNING_MODES, Signing, parse_signing_key

    if mode not in SIGNING_MODES:
        raise OptionError("--signing", f"one of {SIGNING_MODES}", mode)
    items = _split(keys)
    if mode == "off":
        if items:
            raise OptionError("--signing", "'sign' or 'require' when a key is given", mode)
        return [None] * n
    if len(items) not in (1, n):
        raise OptionError(
            field, f"1 key or {n} keys (one per link) with --signing {mode}", len(items)
        )
    parsed = [parse_signing_key(k, field) for k in items]
    parsed = parsed * n if len(parsed) == 1 else parsed
    return [Signing(k, mode) for k in parsed]


def _check_out_dir(path):
    from iap.sim.runner import check_out_dir

    return check_out_dir(path)


#: The bridge's settings -> the options that set them (library errors name the setting).
PX4_OPTIONS = {
    "speed": "--speed",
    "links": "--links",
    "signing": "--signing",
    "signing_key": "--signing-key",
    "hover_throttle": "--hover-throttle",
    "stick_deadband": "--stick-deadband",
    "tlog": "--tlog",
    "out_dir": "--out",
    "gcs": "--gcs",
    "yaw_rate_max_deg": "--yaw-rate-max-deg",
    "tilt_rate_max_deg": "--tilt-rate-max-deg",
    "stick_timeout": "--stick-timeout",
}


@options(PX4_OPTIONS)
def px4_bridge(
    scenario: str = typer.Argument(..., help="Built-in scenario name or a TOML file."),
    links: list[str] = typer.Option(
        ...,
        "--links",
        help="One MAVLink address per sub-UAV, comma-separated "
        "(udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, /dev/ttyX[,BAUD]).",
    ),
    sysids: str | None = typer.Option(
        None, "--sysids", help="PX4 system ids, one per link (default 1,2,...,n)."
    ),
    compid: int = typer.Option(1, "--compid", help="PX4 component id (1 = autopilot)."),
    source_system: int = typer.Option(200, "--source-system", help="The bridge's system id."),
    hover_throttle: float | None = typer.Option(
        None,
        "--hover-throttle",
        help="PX4's normalised hover thrust of one sub-UAV flying alone (MPC_THR_HOVER); "
        "calibrates the quadratic thrust map. Default: linear map T/thrust_max_n.",
    ),
    signing: str = typer.Option("off", "--signing", help="off | sign | require."),
    signing_key: list[str] | None = typer.Option(
        None, "--signing-key", help="64 hex digits or pass:PHRASE; 1 for all links or 1 per link."
    ),
    gcs: str | None = typer.Option(
        None, "--gcs", help="Ground-station link for run-time targets, e.g. udpin:0.0.0.0:14550."
    ),
    gcs_sysid: int = typer.Option(1, "--gcs-sysid", help="The platform's system id on --gcs."),
    gcs_signing: str = typer.Option("off", "--gcs-signing", help="off | sign | require."),
    gcs_signing_key: str | None = typer.Option(None, "--gcs-signing-key", help="Key of --gcs."),
    stick_deadband: float = typer.Option(0.05, "--stick-deadband", help="Fraction of full stick."),
    yaw_rate_max_deg: float = typer.Option(30.0, "--yaw-rate-max-deg", help="Full yaw stick."),
    tilt_rate_max_deg: float = typer.Option(15.0, "--tilt-rate-max-deg", help="Full s/t stick."),
    realtime: bool = typer.Option(True, "--realtime/--no-realtime", help="Pace to wall time."),
    speed: float = typer.Option(1.0, "--speed", help="Real-time factor with --realtime."),
    wait_heartbeat: float = typer.Option(
        0.0, "--wait-heartbeat", help="Seconds to wait for every PX4's HEARTBEAT first."
    ),
    heartbeat_timeout: float = typer.Option(
        3.0, "--heartbeat-timeout", help="A link is lost after this long without HEARTBEAT (s)."
    ),
    controller: str | None = typer.Option(None, "--controller", help=CONTROLLER_HELP),
    duration: float | None = typer.Option(None, "--duration", help="Override duration_s (s)."),
    out: Path | None = typer.Option(None, "--out", help="Output folder (default runs/NAME-px4)."),
    tlog: Path | None = typer.Option(
        None,
        "--tlog",
        help="Write a .tlog of every link into this folder "
        "(link-<i>.tlog, gcs.tlog; QGroundControl and MAVExplorer open them).",
    ),
) -> None:
    """Fly a scenario in the simulator and mirror each sub-UAV's setpoint to its PX4."""
    from iap.px4.bridge import LinkSpec
    from iap.px4.run import check_inputs, run_bridge

    sc = load_with_options(scenario, controller=controller, duration_s=duration)
    urls = _split_links(links)
    n = len(urls)
    ids = _ints(sysids, n, "--sysids", list(range(1, n + 1)))
    specs = [LinkSpec(u, s, compid) for u, s in zip(urls, ids, strict=True)]
    signs = _signings(signing, signing_key, n)
    gcs_options = None
    if gcs is not None:
        gcs_sign = _signings(
            gcs_signing, [gcs_signing_key] if gcs_signing_key else None, 1, "--gcs-signing-key"
        )[0]
        gcs_options = {
            "system_id": gcs_sysid,
            "signing": gcs_sign,
            "deadband": stick_deadband,
            "yaw_rate_max_radps": math.radians(yaw_rate_max_deg),
            "tilt_rate_max_radps": math.radians(tilt_rate_max_deg),
        }
    check_inputs(sc, specs, hover_throttle, speed)
    out_dir = _check_out_dir(out or Path("runs") / f"{sc.name}-px4")
    console = new_console(stderr=True)
    pace = f"real time x{speed:g}" if realtime else "as fast as possible"
    console.print(f"{sc.name}: {n} PX4 link(s), {pace}{', GCS on ' + gcs if gcs else ''}")
    with sim_progress(console, f"{sc.name} [{sc.controller.kind}] -> PX4") as bar:
        task = bar.add_task("sim", total=sc.duration_s)
        rep = run_bridge(
            sc,
            specs,
            out_dir,
            realtime=realtime,
            speed=speed,
            hover_throttle=hover_throttle,
            signing=signs,
            gcs_url=gcs,
            gcs_options=gcs_options,
            wait_heartbeat_s=wait_heartbeat,
            heartbeat_timeout_s=heartbeat_timeout,
            tlog_dir=tlog,
            progress=lambda t: bar.update(task, completed=t),
        )
    t = Table(
        "link",
        "sys",
        "sent",
        "ATT",
        "HB",
        "lost",
        "bad",
        "err deg mean/max",
        "ok",
        title=f"{rep['scenario']}: {rep['status']} after {rep['simulated_s']:.2f} s",
        caption="ATT, HB: ATTITUDE, HEARTBEAT received; lost: heartbeat losses; "
        "bad: frames rejected (CRC, signature)",
    )
    for d in rep["links"]:
        mean, mx = d["attitude_error_mean_deg"], d["attitude_error_max_deg"]
        t.add_row(
            d["url"],
            str(d["target_system"]),
            str(d["setpoints_sent"]),
            str(d["attitude_received"]),
            str(d["heartbeat_received"]),
            str(d["heartbeat_losses"]),
            str(d["bad_frames"]),
            "-" if mean is None else f"{mean:.2f} / {mx:.2f}",
            "yes" if d["healthy"] else "no",
        )
    new_console().print(t)
    if rep["final"]:
        f = rep["final"]
        console.print(
            f"final error to the {f['target_source']} target: {f['position_error_m']:.3g} m, "
            f"{f['attitude_error_deg']:.3g} deg"
        )
    if rep["gcs"]:
        g = rep["gcs"]
        console.print(
            f"GCS: {g['position_targets']} position, {g['attitude_targets']} attitude, "
            f"{g['manual_controls']} MANUAL_CONTROL accepted; rejected {g['rejected'] or 0}"
        )
        v = g["vehicle"]
        console.print(
            f"GCS link: mode {v['mode']}, {v['acks_sent']} COMMAND_ACK sent "
            f"{v['commands'] or ''}, {v['pings_answered']} PING answered; "
            f"unsupported {v['unsupported_messages'] or 0}"
        )
    tlogs = f"; .tlog files in {tlog}" if tlog is not None else ""
    console.print(f"wrote {out_dir}/px4_bridge.json, trajectory.csv{tlogs}")


@options(PX4_OPTIONS)
def px4_endpoint(
    links: list[str] = typer.Option(
        ..., "--links", help="Addresses to serve, comma-separated (e.g. udpin:0.0.0.0:14540)."
    ),
    sysids: str | None = typer.Option(None, "--sysids", help="System ids (default 1..n)."),
    time_constant: float = typer.Option(
        0.05, "--time-constant", help="First-order attitude tracking time constant (s)."
    ),
    signing: str = typer.Option("off", "--signing", help="off | sign | require."),
    signing_key: list[str] | None = typer.Option(None, "--signing-key", help="As px4-bridge."),
    duration: float = typer.Option(0.0, "--duration", help="Seconds to run (0: until Ctrl-C)."),
    tlog: Path | None = typer.Option(
        None, "--tlog", help="Write endpoint-<i>.tlog of each link into this folder."
    ),
) -> None:
    """Serve PX4-like MAVLink peers (not PX4): for trying px4-bridge without hardware."""
    from iap.px4.endpoint import Px4LikeEndpoint

    if not (math.isfinite(time_constant) and time_constant > 0):
        raise OptionError("--time-constant", "a positive time in s", time_constant)
    urls = _split_links(links)
    ids = _ints(sysids, len(urls), "--sysids", list(range(1, len(urls) + 1)))
    signs = _signings(signing, signing_key, len(urls))
    eps = []
    try:
        for i, (u, s, sg) in enumerate(zip(urls, ids, signs, strict=True)):
            eps.append(
                Px4LikeEndpoint(
                    u,
                    s,
                    time_constant_s=time_constant,
                    signing=sg,
                    link_id=i,
                    tlog=None if tlog is None else tlog / f"endpoint-{i}.tlog",
                ).start()
            )
        new_console(stderr=True).print(f"serving {len(eps)} PX4-like endpoint(s); Ctrl-C stops")
        t_end = time.monotonic() + duration if duration > 0 else math.inf
        try:
            while time.monotonic() < t_end:
                time.sleep(0.1)
        except KeyboardInterrupt:
            pass
    finally:
        for ep in eps:
            ep.close()
    t = Table("link", "sysid", "setpoints", "wrong target", "rejected", "ATTITUDE sent")
    for u, s, ep in zip(urls, ids, eps, strict=False):
        _, c, _ = ep.snapshot()
        t.add_row(
            u,
            str(s),
            str(c["accepted"]),
            str(c["wrong_target"]),
            str(c["bad_frames"]),
            str(c["attitude_sent"]),
        )
    new_console().print(t)


@options(PX4_OPTIONS)
def gcs_send(
    url: str = typer.Argument(..., help="Where the platform listens, e.g. udpout:127.0.0.1:14550."),
    sysid: int = typer.Option(1, "--sysid", help="The platform's system id."),
    position: str | None = typer.Option(None, "--position", help="Target x,y,z (m, NED)."),
    offset: bool = typer.Option(False, "--offset", help="--position is an offset from the target."),
    yaw_deg: float | None = typer.Option(None, "--yaw-deg", help="Target heading (deg)."),
    attitude_rotvec: str | None = typer.Option(
        None, "--attitude-rotvec", help="Target attitude as a rotation vector a,b,c (rad)."
    ),
    sticks: str | None = typer.Option(
        None, "--sticks", help="MANUAL_CONTROL x,y,z,r[,s,t] (z: 0..1000, 500 = hold)."
    ),
    for_s: float = typer.Option(1.0, "--for", help="Seconds to repeat --sticks."),
    rate_hz: float = typer.Option(10.0, "--rate-hz", help="MANUAL_CONTROL rate."),
    signing_key: str | None = typer.Option(None, "--signing-key", help="Sign with this key."),
    wait_ack: float = typer.Option(
        2.0, "--wait-ack", help="Seconds to wait for the platform's echo (0: do not wait)."
    ),
    tlog: Path | None = typer.Option(
        None, "--tlog", help="Write gcs-send.tlog of the link into this folder."
    ),
) -> None:
    """Send the platform a target (position / attitude) or stick input over MAVLink."""
    from iap.px4.gcs_send import GcsSender
    from iap.px4.mavlink import mavlink2
    from iap.so3 import matrix_from_rotvec

    if position is None and attitude_rotvec is None and sticks is None and yaw_deg is None:
        raise OptionError("--position/--yaw-deg/--attitude-rotvec/--sticks", "at least one", None)
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise OptionError("--rate-hz", "a positive rate", rate_hz)
    stick_vals = None
    if sticks is not None:
        n_axes = len(sticks.split(","))
        if n_axes not in (4, 6):
            raise OptionError("--sticks", "4 or 6 comma-separated integers x,y,z,r[,s,t]", sticks)
        stick_vals = [int(round(v)) for v in _floats(sticks, n_axes, "--sticks")]
    sign = _signings("sign", [signing_key], 1)[0] if signing_key else None
    gs = GcsSender(url, sysid, signing=sign, tlog=None if tlog is None else tlog / "gcs-send.tlog")
    console = new_console()
    try:
        gs.heartbeat()
        if position is not None or yaw_deg is not None:
            p = _floats(position, 3, "--position") if position is not None else [0.0, 0.0, 0.0]
            frame = mavlink2.MAV_FRAME_LOCAL_OFFSET_NED if offset else mavlink2.MAV_FRAME_LOCAL_NED
            gs.send_position_target(
                p,
                None if yaw_deg is None else math.radians(yaw_deg),
                frame,
                ignore_axes=(position is None,) * 3,
            )
        if attitude_rotvec is not None:
            rotvec = _floats(attitude_rotvec, 3, "--attitude-rotvec")
            gs.send_attitude_target(matrix_from_rotvec(rotvec))
        if stick_vals is not None:
            x, y, z, r, *st = stick_vals
            t_end = time.monotonic() + for_s
            while True:
                gs.send_manual_control(x, y, z, r, *(st or [None, None]))
                if time.monotonic() >= t_end:
                    break
                time.sleep(1.0 / rate_hz)
        if wait_ack > 0:
            ack = gs.wait_for("POSITION_TARGET_LOCAL_NED", wait_ack)
            if ack is None:
                console.print(f"no echo from system {sysid} within {wait_ack:g} s")
                raise typer.Exit(1)
            console.print(
                f"target in force: x={ack.x:.3f} y={ack.y:.3f} z={ack.z:.3f} m, "
                f"yaw={math.degrees(ack.yaw):.2f} deg"
            )
    finally:
        gs.close()
