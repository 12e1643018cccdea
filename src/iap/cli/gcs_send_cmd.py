"""`iap gcs-send`: send ground-station targets (position, attitude, sticks) over MAVLink."""

from __future__ import annotations

import math
import time
from pathlib import Path

import typer

from iap.cli.console import new_console
from iap.cli.errors import OptionError, options
from iap.cli.px4_options import (
    PX4_OPTIONS,
    floats,
    signings,
)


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
        stick_vals = [int(round(v)) for v in floats(sticks, n_axes, "--sticks")]
    sign = signings("sign", [signing_key], 1)[0] if signing_key else None
    gs = GcsSender(url, sysid, signing=sign, tlog=None if tlog is None else tlog / "gcs-send.tlog")
    console = new_console()
    try:
        gs.heartbeat()
        if position is not None or yaw_deg is not None:
            p = floats(position, 3, "--position") if position is not None else [0.0, 0.0, 0.0]
            frame = mavlink2.MAV_FRAME_LOCAL_OFFSET_NED if offset else mavlink2.MAV_FRAME_LOCAL_NED
            gs.send_position_target(
                p,
                None if yaw_deg is None else math.radians(yaw_deg),
                frame,
                ignore_axes=(position is None,) * 3,
            )
        if attitude_rotvec is not None:
            rotvec = floats(attitude_rotvec, 3, "--attitude-rotvec")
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
