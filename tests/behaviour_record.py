"""The deterministic summary of the three reference flights, for the behaviour test.

``python tests/behaviour_record.py`` re-records tests/fixtures/behaviour/*.json; do it
only for a change that is meant to change the flights, and say so in the commit.

The flights are recorded and checked in a fresh interpreter with the CPU-dependent
arithmetic pinned (:data:`PINNED_ENV`). numpy's OpenBLAS picks its kernels by CPU, and
their sums round differently: the same code on an AMD EPYC and on an AVX-512 Intel
machine flew paper-sim apart by 1e-4 m in the obstacle's clearance and 0.007 deg in the
largest joint angle, through one borderline twin takeover (seen 2026-12-25; with
OpenBLAS forced to the other machine's kernels, the flights were equal bit for bit).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from iap.analysis.metrics import summarize
from iap.scenario.loader import load_scenario
from iap.sim.loop import Simulation

SCENARIOS = ("paper-flight", "paper-sim", "track-6d")
#: Read by the libraries as they load, so set for a new interpreter: OpenBLAS's AVX2 kernels
#: (numpy's and scipy's; every x86-64 CPU CI runs on has AVX2) and numpy's own SIMD loops
#: held below AVX-512; and nothing loaded from the disk cache (a producible set computed
#: by an unpinned process would carry that process's sums).
PINNED_ENV = {
    "OPENBLAS_CORETYPE": "Haswell",
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
    "IAP_NO_DISK_CACHE": "1",
}
_MARK = "behaviour summary: "
FIXTURES = Path(__file__).parent / "fixtures" / "behaviour"
#: Summary fields that measure the wall clock (differ between any two runs).
WALL_CLOCK = {
    "wall_time_s",
    "realtime_factor",
    "solver.first_solve_ms",
    "solver.solve_time_ms_median",
    "solver.solve_time_ms_p99",
    "solver.solve_time_ms_max",
    "solver.setup_time_s",
    "solver.solves_over_time_budget",
    "solver.codegen_build_time_s",
    "solver.producible_set_time_s",
    "solver.reconfiguration_time_s",
}


def deterministic(summary: dict, prefix: str = "") -> dict:
    """The summary flattened to dotted keys, without the wall-clock fields."""
    out: dict = {}
    for key, value in summary.items():
        path = f"{prefix}{key}"
        if path in WALL_CLOCK:
            continue
        if isinstance(value, dict):
            out |= deterministic(value, f"{path}.")
        else:
            out[path] = value
    return out


def fly(name: str) -> dict:
    """The deterministic summary of scenario ``name``'s flight, in this interpreter."""
    sim = Simulation(load_scenario(name))
    result = sim.run()
    return json.loads(json.dumps(deterministic(summarize(result, sim.model, sim.bounds))))


def fly_pinned(name: str) -> dict:
    """:func:`fly` in a fresh interpreter with :data:`PINNED_ENV`."""
    run = subprocess.run(
        [sys.executable, __file__, "--print", name],
        env=os.environ | PINNED_ENV,
        capture_output=True,
        text=True,
    )
    lines = [ln for ln in run.stdout.splitlines() if ln.startswith(_MARK)]
    if run.returncode != 0 or not lines:
        raise RuntimeError(f"flying {name} failed (exit {run.returncode}): {run.stderr[-2000:]}")
    summary: dict = json.loads(lines[-1][len(_MARK) :])
    return summary


if __name__ == "__main__":
    if sys.argv[1:2] == ["--print"]:  # the child of fly_pinned (acados prints to stdout too)
        print(_MARK + json.dumps(fly(sys.argv[2])))
        sys.exit(0)
    FIXTURES.mkdir(parents=True, exist_ok=True)
    for name in sys.argv[1:] or SCENARIOS:
        (FIXTURES / f"{name}.json").write_text(json.dumps(fly_pinned(name), indent=1) + "\n")
        print(f"recorded {name}")
