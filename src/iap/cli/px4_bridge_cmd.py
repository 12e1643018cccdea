"""`iap px4-bridge`: fly a scenario with each sub-UAV's setpoints mirrored to a PX4 over MAVLink."""

from __future__ import annotations

import math
from pathlib import Path

import typer
from rich.table import Table

from iap.cli.console import new_console, sim_progress
from iap.cli.errors import options
from iap.cli.options import CONTROLLER_HELP
from iap.cli.px4_options import (
    PX4_OPTIONS,
    check_out_dir,
    ints,
    signings,
    split_links,
)
from iap.scenario.loader import load_with_options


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
    urls = split_links(links)
    n = len(urls)
    ids = ints(sysids, n, "--sysids", list(range(1, n + 1)))
    specs = [LinkSpec(u, s, compid) for u, s in zip(urls, ids, strict=True)]
    signs = signings(signing, signing_key, n)
    gcs_options = None
    if gcs is not None:
        gcs_sign = signings(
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
    out_dir = check_out_dir(out or Path("runs") / f"{sc.name}-px4")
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
