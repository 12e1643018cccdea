"""One run from a scenario to an output folder: summary.json, trajectory.csv, plots, report.

The trajectory is streamed to CSV while the run goes, and the summary is written even
when the run stops early (diverged, error, Ctrl-C), so nothing computed is lost.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from iap.analysis.metrics import summarize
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

    ``controller_scenario``: the model the controller side believes (model mismatch,
    see :class:`iap.sim.loop.Simulation`); written as controller_scenario.json.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sim = Simulation(scenario, controller_scenario)
    result = sim.run(csv_path=out_dir / "trajectory.csv", progress=progress)
    summary = summarize(result, sim.model, sim.bounds)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out_dir / "scenario.json").write_text(scenario.model_dump_json(indent=2) + "\n")
    if controller_scenario is not None:
        text = controller_scenario.model_dump_json(indent=2) + "\n"
        (out_dir / "controller_scenario.json").write_text(text)
    if plots and len(result.trajectory["t_s"]) > 1:
        write_figures_and_report(scenario, result.trajectory, summary, out_dir)
    return summary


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
