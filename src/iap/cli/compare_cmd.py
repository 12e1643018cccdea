"""`iap compare SCENARIO --controllers gmpc,geometric,pid,lqr`: one scenario, many controllers."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    SpinnerColumn,
    TextColumn,
    TimeElapsedColumn,
)
from rich.table import Table

from iap.analysis.compare import (
    COMPARE_CAPTIONS,
    comparison_table,
    parse_controllers,
    run_comparison,
)
from iap.analysis.runner import REPORT_FILE, check_out_dir, clear_run_files
from iap.cli.console import new_console
from iap.cli.errors import OptionError, options
from iap.control.registry import CONTROLLER_KINDS, controller_entry
from iap.scenario.loader import load_with_options


@options({"out_dir": "--out", "controllers": "--controllers"})
def compare(
    scenario: str = typer.Argument(..., help="Built-in scenario name or a TOML file."),
    controllers: str = typer.Option(
        ",".join(CONTROLLER_KINDS),
        "--controllers",
        help="Comma-separated controller kinds (default: every registered kind).",
    ),
    out: Path | None = typer.Option(None, "--out", help="Output folder (runs/NAME-compare)."),
    duration: float | None = typer.Option(None, "--duration", help="Override duration_s (s)."),
    seed: int | None = typer.Option(None, "--seed", help="Override simulation.seed."),
    no_plots: bool = typer.Option(False, "--no-plots", help="Skip figures and report.html."),
    force: bool = typer.Option(
        False, "--force", help="Replace a comparison of another scenario in --out."
    ),
) -> None:
    """Fly one scenario with several controllers: table, overlaid plots, report.html.

    The folder holds only this comparison: a previous one's files are removed first (a
    comparison of another scenario in --out only with --force)."""
    kinds = parse_controllers(controllers)
    sc = load_with_options(scenario, duration_s=duration, seed=seed)
    out_dir = check_out_dir(out or Path("runs") / f"{sc.name}-compare")
    _clear_previous(out_dir, sc.name, force or out is None)  # default: named after it
    console = new_console(stderr=True)

    with Progress(
        SpinnerColumn(),
        TextColumn("{task.description}", markup=False),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("controllers"),
        TimeElapsedColumn(),
        console=console,
        transient=True,
        disable=not console.is_terminal,
    ) as bar:
        task = bar.add_task(sc.name, total=len(kinds))

        def announce(kind: str) -> None:  # one line per controller, the bar counts them
            done = kinds.index(kind)
            bar.update(task, completed=done, description=f"{sc.name} [{kind}]")
            console.print(f"flying {sc.name} with {kind} ({done + 1}/{len(kinds)}) ...")

        runs = run_comparison(sc, kinds, out_dir, progress=announce, plots=not no_plots)
    table = Table(title=f"{sc.name}: {' vs '.join(kinds)}")
    table.add_column("")
    for k in kinds:
        table.add_column(k)
    for label, cells in comparison_table(sc, runs).items():
        table.add_row(label, *(cells[k] for k in kinds))
    out_console = new_console()
    out_console.print(table)
    for r in runs:  # what each controller is (its registry line), then what it did
        about = controller_entry(r.kind).description
        out_console.print(f"[bold]{r.kind}[/bold] ({about}): {r.diagnosis['text']}")
    files = "comparison.json" if no_plots else "comparison.json, report.html"
    console.print(f"wrote {out_dir}/{files} and one folder per controller")


def _clear_previous(out_dir: Path, name: str, force: bool) -> None:
    """Remove a previous comparison's files (its table, report, overlays and the runs
    of every controller), so none is left beside this one's; refuse one of another
    scenario unless ``force``."""
    summary = out_dir / "comparison.json"
    if not summary.is_file():
        return
    try:
        previous = json.loads(summary.read_text()).get("scenario")
    except (OSError, ValueError, AttributeError):
        previous = None
    if previous != name and not force:
        raise OptionError(
            "--out",
            "a folder without another comparison (add --force to replace it)",
            f"{out_dir} (a comparison of {previous or 'an unreadable comparison.json'})",
        )
    for f in ("comparison.json", REPORT_FILE, *COMPARE_CAPTIONS):
        (out_dir / f).unlink(missing_ok=True)
    for kind in CONTROLLER_KINDS:
        if (out_dir / kind).is_dir():
            clear_run_files(out_dir / kind)
