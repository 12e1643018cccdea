"""How long gmpc's reconfiguration takes: one rebuild, every single failure, a cached switch.

For each scenario: a fresh rebuild without sub-UAV 1 (new producible set, torque
bound, terminal sets; the compiled solvers re-parametrised), then the other
single-failure configurations precomputed (GmpcController.precompute_reconfigurations),
then a switch to each precomputed one. Wall clock: run it on a quiet machine. The
producible sets are computed, not loaded: the disk cache is off (iap.disk_cache).

    python benchmarks/reconfigure_time.py [scenario ...]
"""

from __future__ import annotations

import json
import math
import os
import sys
import time

import numpy as np

os.environ["IAP_NO_DISK_CACHE"] = "1"  # time the computations, not their loading

from iap.scenario.loader import load_scenario  # noqa: E402
from iap.sim.loop import Simulation  # noqa: E402


def main(names: list[str]) -> None:
    out = {"load_average": os.getloadavg()[0], "scenarios": {}}
    for name in names:
        sc = load_scenario(name)
        sim = Simulation(sc)
        c, alloc, n = sim.controller, sim.allocator, sim.model.n
        margin = math.radians(sc.fault_detection.cone_margin_deg)
        res = {"excludable": [i + 1 for i in range(n) if alloc.can_exclude(i)]}
        if alloc.can_exclude(0):
            mask = np.ones(n, dtype=bool)
            mask[0] = False
            res["fresh_rebuild_s"] = c.reconfigure(mask, None, cone_margin_rad=margin)["elapsed_s"]
        res["precompute_others_s"] = c.precompute_reconfigurations(alloc.can_exclude, margin)
        switch = {}
        for i in res["excludable"]:
            mask = np.ones(n, dtype=bool)
            mask[i - 1] = False
            t0 = time.perf_counter()
            info = c.reconfigure(mask, None, cone_margin_rad=margin)
            switch[i] = {
                "switch_ms": 1e3 * (time.perf_counter() - t0),
                "torque_nm": info["torque_nm"],
                "certified": info["certified"],
            }
        res["switch"] = switch
        out["scenarios"][name] = res
        print(f"{name}: {res}")
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1:] or ["paper-sim", "paper-flight"])
