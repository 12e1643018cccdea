"""Simulator speed: physics step cost and closed-loop real-time factor.

Run: .venv/bin/python benchmarks/sim_speed.py [duration_s] [repeats]
For paper-flight and paper-sim: the compiled physics step, and the closed-loop
real-time factor (simulated s / wall s) with the geometric law and with gmpc, each with
an outer period in one compiled call (the default) and stepped loop instant by loop
instant (``Simulation(..., compiled_period=False)``; both fly the same trajectory).
Each figure is the median of ``repeats`` runs (default 3; all are in the JSON line), the
configurations taking turns round by round (the machine's speed drifts).
Prints a table and one JSON line. Not a test: numbers depend on the machine.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from iap.dynamics.full_plant import PlantInputs
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.loop import Simulation

CONTROLLERS = ("geometric", "gmpc")
PATHS = {"compiled": True, "per_chunk": False}  # column suffix -> compiled_period


def physics_step_us(name: str, n_steps: int = 20_000) -> float:
    sim = Simulation(load_scenario(name))
    s = sim.initial_state()
    n = sim.model.n
    u = PlantInputs(np.full(n, sim.model.hover_thrust_total_n / n), np.zeros((n, 3)))
    sim.plant.advance(s, u, 1e-3, 10)  # compile / warm up
    t0 = time.perf_counter()
    sim.plant.advance(s, u, 1e-3, n_steps)
    return (time.perf_counter() - t0) / n_steps * 1e6


def _scenario(name: str, controller: str, duration_s: float):
    return with_overrides(
        load_scenario(name), duration_s=duration_s, **{"controller.kind": controller}
    )


def realtime_factor(sc, compiled: bool) -> float:
    """Simulated seconds per wall second of one closed-loop run of ``sc``."""
    r = Simulation(sc, compiled_period=compiled).run()
    return r.simulated_s / r.wall_time_s


def measure(name: str, duration_s: float, repeats: int) -> dict[str, object]:
    """The physics step and every (controller, path)'s real-time factors. The runs take
    turns, round by round (each configuration once per round, after a short warm-up of
    each): this machine is a VM whose speed drifts by tens of percent within minutes,
    and configurations run one after the other would be timed on different machines.
    One run is not a figure: the table gives the median over the rounds."""
    row: dict[str, object] = {"scenario": name, "physics_step_us": physics_step_us(name)}
    configs = [(c, p, compiled) for c in CONTROLLERS for p, compiled in PATHS.items()]
    for c, _, compiled in configs:  # warm up (compiled kernels, cached solvers loaded)
        realtime_factor(_scenario(name, c, 0.1), compiled)
    runs: dict[str, list[float]] = {f"{c}_{p}": [] for c, p, _ in configs}
    for _ in range(repeats):
        for c, p, compiled in configs:
            runs[f"{c}_{p}"].append(realtime_factor(_scenario(name, c, duration_s), compiled))
    for key, values in runs.items():
        row[f"realtime_factor_{key}"] = float(np.median(values))
        row[f"realtime_factor_{key}_runs"] = values
    return row


def print_table(rows: list[dict[str, object]], duration_s: float) -> None:
    heads = [f"{c} {p}" for c in CONTROLLERS for p in PATHS]
    print(f"closed loop: x real time over {duration_s:g} s flights, median of the runs")
    print(f"{'scenario':<14}{'physics step (us)':>19}" + "".join(f"{h:>20}" for h in heads))
    for r in rows:
        cells = "".join(
            f"{r[f'realtime_factor_{c}_{p}']:>20.2f}" for c in CONTROLLERS for p in PATHS
        )
        print(f"{r['scenario']:<14}{r['physics_step_us']:>19.2f}" + cells)


def main() -> None:
    duration_s = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 3
    rows = [measure(name, duration_s, repeats) for name in ("paper-flight", "paper-sim")]
    print_table(rows, duration_s)
    line = {"benchmark": "sim_speed", "duration_s": duration_s, "repeats": repeats}
    print(json.dumps({**line, "results": rows}))


if __name__ == "__main__":
    main()
