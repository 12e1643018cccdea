"""`iap run SCENARIO_OR_FILE`: simulate and write summary, trajectory, plots, report."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import typer
from rich.console import Console

from iap.analysis.runner import REPORT_FILE, check_out_dir, check_run_dir, run_files_in, run_to_dir
from iap.cli.console import new_console, sim_progress
from iap.cli.errors import OptionError, options
from iap.cli.options import CONTROLLER_HELP, FORCE_HELP
from iap.scenario.loader import load_with_options
from iap.scenario.schema import scenario_warnings

#: Exit code of a finished run by its status (README "Exit codes").
EXIT_BY_STATUS = {
    "converged": 0,
    "not_converged": 0,
    "landed": 0,  # a controlled descent after a fault (docs/swarmlink.md): under control
    "diverged": 1,
    "lost_control": 1,
    "error": 1,
    "interrupted": 130,
}


def _g(x, unit: str = "") -> str:
    """A summary number for the console (None: '-')."""
    return "-" if x is None else f"{x:.3g}{unit}"


def print_outcome(
    console: Console, summary: dict, out_dir: Path, plots: bool = True, moving: bool | None = None
) -> None:
    """The one-line result, the warnings, and the files really written.

    ``moving``: the target is a trajectory (default: the summary has tracking figures);
    then the line gives the tracking errors, not a settling time."""
    settle = summary["settling_time_s"]
    if moving is None:
        moving = summary.get("tracking_rms_position_m") is not None
    if moving and summary.get("tracking_rms_position_m") is None:
        head = "tracking - (the run ended inside the target's ramp-in)"
    elif moving:
        head = (
            f"tracking RMS {_g(summary['tracking_rms_position_m'], ' m')} / "
            f"{_g(summary.get('tracking_rms_attitude_deg'), ' deg')}, max "
            f"{_g(summary.get('tracking_max_position_m'), ' m')}"
        )
    else:
        head = f"settling {'-' if settle is None else f'{settle:.2f} s'}"
    console.print(
        f"{summary['status']}: {head}, "
        f"final error {_g(summary['final_position_error_m'], ' m')} / "
        f"{_g(summary['final_attitude_error_deg'], ' deg')}, max speed "
        f"{_g(summary['max_speed_mps'], ' m/s')}, input violation "
        f"{_g(summary['max_input_violation'])}, wall {summary['wall_time_s']:.1f} s",
        markup=False,
        soft_wrap=True,
    )
    if summary.get("message") and summary["status"] != "converged":
        console.print(summary["message"], markup=False, soft_wrap=True)
    names = ("summary.json", "trajectory.csv", REPORT_FILE, "flight.mcap")
    files = [f for f in names if (out_dir / f).is_file()]
    console.print(f"wrote {out_dir}/{', '.join(files)}", markup=False, soft_wrap=True)
    if REPORT_FILE not in files:
        console.print(f"no {REPORT_FILE}: {_why_no_report(summary, plots)}", markup=False)


def _why_no_report(summary: dict, plots: bool) -> str:
    if not plots:
        return "--no-plots"
    if summary["status"] == "interrupted":
        return "interrupted"
    return f"{summary['outer_steps']} outer step(s) logged (a report needs at least 2)"


def print_warnings(console: Console, warnings: list[str]) -> None:
    for w in warnings:
        console.print(f"warning: {w}", markup=False, soft_wrap=True)


def out_dir_for_run(
    out: Path | None, default: Path, force: bool, run: tuple[str, str] | None = None
) -> tuple[Path, bool]:
    """(folder, replaces a previous run?). A folder holding another run (not of this
    scenario and controller) is refused without --force; the default folder is iap's
    own and is replaced. Replacing is always said (the caller prints it)."""
    if out is not None:
        return check_run_dir(out, force, run), bool(run_files_in(out))
    return check_out_dir(default), bool(run_files_in(default))


@options({"out_dir": "--out"})
def run(
    scenario: str | None = typer.Argument(None, help="Built-in scenario name or a TOML file."),
    controller: str | None = typer.Option(None, "--controller", help=CONTROLLER_HELP),
    out: Path | None = typer.Option(
        None,
        "--out",
        help="Output folder (default runs/NAME-KIND). A folder holding a run of another "
        "scenario or controller is refused unless --force; a previous run of the same "
        "one is replaced.",
    ),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
    duration: float | None = typer.Option(None, "--duration", help="Override duration_s (s)."),
    seed: int | None = typer.Option(None, "--seed", help="Override simulation.seed."),
    no_plots: bool = typer.Option(False, "--no-plots", help="Skip figures and report.html."),
    from_campaign: Path | None = typer.Option(
        None, "--from-campaign", help="Replay a run of the campaign in this folder."
    ),
    index: int | None = typer.Option(None, "--index", help="Run index to replay."),
    log: Literal["mcap", "none"] | None = typer.Option(
        None,
        "--log",
        help="Viewer log: mcap = DIR/flight.mcap for Foxglove (docs/foxglove.md). "
        "Default: mcap with the report, none with --no-plots.",
    ),
) -> None:
    """Fly a scenario in the full simulator and write its report.

    Exit code: 0 finished (converged or not), 1 diverged, lost control or error, 2 bad
    input, 130 interrupted (summary.json written with status "interrupted")."""
    if from_campaign is not None or index is not None:
        from iap.cli.replay import replay

        return replay(scenario, from_campaign, index, out, no_plots, force)
    if scenario is None:
        raise OptionError("SCENARIO", "a built-in scenario name or a TOML file", None)
    sc = load_with_options(scenario, controller=controller, duration_s=duration, seed=seed)
    default = Path("runs") / f"{sc.name}-{sc.controller.kind}"
    out_dir, replacing = out_dir_for_run(out, default, force, (sc.name, sc.controller.kind))
    if sc.controller.kind == "gmpc":  # gains without terminal sets: named, like `iap check`
        from iap.cli.check_cmd import gmpc_terminal_sets, sc_source
        from iap.model.active_set import planning_model

        gmpc_terminal_sets(sc, planning_model(sc), sc_source(scenario))
    console = new_console(stderr=True)
    if replacing:
        console.print(f"replacing the previous run in {out_dir}", markup=False, soft_wrap=True)
    print_warnings(console, scenario_warnings(sc))
    with sim_progress(console, f"{sc.name} [{sc.controller.kind}]") as bar:
        task = bar.add_task("sim", total=sc.duration_s)
        summary = run_to_dir(
            sc, out_dir, progress=lambda t: bar.update(task, completed=t), plots=not no_plots
        )
    if (log or ("none" if no_plots else "mcap")) == "mcap" and summary["outer_steps"] > 0:
        from iap.analysis.mcap_log import write_run_dir_mcap

        write_run_dir_mcap(out_dir)  # named on the one "wrote" line below
    moving = sc.target.trajectory is not None
    print_outcome(console, summary, out_dir, plots=not no_plots, moving=moving)
    code = EXIT_BY_STATUS.get(summary["status"], 1)
    if code:
        raise typer.Exit(code)
