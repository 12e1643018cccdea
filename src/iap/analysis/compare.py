"""Several controllers on one scenario: one table, overlaid figures, a diagnosis, a report.

Each controller flies the same scenario (only ``controller.kind`` differs) through
:func:`iap.analysis.runner.run_to_dir` into ``OUT/<kind>/``, with its own full report. The
comparison itself (``OUT/report.html``, ``OUT/comparison.json`` and the overlay PNGs)
is built from the summaries and the trajectories those runs wrote.

The diagnosis says, from the logged data alone, why a controller did what it did:
how much of the flight its command lay outside U before clipping (saturation), how
long it exceeded the speed bound, how long a joint sat on its cone limit (joint
limits), and what the controller's registry entry adds (for the PID: which anti-windup
it ran, docs/pid-baseline.md). Each controller is named by its registry description.
"""

from __future__ import annotations

import html
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from iap.analysis.metrics import position_error_m, trajectory_attitude_error_deg
from iap.analysis.plots import load_trajectory
from iap.analysis.runner import run_to_dir
from iap.control.registry import CONTROLLER_KINDS, controller_entry
from iap.errors import FieldError
from iap.scenario.loader import with_overrides
from iap.scenario.schema import Scenario

# A command counts as clipped when it lies this far outside U (N or N m).
CLIP_TOL = 1e-6
# A speed counts as over the bound when it exceeds it by this much (m/s).
SPEED_TOL_MPS = 1e-3
_DPI = 110
_MISSING = "-"


@dataclass
class ControllerRun:
    kind: str
    out_dir: Path
    summary: dict
    trajectory: dict[str, np.ndarray]
    diagnosis: dict


def parse_controllers(text: str) -> list[str]:
    """``"gmpc,geometric,pid"`` -> kinds, checked against the registry."""
    kinds = [k.strip() for k in text.split(",") if k.strip()]
    bad = [k for k in kinds if k not in CONTROLLER_KINDS]
    if not kinds or bad or len(set(kinds)) != len(kinds):
        raise FieldError(
            "controllers",
            f"distinct comma-separated kinds from {list(CONTROLLER_KINDS)}",
            text,
        )
    return kinds


def run_comparison(
    scenario: Scenario,
    kinds: Sequence[str],
    out_dir: Path,
    *,
    progress: Callable[[str], None] | None = None,
    plots: bool = True,
) -> list[ControllerRun]:
    """Fly ``scenario`` with each controller kind into ``out_dir/<kind>``; write the report."""
    out_dir = Path(out_dir)
    runs = []
    for kind in kinds:
        sc = with_overrides(scenario, **{"controller.kind": kind})
        sub = out_dir / kind
        if progress:
            progress(kind)
        summary = run_to_dir(sc, sub, plots=plots)
        traj = load_trajectory(sub / "trajectory.csv")
        runs.append(ControllerRun(kind, sub, summary, traj, diagnose(sc, summary, traj)))
    table = comparison_table(scenario, runs)
    (out_dir / "comparison.json").write_text(
        json.dumps(
            {
                "scenario": scenario.name,
                "controllers": list(kinds),
                "descriptions": {k: controller_entry(k).description for k in kinds},
                "table": table,
                "diagnosis": {r.kind: r.diagnosis for r in runs},
            },
            indent=2,
        )
        + "\n"
    )
    if plots:
        pngs = overlay_figures(scenario, runs, out_dir)
        write_comparison_report(scenario, runs, table, pngs, out_dir)
    return runs


def diagnose(scenario: Scenario, summary: dict, traj: dict[str, np.ndarray]) -> dict:
    """Saturation, speed, joint-limit and windup facts of one run, with a sentence."""
    entry = controller_entry(scenario.controller.kind)
    settings = getattr(scenario.controller, entry.kind)
    t = traj["t_s"]
    n = len(t)
    dt = float(np.median(np.diff(t))) if n > 1 else 0.0
    clipped = traj["u_unclipped_excess_max"] > CLIP_TOL if n else np.zeros(0, bool)
    speed = _speed(traj)
    over = speed > scenario.limits.speed_max_mps + SPEED_TOL_MPS
    first_clip = float(t[np.argmax(clipped)]) if clipped.any() else None
    d = {
        "clipped_fraction": float(clipped.mean()) if n else 0.0,
        "clipped_s": float(clipped.sum() * dt),
        "first_clipped_s": first_clip,
        "max_command_excess": summary.get("max_command_excess_before_clipping"),
        "over_speed_s": float(over.sum() * dt),
        "max_speed_mps": summary.get("max_speed_mps"),
        "speed_max_mps": scenario.limits.speed_max_mps,
        "joint_limit_contact_s": summary.get("joint_limit_contact_s"),
        "allocation_outside_cone_steps": summary.get("allocation_outside_cone_steps"),
        "max_joint_angle_deg": summary.get("max_joint_angle_deg"),
        "knows_speed_bound": entry.knows_speed_bound,
        "note": entry.explain(settings) if entry.explain else None,
    }
    d["text"] = _explain(summary, d)
    return d


def _explain(summary: dict, d: dict) -> str:
    parts = [f"status {summary['status']}"]
    if summary.get("message"):
        parts.append(summary["message"])
    if d["clipped_fraction"] > 0:
        parts.append(
            f"saturation: the command lay outside U before clipping for {d['clipped_s']:.2f} s "
            f"({100 * d['clipped_fraction']:.0f}% of the outer steps, from t = "
            f"{d['first_clipped_s']:.2f} s), up to {d['max_command_excess']:.3g} beyond a bound"
        )
    else:
        parts.append("saturation: the command stayed inside U")
    if d["over_speed_s"] > 0:
        parts.append(
            f"speed: {d['max_speed_mps']:.3g} m/s against the bound {d['speed_max_mps']:g} m/s, "
            f"over it for {d['over_speed_s']:.2f} s (this controller does not know the bound)"
            if not d["knows_speed_bound"]
            else f"speed: {d['max_speed_mps']:.3g} m/s against the bound "
            f"{d['speed_max_mps']:g} m/s, over it for {d['over_speed_s']:.2f} s"
        )
    contact = d["joint_limit_contact_s"] or 0.0
    cone_steps = d["allocation_outside_cone_steps"] or 0
    if contact > 0 or cone_steps > 0:
        parts.append(
            f"joint limits: a joint sat on its cone for {contact:.2f} s, and the allocation "
            f"asked for a force outside a cone in {cone_steps} outer steps "
            f"(max joint angle {d['max_joint_angle_deg']:.1f} deg)"
        )
    else:
        parts.append(
            f"joint limits: never reached (max joint angle {d['max_joint_angle_deg']:.1f} deg)"
        )
    if d["note"]:
        parts.append(d["note"])
    return "; ".join(parts) + "."


def _speed(traj: dict[str, np.ndarray]) -> np.ndarray:
    return np.linalg.norm(np.stack([traj[f"v_{a}_mps"] for a in "xyz"], axis=1), axis=1)


def _fmt(x, spec: str = ".3g", unit: str = "") -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return _MISSING
    return f"{x:{spec}}{unit}"


def _solver_times(summary: dict) -> str:
    solver = summary.get("solver") or {}
    items = [
        f"{k.removeprefix('solve_time_')} {_fmt(v)}"
        for k, v in solver.items()
        if k.startswith("solve_time") and isinstance(v, int | float) and not isinstance(v, bool)
    ]
    return ", ".join(items) if items else _MISSING


#: Rows of the comparison table: label -> cell of one run.
TABLE_ROWS: list[tuple[str, Callable[[ControllerRun], str]]] = [
    ("status", lambda r: r.summary["status"]),
    ("settling time", lambda r: _fmt(r.summary["settling_time_s"], ".2f", " s")),
    ("final position error", lambda r: _fmt(r.summary["final_position_error_m"], ".3g", " m")),
    (
        "final attitude error",
        lambda r: _fmt(r.summary["final_attitude_error_deg"], ".3g", " deg"),
    ),
    (
        "demanded beyond U (before clipping)",
        lambda r: (
            f"{_fmt(max(0.0, r.summary['max_command_excess_before_clipping'] or 0.0))}"
            f" max, {100 * r.diagnosis['clipped_fraction']:.0f}% of steps"
        ),
    ),
    ("applied wrench beyond U", lambda r: _fmt(r.summary["max_input_violation"])),
    (
        "max speed",
        lambda r: (
            f"{_fmt(r.summary['max_speed_mps'], '.3g', ' m/s')}"
            f" ({r.diagnosis['over_speed_s']:.1f} s over)"
        ),
    ),
    ("joint-limit contact", lambda r: _fmt(r.summary["joint_limit_contact_s"], ".2f", " s")),
    ("max joint angle", lambda r: _fmt(r.summary["max_joint_angle_deg"], ".1f", " deg")),
    (
        "obstacle clearance",
        lambda r: _fmt(r.summary["min_obstacle_clearance_m"], ".3g", " m"),
    ),
    ("solve times", lambda r: _solver_times(r.summary)),
]


def comparison_table(scenario: Scenario, runs: Sequence[ControllerRun]) -> dict[str, dict]:
    """{row label: {kind: formatted cell}} (the order of TABLE_ROWS)."""
    return {label: {r.kind: cell(r) for r in runs} for label, cell in TABLE_ROWS}


# ---- figures ---------------------------------------------------------------------------


def overlay_figures(scenario: Scenario, runs: Sequence[ControllerRun], out_dir: Path) -> list[Path]:
    """Overlaid PNGs of all controllers (errors, speed, excess over U, joints, path)."""
    lim = scenario.limits
    cone = min(s.joint_cone_deg for s in scenario.sub_uav)
    figs = {}

    fig = Figure(figsize=(8, 6))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    for r in runs:
        ax1.plot(r.trajectory["t_s"], position_error_m(r.trajectory), label=r.kind)
        ax2.plot(r.trajectory["t_s"], trajectory_attitude_error_deg(r.trajectory), label=r.kind)
    ax1.set_ylabel("position error (m)")
    ax2.set_ylabel("attitude error (deg)")
    ax2.set_xlabel("t (s)")
    ax1.set_yscale("symlog", linthresh=0.1)
    ax1.legend()
    figs["compare_errors.png"] = fig

    fig = Figure(figsize=(8, 4))
    ax = fig.subplots()
    for r in runs:
        ax.plot(r.trajectory["t_s"], _speed(r.trajectory), label=r.kind)
    ax.axhline(lim.speed_max_mps, color="k", ls="--", lw=1, label="speed bound")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("speed (m/s)")
    ax.legend()
    figs["compare_speed.png"] = fig

    fig = Figure(figsize=(8, 4))
    ax = fig.subplots()
    for r in runs:
        ax.plot(r.trajectory["t_s"], r.trajectory["u_unclipped_excess_max"], label=r.kind)
    ax.axhline(0.0, color="k", ls="--", lw=1, label="boundary of U")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("largest excess over U\nbefore clipping (N, N m)")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.legend()
    figs["compare_saturation.png"] = fig

    fig = Figure(figsize=(8, 4))
    ax = fig.subplots()
    n = len(scenario.sub_uav)
    for r in runs:
        joints = np.stack([r.trajectory[f"joint{i}_deg"] for i in range(1, n + 1)], axis=1)
        ax.plot(r.trajectory["t_s"], joints.max(axis=1), label=r.kind)
    ax.axhline(cone, color="k", ls="--", lw=1, label="joint cone")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("largest joint angle (deg)")
    ax.legend()
    figs["compare_joints.png"] = fig

    fig = Figure(figsize=(10, 4.5))
    ax1, ax2 = fig.subplots(1, 2)
    for r in runs:
        tr = r.trajectory
        ax1.plot(tr["p_y_m"], tr["p_x_m"], label=r.kind)
        ax2.plot(tr["t_s"], -tr["p_z_m"], label=r.kind)
    tr = runs[0].trajectory
    ax1.plot(tr["pd_y_m"][-1:], tr["pd_x_m"][-1:], "k*", ms=12, label="target")
    ax1.plot(tr["p_y_m"][:1], tr["p_x_m"][:1], "ko", label="start")
    for o in scenario.obstacle:
        ax1.add_patch(
            _circle((o.center_m[1], o.center_m[0]), o.radius_m)
        )  # its horizontal section through the centre
    ax1.set_xlabel("east (m)")
    ax1.set_ylabel("north (m)")
    ax1.set_aspect("equal", adjustable="datalim")
    ax1.legend()
    ax2.plot(tr["t_s"], -tr["pd_z_m"], "k--", lw=1, label="target")
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("height -z (m)")
    figs["compare_path.png"] = fig

    paths = []
    for name, fig in figs.items():
        fig.tight_layout()
        fig.savefig(out_dir / name, dpi=_DPI)
        paths.append(out_dir / name)
    return paths


def _circle(center, radius):
    from matplotlib.patches import Circle

    return Circle(center, radius, color="grey", alpha=0.4)


# ---- report ----------------------------------------------------------------------------

#: Caption of each overlay figure.
COMPARE_CAPTIONS = {
    "compare_errors.png": "Errors: position error (symmetric log scale) and attitude error "
    "of each controller against time.",
    "compare_speed.png": "Speed: speed of the mission platform against time; dashed, the "
    "speed bound (limits.speed_max_mps).",
    "compare_saturation.png": "Saturation: largest excess of the command over the bounds of U "
    "before clipping (symmetric log scale); above 0 the command was clipped to U.",
    "compare_joints.png": "Joint limits: largest joint angle of the sub-UAVs against time; "
    "dashed, the joint cone.",
    "compare_path.png": "Path: seen from above, north against east (grey: each obstacle's "
    "horizontal section through its centre), and height against time (target dashed).",
}

#: Row of the comparison table -> the run check (iap.analysis.report) that marks its cells.
_ROW_CHECKS = {
    "status": "Status",
    "settling time": "Settling time",
    "final position error": "Final position error",
    "final attitude error": "Final attitude error",
    "applied wrench beyond U": "Applied wrench beyond U (N or N m)",
    "max speed": "Max speed",
    "joint-limit contact": "Joint-limit contact",
    "max joint angle": "Max joint angle",
    "obstacle clearance": "Obstacle clearance (MP centre)",
}


def write_comparison_report(
    scenario: Scenario,
    runs: Sequence[ControllerRun],
    table: dict[str, dict],
    pngs: list[Path],
    out_dir: Path,
) -> Path:
    """Write ``out_dir/report.html``: the table with limits and marks first, then the
    diagnosis, the captioned figures, interactive overlays and the scenario's parameters."""
    from iap.analysis import report as rp

    sc = scenario.model_dump(mode="json")
    kinds = [r.kind for r in runs]
    checks = {
        r.kind: {c.label: c for c in rp.run_checks(r.summary, _with_kinds(sc, [r.kind]))}
        for r in runs
    }
    sections = [
        rp.Section("comparison", "Comparison", _table_html(table, kinds, checks)),
        rp.Section("diagnosis", "What happened, and why", _diagnosis_html(runs)),
        rp.Section("figures", "Figures", _figures_html(pngs)),
        rp.Section("interactive", "Interactive plots", _interactive_html(scenario, runs)),
        rp.Section("parameters", "Scenario parameters", rp.parameters_html(_with_kinds(sc, kinds))),
    ]
    title = f"{scenario.name} - {' vs '.join(kinds)}"
    header = _header_html(scenario, runs, checks)
    return rp.write_page(out_dir, rp.page(title, header, sections, plotly=True))


def _header_html(scenario: Scenario, runs: Sequence[ControllerRun], checks: dict) -> str:
    from iap.analysis.report import status_badge

    items = []
    for r in runs:
        held = [c for c in checks[r.kind].values() if c.ok is not None]
        passed = sum(bool(c.ok) for c in held)
        link = f'<a href="{html.escape(r.kind)}/report.html">full report</a>'
        about = html.escape(controller_entry(r.kind).description)
        items.append(
            f"<li><b>{html.escape(r.kind)}</b> ({about}) {status_badge(r.summary.get('status'))} "
            f"{passed} of {len(held)} checks pass ({link})</li>"
        )
    return (
        f"<p>Scenario <b>{html.escape(scenario.name)}</b>, flown by each controller.</p>"
        f'<p class="muted">{html.escape(scenario.description or "")}</p><ul>{"".join(items)}</ul>'
    )


def _table_html(table: dict[str, dict], kinds: Sequence[str], checks: dict) -> str:
    """Rows of TABLE_ROWS, a limit column and a pass/fail mark in each cell with a limit."""
    from iap.analysis.report import mark

    head = "".join(f"<th>{html.escape(k)}</th>" for k in kinds)
    rows = []
    for label, cells in table.items():
        name = _ROW_CHECKS.get(label)
        limit = next((checks[k][name].limit for k in kinds if name in checks[k]), "")
        tds = "".join(
            f"<td>{html.escape(cells[k])} {mark(checks[k][name].ok) if name in checks[k] else ''}"
            "</td>"
            for k in kinds
        )
        rows.append(f"<tr><th>{html.escape(label)}</th>{tds}<td>{html.escape(limit)}</td></tr>")
    return f"<table><tr><th></th>{head}<th>limit</th></tr>{''.join(rows)}</table>"


def _diagnosis_html(runs: Sequence[ControllerRun]) -> str:
    items = "".join(
        f"<li><b>{html.escape(r.kind)}</b>: {html.escape(r.diagnosis['text'])} "
        f'(<a href="{html.escape(r.kind)}/report.html">full report</a>)</li>'
        for r in runs
    )
    return f"<ul>{items}</ul>"


def _figures_html(pngs: Sequence[Path]) -> str:
    from iap.analysis.report import figure_html

    return "\n".join(figure_html(p, COMPARE_CAPTIONS.get(Path(p).name, Path(p).name)) for p in pngs)


def _interactive_html(scenario: Scenario, runs: Sequence[ControllerRun]) -> str:
    from iap.analysis.interactive import overlay_paths3d, overlay_time_series
    from iap.analysis.report import plot_html

    named = [(r.kind, r.trajectory) for r in runs]
    obstacles = [(o.center_m, o.radius_m) for o in scenario.obstacle]
    panels = overlay_time_series(
        named,
        speed_max_mps=scenario.limits.speed_max_mps,
        joint_cone_deg=min(s.joint_cone_deg for s in scenario.sub_uav),
    )
    return (
        '<p class="muted">Drag to zoom, double-click to reset, click a legend entry to hide '
        "a controller; the 3-D paths have equal scales on all axes.</p>"
        + plot_html(overlay_paths3d(named, obstacles=obstacles), "paths3d")
        + "".join(plot_html(f, f"overlay{k}") for k, f in enumerate(panels))
    )


def _with_kinds(sc: dict, kinds: Sequence[str]) -> dict:
    """The scenario with the compared controller kinds in place of its own."""
    controller = dict(sc.get("controller") or {})
    controller["kind"] = ", ".join(kinds)
    return sc | {"controller": controller}
