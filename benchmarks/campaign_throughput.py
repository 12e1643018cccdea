"""Campaign throughput on a LocalCluster with 1 and 2 workers, and the scaling efficiency.

Run: .venv/bin/python benchmarks/campaign_throughput.py [RUNS] [DURATION_S] [CONTROLLER]
[ROUNDS] (default 100 runs of paper-flight, 8 s flights, geometric, 2 rounds; random
initial conditions). Each round runs one campaign of RUNS runs with 1 worker and one with
2, the order alternating from round to round (1, 2; then 2, 1; ...): this VM's speed
drifts by tens of percent within minutes, and one campaign after the other read 108.7 %
and then 82.4 % on the same code. Throughput = runs / wall time from the first
submission to the last row written, summed over the rounds (the cluster start-up is
excluded, each worker's first run includes loading the compiled kernel). Efficiency at
2 workers = throughput(2) / (2 throughput(1)); each round's own is in the JSON line.
"mean run" is the mean wall time of one run inside its worker: if it grows with 2
workers, the cores were shared (with the scheduler, the client or other jobs), not lost
in Dask.
Prints a table and one JSON line. Not a test: numbers depend on the machine and load.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path
from typing import Any

from iap.campaign.report import load_rows
from iap.campaign.runner import prepare, run_campaign
from iap.campaign.sampling import CampaignSpec
from iap.scenario.loader import load_scenario, with_overrides


def throughput(n_workers: int, runs: int, duration_s: float, kind: str) -> dict[str, Any]:
    sc = with_overrides(
        load_scenario("paper-flight"), duration_s=duration_s, **{"controller.kind": kind}
    )
    spec = CampaignSpec(sc.model_dump(mode="json"), 0, ("initial",), {})
    with tempfile.TemporaryDirectory() as tmp:
        out = run_campaign(prepare(Path(tmp) / "c", spec, runs, False), n_workers=n_workers)
        task_s = [r["task_wall_s"] for r in load_rows(Path(tmp) / "c")]
    return {
        "workers": out.n_workers,
        "runs": out.ran,
        "wall_s": out.wall_time_s,
        "runs_per_min": out.runs_per_minute,
        "mean_task_s": sum(task_s) / len(task_s),
    }


def interleaved(runs: int, duration_s: float, kind: str, rounds: int) -> list[list[dict[str, Any]]]:
    """Each round's campaigns, indexed [round][0 for 1 worker, 1 for 2 workers]; the two
    take turns, the first of a round alternating."""
    out = []
    for r in range(rounds):
        order = (1, 2) if r % 2 == 0 else (2, 1)
        by_workers = {w: throughput(w, runs, duration_s, kind) for w in order}
        out.append([by_workers[1], by_workers[2]])
    return out


def total(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """One configuration's campaigns over the rounds, as one."""
    runs = sum(r["runs"] for r in rows)
    wall_s = sum(r["wall_s"] for r in rows)
    return {
        "workers": rows[0]["workers"],
        "runs": runs,
        "wall_s": wall_s,
        "runs_per_min": 60.0 * runs / wall_s,
        "mean_task_s": sum(r["mean_task_s"] * r["runs"] for r in rows) / runs,
    }


def efficiency(one: dict[str, Any], two: dict[str, Any]) -> float:
    return float(two["runs_per_min"] / (2 * one["runs_per_min"]))


def main() -> None:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 100
    duration_s = float(sys.argv[2]) if len(sys.argv) > 2 else 8.0
    kind = sys.argv[3] if len(sys.argv) > 3 else "geometric"
    rounds = int(sys.argv[4]) if len(sys.argv) > 4 else 2
    per_round = interleaved(runs, duration_s, kind, rounds)
    rows = [total([r[i] for r in per_round]) for i in (0, 1)]
    eff = efficiency(*rows)
    print(f"paper-flight, {kind}, {runs} runs of {duration_s:g} s per configuration and round")
    print(f"{'workers':>8}{'runs':>6}{'wall (s)':>12}{'runs/min':>12}{'mean run (s)':>14}")
    for r in rows:
        print(
            f"{r['workers']:>8}{r['runs']:>6}{r['wall_s']:>12.1f}{r['runs_per_min']:>12.1f}"
            f"{r['mean_task_s']:>14.3f}"
        )
    each = [efficiency(*r) for r in per_round]
    print(
        f"scaling efficiency at 2 workers: {100 * eff:.1f}% over {rounds} rounds "
        f"(each round: {', '.join(f'{100 * e:.1f}%' for e in each)})"
    )
    result = {"benchmark": "campaign_throughput", "controller": kind, "duration_s": duration_s}
    print(
        json.dumps(
            result
            | {
                "rounds": rounds,
                "results": rows,
                "efficiency_2_workers": eff,
                "efficiency_2_workers_per_round": each,
            }
        )
    )


if __name__ == "__main__":
    main()
