"""Campaign throughput on a LocalCluster with 1 and 2 workers, and the scaling efficiency.

Run: .venv/bin/python benchmarks/campaign_throughput.py [RUNS] [DURATION_S] [CONTROLLER]
(default 100 runs of paper-flight, 8 s flights, geometric; random initial conditions).
Throughput = runs / wall time from the first submission to the last row written (the
cluster start-up is excluded, each worker's first run includes loading the compiled
kernel). Efficiency at 2 workers = throughput(2) / (2 throughput(1)). "mean run" is the mean
wall time of one run inside its worker: if it grows with 2 workers, the cores were
shared (with the scheduler, the client or other jobs), not lost in Dask.
Prints a table and one JSON line. Not a test: numbers depend on the machine and load.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

from iap.campaign.report import load_rows
from iap.campaign.runner import prepare, run_campaign
from iap.campaign.sampling import CampaignSpec
from iap.scenario.loader import load_scenario, with_overrides


def throughput(n_workers: int, runs: int, duration_s: float, kind: str) -> dict:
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


def main() -> None:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 100
    duration_s = float(sys.argv[2]) if len(sys.argv) > 2 else 8.0
    kind = sys.argv[3] if len(sys.argv) > 3 else "geometric"
    rows = [throughput(w, runs, duration_s, kind) for w in (1, 2)]
    eff = rows[1]["runs_per_min"] / (2 * rows[0]["runs_per_min"])
    print(f"paper-flight, {kind}, {runs} runs of {duration_s:g} s")
    print(f"{'workers':>8}{'wall (s)':>12}{'runs/min':>12}{'mean run (s)':>14}")
    for r in rows:
        print(
            f"{r['workers']:>8}{r['wall_s']:>12.1f}{r['runs_per_min']:>12.1f}"
            f"{r['mean_task_s']:>14.3f}"
        )
    print(f"scaling efficiency at 2 workers: {100 * eff:.1f}%")
    result = {"benchmark": "campaign_throughput", "controller": kind, "duration_s": duration_s}
    print(json.dumps(result | {"results": rows, "efficiency_2_workers": eff}))


if __name__ == "__main__":
    main()
