"""Fault-free campaign-like runs: how far each motor-fault detector stays from a false alarm.

Runs 0..K-1 of a campaign spec (seed 1, the given --randomize groups) are built with
iap.campaign.sampling.build_run and flown one after the other in this process (no
campaign is started, nothing is written). Per run: detections (must be 0), the
telemetry detector's largest |residual| / threshold, the motion detector's largest
shortfall / threshold while isolated and its largest wrench residual. Prints one line
per run and a JSON line.

    python benchmarks/fault_detection_margins.py paper-flight 8 initial,mismatch,disturbance both
"""

from __future__ import annotations

import json
import sys
import time

from iap.campaign.sampling import CampaignSpec, build_run
from iap.scenario.loader import load_scenario
from iap.sim.loop import Simulation


def main(name: str, k: int, groups: tuple[str, ...], source: str) -> None:
    base = load_scenario(name).model_dump(mode="json")
    base["fault_detection"]["source"] = source
    spec = CampaignSpec(base, 1, groups, {})
    rows = []
    for i in range(k):
        st = build_run(spec, i)
        sim = Simulation(st.scenario, st.controller_scenario)
        t0 = time.perf_counter()
        d = sim.run().faults["detector"]
        mo = d.get("motion") or {}
        row = {
            "run": i,
            "thrust_gain": st.scenario.simulation.thrust_gain,
            "detections": len(d["detected"]) + len(mo.get("detected", [])),
            "telemetry_peak_ratio": max(d["peak_residual_over_threshold"])
            if source != "motion"
            else None,
            "motion_peak_ratio": max(mo["peak_shortfall_over_threshold"]) if mo else None,
            "motion_peak_residual": mo.get("peak_residual_norm"),
            "wall_s": time.perf_counter() - t0,
        }
        rows.append(row)
        print(
            " ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items())
        )
    print(json.dumps({"scenario": name, "groups": groups, "source": source, "runs": rows}))


if __name__ == "__main__":
    a = sys.argv[1:]
    main(
        a[0] if a else "paper-flight",
        int(a[1]) if len(a) > 1 else 4,
        tuple((a[2] if len(a) > 2 else "initial,mismatch,disturbance").split(",")),
        a[3] if len(a) > 3 else "both",
    )
