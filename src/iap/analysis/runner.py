"""One run from a scenario to an output folder: summary.json, trajectory.csv, plots, report.

The trajectory is streamed to CSV while the run goes, and the summary is written even
when the run stops early (diverged, error, Ctrl-C), so nothing computed is lost.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

from numpy.linalg import LinAlgError

from iap.analysis.metrics import summarize
from iap.errors import OutputError, ScenarioError
from iap.scenario.schema import Scenario
from iap.sim.loop import Simulation


def run_to_dir(
    scenario: Scenario,
    out_dir: Path,
    *,
    progress: Callable[[float], None] | None = None,
    plots: bool = True,
    controller_scenario: Scenario | None = None,
) -> dict:
    """Simulate ``scenario``, write everything into ``out_dir``, return the summary.

    A previous run's files in ``out_dir`` (:data:`RUN_FILES`, the figures) are removed
    first, so the folder never mixes two runs; other files are left alone.
    ``controller_scenario``: the model the controller side believes (model mismatch,
    see :class:`iap.sim.loop.Simulation`); written as controller_scenario.json.
    """
    return _run(scenario, out_dir, progress, plots, controller_scenario)[0]


def simulate(
    scenario: Scenario | str | Path,
    out_dir: Path | str | None = None,
    *,
    progress: Callable[[float], None] | None = None,
    plots: bool = True,
    controller_scenario: Scenario | None = None,
) -> tuple[dict, dict]:
    """Fly a scenario; return (summary, trajectory).

    ``scenario``: a :class:`Scenario`, a built-in name or a TOML path. The summary is
    the summary.json dict (iap.analysis.metrics.summarize); the trajectory maps each
    trajectory.csv column (iap.sim.trajectory_log.COLUMN_DOCS) to a numpy array, one
    entry per outer step. Nothing is written unless ``out_dir`` is given (then as
    :func:`run_to_dir`: summary.json, trajectory.csv, scenario.json, figures and
    report.html unless ``plots`` is False). ``progress(t_s)`` is called as the run goes.
    """
    if not isinstance(scenario, Scenario):
        from iap.scenario.loader import load_scenario

        scenario = load_scenario(scenario)
    return _run(scenario, out_dir, progress, plots, controller_scenario)


def _run(scenario, out_dir, progress, plots, controller_scenario) -> tuple[dict, dict]:
    try:  # refuses what cannot run, before any output is written
        sim = Simulation(scenario, controller_scenario)
    except (ArithmeticError, ValueError, LinAlgError) as err:
        kind = (controller_scenario or scenario).controller.kind
        raise ScenarioError(
            "controller",
            f"a controller that can be built for this scenario ({type(err).__name__}: {err})",
            kind,
            scenario.name,
        ) from err
    if out_dir is None:
        result = sim.run(progress=progress)
        return summarize(result, sim.model, sim.bounds), result.trajectory
    out_dir = make_out_dir(Path(out_dir))
    clear_run_files(out_dir)  # the folder holds this run's files only, never a mix
    result = sim.run(csv_path=out_dir / "trajectory.csv", progress=progress)
    summary = summarize(result, sim.model, sim.bounds)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out_dir / "scenario.json").write_text(scenario.model_dump_json(indent=2) + "\n")
    if controller_scenario is not None:
        text = controller_scenario.model_dump_json(indent=2) + "\n"
        (out_dir / "controller_scenario.json").write_text(text)
    if plots and summary["status"] != "interrupted" and len(result.trajectory["t_s"]) > 1:
        write_figures_and_report(scenario, result.trajectory, summary, out_dir)
    return summary, result.trajectory


REPORT_FILE = "report.html"

#: The files a run writes into its folder (figures: iap.analysis.plots.PAPER_FIGURES);
#: run_to_dir removes them first, other files in the folder are left alone.
RUN_FILES = (
    "summary.json",
    "trajectory.csv",
    "scenario.json",
    "controller_scenario.json",
    REPORT_FILE,
    "flight.mcap",
)


def run_files_in(out_dir: Path) -> list[str]:
    """The files of a (previous) run in ``out_dir``, sorted."""
    from iap.analysis.plots import PAPER_FIGURES

    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        return []
    return sorted(f for f in (*RUN_FILES, *PAPER_FIGURES) if (out_dir / f).is_file())


def clear_run_files(out_dir: Path) -> list[str]:
    """Delete a previous run's files from ``out_dir``; return their names."""
    gone = run_files_in(out_dir)
    for f in gone:
        (Path(out_dir) / f).unlink(missing_ok=True)
    return gone


def previous_run(out_dir: Path) -> tuple[str, str] | None:
    """(scenario name, controller kind) of the run in ``out_dir`` (its summary.json), or
    None when there is none or it cannot be read."""
    try:
        s = json.loads((Path(out_dir) / "summary.json").read_text())
        return str(s["scenario"]), str(s["controller"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def check_run_dir(
    out_dir: Path, force: bool, run: tuple[str, str] | None = None, field: str = "out_dir"
) -> Path:
    """check_out_dir, and refuse a folder that holds another run unless ``force``.

    ``run``: (scenario name, controller kind) about to fly; a folder holding a run of
    the same pair is that run's folder and is replaced (what the CLI says it does)."""
    out_dir = check_out_dir(out_dir, field)
    old = run_files_in(out_dir)
    if not old or force:
        return out_dir
    prev = previous_run(out_dir)
    if run is not None and prev == tuple(run):
        return out_dir
    what = f"a run of {prev[0]} [{prev[1]}]" if prev else ", ".join(old[:3])
    raise OutputError(
        field,
        "a folder without another run's files (add --force to replace them)",
        f"{out_dir} ({what})",
    )


def check_out_dir(out_dir: Path, field: str = "out_dir") -> Path:
    """Refuse an output folder that cannot be created or written, before any work."""
    out_dir = Path(out_dir)
    expected = "a folder, or a path where one can be created"
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputError(field, f"{expected} (it is a file)", str(out_dir))
    base = out_dir
    while not base.exists():
        if base.parent == base:
            break
        base = base.parent
    if base.exists() and not base.is_dir():
        raise OutputError(field, f"{expected} ({base} is a file)", str(out_dir))
    if base.exists() and not os.access(base, os.W_OK | os.X_OK):
        raise OutputError(field, f"{expected} ({base} is not writable)", str(out_dir))
    return out_dir


def make_out_dir(out_dir: Path, field: str = "out_dir") -> Path:
    """check_out_dir, then create it (an OS refusal is named as the field's)."""
    out_dir = check_out_dir(out_dir, field)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(
            field, "a folder, or a path where one can be created", f"{out_dir} ({err.strerror})"
        ) from err
    return out_dir


def write_figures_and_report(scenario: Scenario, trajectory, summary: dict, out_dir: Path):
    from iap.analysis.plots import make_plots
    from iap.analysis.report import write_report

    lim = scenario.limits
    pngs = make_plots(
        trajectory,
        out_dir,
        obstacles=[(tuple(o.center_m), o.radius_m) for o in scenario.obstacle],
        limits={
            "torque_norm_max_nm": lim.torque_norm_max_nm,
            "force_horizontal_max_n": lim.force_horizontal_max_n,
            "force_vertical_max_n": lim.force_vertical_max_n,
            "force_frame": lim.force_frame,
        },
        n_sub_uavs=len(scenario.sub_uav),
        joint_cone_deg=[s.joint_cone_deg for s in scenario.sub_uav],
    )
    return write_report(out_dir, summary, pngs, title=f"{scenario.name} - {summary['controller']}")
