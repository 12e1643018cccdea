"""`iap campaign SCENARIO --runs N`: a Monte Carlo campaign on Dask, streamed to Parquet."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from iap.analysis.runner import check_out_dir
from iap.campaign.sampling import CampaignSpec, check_fields, parse_groups, parse_vary
from iap.cli.console import new_console
from iap.cli.errors import OptionError, options
from iap.cli.options import CONTROLLER_HELP
from iap.scenario.loader import load_with_options

#: Largest --runs (a campaign of a million runs is days on a cluster; more is a typo).
MAX_RUNS = 1_000_000


#: Campaign settings -> the option that sets them (library errors name the setting).
CAMPAIGN_OPTIONS = {
    "vary": "--vary",
    "randomize": "--randomize",
    "folder": "--out",
    "resume": "--resume",
    "scheduler": "--scheduler",
    "out_dir": "--out",
}


@options(CAMPAIGN_OPTIONS)
def campaign(
    scenario: str = typer.Argument(..., help="Built-in scenario name or a TOML file."),
    runs: int = typer.Option(..., "--runs", help="Number of runs (indices 0 .. N-1)."),
    seed: int = typer.Option(0, "--seed", help="Campaign seed; run k is rebuilt from (seed, k)."),
    vary: list[str] = typer.Option(
        [],
        "--vary",
        help="FIELD=DISTRIBUTION, repeatable: uniform(a,b), normal(mu,sigma), "
        "choice(x,y,...), const(x); FIELD a campaign parameter or a scenario path.",
    ),
    randomize: str = typer.Option(
        "initial",
        "--randomize",
        help="Groups with default distributions: initial, target, mismatch, disturbance "
        "(comma-separated, or none).",
    ),
    controller: str | None = typer.Option(None, "--controller", help=CONTROLLER_HELP),
    duration: float | None = typer.Option(None, "--duration", help="Override duration_s (s)."),
    out: Path | None = typer.Option(
        None, "--out", help="Campaign folder (default runs/campaign-NAME-KIND-sSEED)."
    ),
    scheduler: str | None = typer.Option(
        None, "--scheduler", help="Address of a Dask scheduler (default: a LocalCluster)."
    ),
    workers: int | None = typer.Option(
        None, "--workers", help="LocalCluster worker processes (default: one per core)."
    ),
    resume: bool = typer.Option(False, "--resume", help="Continue the campaign in --out."),
) -> None:
    """Fly N randomised runs of a scenario on Dask; write results/*.parquet and report.html."""
    from iap.campaign.report import write_campaign_report
    from iap.campaign.runner import prepare, run_campaign

    if not 1 <= runs <= MAX_RUNS:
        raise OptionError("--runs", f"a number of runs in 1 .. {MAX_RUNS}", runs)
    if seed < 0:
        raise OptionError("--seed", "a non-negative integer", seed)
    if workers is not None and workers < 1:
        raise OptionError("--workers", "at least 1 worker", workers)
    sc = load_with_options(scenario, controller=controller, duration_s=duration)
    vary_specs = parse_vary(vary)
    check_fields(sc, vary_specs)
    spec = CampaignSpec(sc.model_dump(mode="json"), seed, parse_groups(randomize), vary_specs)
    spec.distributions()  # every default and --vary distribution parses
    out_dir = out or Path("runs") / f"campaign-{sc.name}-{sc.controller.kind}-s{seed}"
    camp = prepare(check_out_dir(out_dir), spec, runs, resume)
    console = new_console(stderr=True)
    with Progress(
        TextColumn(f"{sc.name} [{sc.controller.kind}]"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("runs, {task.fields[errors]} errors"),
        TimeRemainingColumn(),
        console=console,
    ) as bar:
        task = bar.add_task("campaign", total=camp.n_runs, errors=0)
        outcome = run_campaign(
            camp,
            scheduler=scheduler,
            n_workers=workers,
            progress=lambda done, total, errors: bar.update(task, completed=done, errors=errors),
        )
    for p in outcome.damaged_parts:
        console.print(
            f"moved aside a damaged results part: {p} (its runs were rerun)",
            markup=False,
            soft_wrap=True,
        )
    console.print(
        f"ran {outcome.ran} runs ({outcome.already_recorded} already recorded) on "
        f"{outcome.n_workers} workers in {outcome.wall_time_s:.1f} s "
        f"({outcome.runs_per_minute:.1f} runs/min), {outcome.errors} errors, "
        f"{outcome.resubmitted} resubmitted after lost workers"
    )
    summary = write_campaign_report(camp)
    print_summary(summary)
    console.print(f"wrote {out_dir}/results/*.parquet, campaign_report.json, report.html")


def print_summary(s: dict) -> None:
    console = new_console()
    rate = s["success_rate"]
    low, high = s["success_rate_ci95"]
    t = Table(title=f"campaign {s['scenario']} [{s['controller']}]: {s['runs_recorded']} runs")
    t.add_column("")
    t.add_column("value")
    t.add_row(
        "success (converged)",
        "-" if rate is None else f"{100 * rate:.1f}%  (95% CI {100 * low:.1f} .. {100 * high:.1f})",
    )
    t.add_row("status counts", ", ".join(f"{k} {v}" for k, v in s["status_counts"].items()))
    t.add_row("violations (runs)", ", ".join(f"{k} {v}" for k, v in s["violations"].items()))
    for key, label in (
        ("settling_time_s", "settling time (s), converged"),
        ("max_speed_mps", "max speed (m/s)"),
        ("max_input_violation", "applied wrench beyond U"),
    ):
        q = s[key]
        t.add_row(
            label,
            "-"
            if q is None
            else f"median {q['median']:.3g}, p90 {q['p90']:.3g}, max {q['max']:.3g}",
        )
    for key, q in s["solver_times"].items():
        if q:
            t.add_row(key, f"median {q['median']:.3g}, p99 {q['p99']:.3g}, max {q['max']:.3g}")
    console.print(t)
    if s["worst_cases"]:
        w = Table(title="worst cases")
        for c in ("index", "status", "init err (m)", "final err (m)", "message"):
            w.add_column(c)
        for c in s["worst_cases"][:5]:
            w.add_row(
                str(c["index"]),
                str(c["status"]),
                _g(c["initial_position_error_m"]),
                _g(c["final_position_error_m"]),
                c["message"][:60],
            )
        console.print(w)
        for c in s["worst_cases"][:5]:
            console.print(f"replay: {c['replay']}", soft_wrap=True)


def _g(x) -> str:
    return "-" if x is None else f"{x:.3g}"
