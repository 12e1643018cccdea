"""`iap px4-endpoint`: a PX4-like MAVLink endpoint (a stand-in vehicle for the bridge)."""

from __future__ import annotations

import math
import time
from pathlib import Path

import typer
from rich.table import Table

from iap.cli.console import new_console
from iap.cli.errors import OptionError, options
from iap.cli.px4_options import (
    PX4_OPTIONS,
    ints,
    signings,
    split_links,
)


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
    urls = split_links(links)
    ids = ints(sysids, len(urls), "--sysids", list(range(1, len(urls) + 1)))
    signs = signings(signing, signing_key, len(urls))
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
