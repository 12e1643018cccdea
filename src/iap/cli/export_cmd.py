"""`iap export-solver SCENARIO DIR`: the scenario's MPC as C with a replay driver."""

from __future__ import annotations

from pathlib import Path

import typer

from iap.cli.errors import OptionError, options
from iap.scenario.loader import load_with_options


@options({"out_dir": "DIR"})
def export_solver(
    scenario: str = typer.Argument(..., help="Built-in scenario name or a TOML file (gmpc)."),
    out: Path = typer.Argument(..., help="Folder to write (new, or empty; --force to reuse)."),
    duration: float | None = typer.Option(
        None, "--duration", help="Seconds of closed loop to record (default: the scenario's)."
    ),
    force: bool = typer.Option(False, "--force", help="Write into a folder that has files."),
) -> None:
    """Write the scenario's generated MPC solvers, a C driver (no Python) and a recorded
    closed loop. Build with `bash build.sh` in DIR; `./replay` replays the loop, times
    every solve and checks the commands against the Python controller's (table + one
    JSON line; exit code 0 when they match to 1e-9). docs/export-solver.md."""
    from iap.analysis.runner import check_out_dir
    from iap.export.solver_export import export_solver as run_export

    sc = load_with_options(scenario, duration_s=duration)
    if sc.controller.kind != "gmpc":
        raise OptionError("SCENARIO", "a scenario flown by gmpc", sc.controller.kind)
    out_dir = check_out_dir(out)
    if out_dir.is_dir() and any(out_dir.iterdir()) and not force:
        raise OptionError("DIR", "a new or empty folder (or --force)", str(out_dir))
    result = run_export(sc, out_dir)
    typer.echo(
        f"wrote {out_dir}: {len(result.solvers)} solvers, {result.steps} outer steps "
        f"({result.solves} solves) recorded; build: cd {out_dir} && bash build.sh && ./replay"
    )
