"""The deterministic summary of the three reference flights, for the behaviour test.

``python tests/behaviour_record.py`` re-records tests/fixtures/behaviour/*.json; do it
only for a change that is meant to change the flights, and say so in the commit.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from iap.analysis.metrics import summarize
from iap.scenario.loader import load_scenario
from iap.sim.loop import Simulation

SCENARIOS = ("paper-flight", "paper-sim", "track-6d")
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
    sim = Simulation(load_scenario(name))
    result = sim.run()
    return json.loads(json.dumps(deterministic(summarize(result, sim.model, sim.bounds))))


if __name__ == "__main__":
    FIXTURES.mkdir(parents=True, exist_ok=True)
    for name in sys.argv[1:] or SCENARIOS:
        (FIXTURES / f"{name}.json").write_text(json.dumps(fly(name), indent=1) + "\n")
        print(f"recorded {name}")
