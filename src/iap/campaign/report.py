"""The campaign report: success rate with a 95% interval, distributions, the worst cases.

Success = status "converged" (position error <= 0.1 m and attitude error <= 2 deg held
to the end of the run, :mod:`iap.analysis.metrics`). The interval is Wilson's score
interval (scipy ``binomtest(...).proportion_ci(method="wilson")``), which stays inside
[0, 1] and is honest at 0 % and 100 %. Violations are counted per run:
- input: the applied wrench left U by more than ``INPUT_TOL`` (N or N m);
- speed: the speed exceeded ``limits.speed_max_mps`` by more than ``SPEED_TOL_MPS``;
- joint limit: a joint touched its cone (contact time > 0);
- obstacle: the MP centre entered an obstacle (clearance < 0).
Worst cases: errors, then diverged, then not converged runs (largest final position
error first), then the slowest converged ones; each with the command that replays it.
Writes ``campaign_report.json``, PNG histograms and ``report.html`` into the campaign
folder.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from iap.campaign.runner import SOLVER_PREFIX, Campaign
from iap.campaign.store import ResultStore

INPUT_TOL = 0.01
SPEED_TOL_MPS = 0.01
N_WORST = 10
_STATUS_RANK = {"error": 0, "diverged": 1, "not_converged": 2, "converged": 3}
_DPI = 110


def load_rows(campaign_dir: Path) -> list[dict[str, Any]]:
    """One dict per recorded run, by index (the first row of an index if written twice)."""
    table = ResultStore(campaign_dir).read()
    if table is None:
        return []
    rows: dict[int, dict] = {}
    for r in table.to_pylist():
        rows.setdefault(int(r["index"]), r)
    return [rows[i] for i in sorted(rows)]


def wilson_interval(k: int, n: int) -> tuple[float, float]:
    from scipy.stats import binomtest

    if n == 0:
        return (math.nan, math.nan)
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    return float(ci.low), float(ci.high)


def _num(rows: list[dict], key: str) -> np.ndarray:
    return np.array([np.nan if r.get(key) is None else float(r[key]) for r in rows], dtype=float)


def _quantiles(x: np.ndarray) -> dict[str, float] | None:
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return None
    q = np.quantile(x, [0.5, 0.9, 0.99])
    return {"median": float(q[0]), "p90": float(q[1]), "p99": float(q[2]), "max": float(x.max())}


def replay_command(campaign_dir: Path, index: int) -> str:
    return f"iap run --from-campaign {campaign_dir} --index {index}"


def campaign_summary(campaign: Campaign, rows: list[dict]) -> dict[str, Any]:
    """The numbers of the report (campaign_report.json)."""
    n = len(rows)
    status = [r.get("status") or "error" for r in rows]
    k = sum(s == "converged" for s in status)
    low, high = wilson_interval(k, n)
    speed_max = _num(rows, "speed_max_mps")
    viol = {
        "input": _num(rows, "max_input_violation") > INPUT_TOL,
        "speed": _num(rows, "max_speed_mps") > speed_max + SPEED_TOL_MPS,
        "joint_limit": _num(rows, "joint_limit_contact_s") > 0.0,
        "obstacle": _num(rows, "min_obstacle_clearance_m") < 0.0,
    }
    solver_time_keys = sorted(
        {key for r in rows for key in r if key.startswith(f"{SOLVER_PREFIX}solve_time")}
    )
    init_err = _num(rows, "initial_position_error_m")
    conv = np.array([s == "converged" for s in status])
    by_error = []
    finite = init_err[np.isfinite(init_err)]
    if len(finite):
        edges = np.unique(np.quantile(finite, np.linspace(0, 1, 6)))
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            sel = (init_err >= lo) & (init_err <= hi)
            kk, nn = int(conv[sel].sum()), int(sel.sum())
            by_error.append(
                {
                    "initial_position_error_m": [float(lo), float(hi)],
                    "runs": nn,
                    "success_rate": kk / nn if nn else None,
                    "ci95": list(wilson_interval(kk, nn)),
                }
            )
    return {
        "scenario": campaign.scenario_name,
        "controller": campaign.controller,
        "runs_planned": campaign.n_runs,
        "runs_recorded": n,
        "status_counts": {s: status.count(s) for s in sorted(set(status))},
        "success": k,
        "success_rate": k / n if n else None,
        "success_rate_ci95": [low, high],
        "violations": {name: int(v.sum()) for name, v in viol.items()},
        "violation_rates": {name: float(v.mean()) if n else None for name, v in viol.items()},
        "settling_time_s": _quantiles(
            _num([r for r in rows if r.get("converged")], "settling_time_s")
        ),
        "final_position_error_m": _quantiles(_num(rows, "final_position_error_m")),
        "max_speed_mps": _quantiles(_num(rows, "max_speed_mps")),
        "max_input_violation": _quantiles(_num(rows, "max_input_violation")),
        "joint_limit_contact_s": _quantiles(_num(rows, "joint_limit_contact_s")),
        "solver_times": {key: _quantiles(_num(rows, key)) for key in solver_time_keys},
        "success_by_initial_position_error": by_error,
        "worst_cases": worst_cases(campaign, rows),
    }


def worst_cases(campaign: Campaign, rows: list[dict], n: int = N_WORST) -> list[dict]:
    def key(r):
        rank = _STATUS_RANK.get(r.get("status"), 0)
        if rank == 3:
            return (rank, -(r.get("settling_time_s") or 0.0))
        err = r.get("final_position_error_m")
        return (rank, -(math.inf if err is None else err))

    out = []
    for r in sorted(rows, key=key)[:n]:
        out.append(
            {
                "index": int(r["index"]),
                "status": r.get("status"),
                "initial_position_error_m": r.get("initial_position_error_m"),
                "initial_attitude_error_deg": r.get("initial_attitude_error_deg"),
                "final_position_error_m": r.get("final_position_error_m"),
                "settling_time_s": r.get("settling_time_s"),
                "max_speed_mps": r.get("max_speed_mps"),
                "message": r.get("message") or "",
                "replay": replay_command(campaign.dir, int(r["index"])),
            }
        )
    return out


# ---- figures and HTML ------------------------------------------------------------------


def _hist(ax, x: np.ndarray, title: str, log: bool = False, vline: float | None = None):
    x = x[np.isfinite(x)]
    if log:
        x = np.maximum(x, 1e-6)
    if len(x):
        bins = np.geomspace(x.min(), max(x.max(), x.min() * 10), 30) if log else 30
        ax.hist(x, bins=bins, color="tab:blue", alpha=0.8)
    else:
        ax.text(0.5, 0.5, "no runs", ha="center", va="center", transform=ax.transAxes)
    if log:
        ax.set_xscale("log")
    if vline is not None:
        ax.axvline(vline, color="k", ls="--", lw=1)
    ax.set_title(title, fontsize=10)
    ax.set_ylabel("runs")


def write_figures(campaign: Campaign, rows: list[dict], summary: dict) -> list[Path]:
    d = campaign.dir
    paths = []
    fig = Figure(figsize=(10, 7))
    axs = fig.subplots(2, 2)
    conv = [r for r in rows if r.get("converged")]
    _hist(axs[0, 0], _num(conv, "settling_time_s"), "settling time of converged runs (s)")
    _hist(axs[0, 1], _num(rows, "final_position_error_m"), "final position error (m)", log=True)
    speed_max = _num(rows, "speed_max_mps")
    vmax = float(np.nanmax(speed_max)) if len(rows) and np.isfinite(speed_max).any() else None
    _hist(axs[1, 0], _num(rows, "max_speed_mps"), "max speed (m/s), bound dashed", vline=vmax)
    _hist(
        axs[1, 1],
        _num(rows, "max_command_excess_before_clipping"),
        "largest command excess over U before clipping",
    )
    fig.tight_layout()
    paths.append(d / "campaign_distributions.png")
    fig.savefig(paths[-1], dpi=_DPI)

    fig = Figure(figsize=(10, 3.8))
    ax1, ax2 = fig.subplots(1, 2)
    _hist(ax1, _num(rows, "max_input_violation"), "applied wrench beyond U (max per run)")
    _hist(ax2, _num(rows, "joint_limit_contact_s"), "joint-limit contact time (s)")
    fig.tight_layout()
    paths.append(d / "campaign_violations.png")
    fig.savefig(paths[-1], dpi=_DPI)

    bins = summary["success_by_initial_position_error"]
    if bins:
        fig = Figure(figsize=(7, 3.8))
        ax = fig.subplots()
        mid = [0.5 * sum(b["initial_position_error_m"]) for b in bins]
        rate = [b["success_rate"] or 0.0 for b in bins]
        lo = [r - b["ci95"][0] for r, b in zip(rate, bins, strict=True)]
        hi = [b["ci95"][1] - r for r, b in zip(rate, bins, strict=True)]
        ax.errorbar(mid, rate, yerr=[lo, hi], fmt="o-", capsize=4)
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel("initial position error (m), quintile bins")
        ax.set_ylabel("success rate (95% CI)")
        fig.tight_layout()
        paths.append(d / "campaign_success_vs_error.png")
        fig.savefig(paths[-1], dpi=_DPI)

    keys = [k for k, q in summary["solver_times"].items() if q]
    if keys:
        fig = Figure(figsize=(5 * len(keys), 3.8))
        axs = np.atleast_1d(fig.subplots(1, len(keys)))
        for ax, key in zip(axs, keys, strict=True):
            _hist(ax, _num(rows, key), key, log=True)
        fig.tight_layout()
        paths.append(d / "campaign_solver_times.png")
        fig.savefig(paths[-1], dpi=_DPI)
    return paths


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def write_campaign_report(campaign: Campaign) -> dict:
    """Write campaign_report.json, the figures and report.html; return the summary."""
    from iap.analysis.report import write_report

    rows = load_rows(campaign.dir)
    summary = campaign_summary(campaign, rows)
    (campaign.dir / "campaign_report.json").write_text(json.dumps(summary, indent=2) + "\n")
    pngs = write_figures(campaign, rows, summary) if rows else []
    worst = summary["worst_cases"]
    cols = [
        "index",
        "status",
        "initial_position_error_m",
        "final_position_error_m",
        "settling_time_s",
        "max_speed_mps",
        "message",
        "replay",
    ]
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
    body = "".join(
        "<tr>"
        + "".join(
            f"<td><code>{html.escape(_fmt(w[c]))}</code></td>"
            if c == "replay"
            else f"<td>{html.escape(_fmt(w[c]))}</td>"
            for c in cols
        )
        + "</tr>"
        for w in worst
    )
    low, high = summary["success_rate_ci95"]
    short = {
        "scenario": summary["scenario"],
        "controller": summary["controller"],
        "status": "campaign",
        "runs recorded / planned": f"{summary['runs_recorded']} / {summary['runs_planned']}",
        "success rate (95% Wilson CI)": (
            "-"
            if summary["success_rate"] is None
            else f"{100 * summary['success_rate']:.1f}% [{100 * low:.1f}, {100 * high:.1f}]"
        ),
        "status counts": summary["status_counts"],
        "violations (runs)": summary["violations"],
        "settling time of converged runs (s)": summary["settling_time_s"],
        "max speed (m/s)": summary["max_speed_mps"],
        "applied wrench beyond U": summary["max_input_violation"],
        "solver times": {k: v for k, v in summary["solver_times"].items() if v},
    }
    spec = campaign.spec
    setup_html = (
        f"<p>seed {spec.seed}; randomised groups: {html.escape(', '.join(spec.groups) or 'none')}"
        f"; --vary: {html.escape(json.dumps(spec.vary))}</p>"
    )
    write_report(
        campaign.dir,
        short,
        pngs,
        title=f"Campaign {campaign.scenario_name} - {campaign.controller}",
        extra_sections=[
            ("Worst cases", f"<table><tr>{head}</tr>{body}</table>"),
            ("Setup", setup_html),
        ],
    )
    return summary
