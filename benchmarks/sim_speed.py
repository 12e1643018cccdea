"""Simulator speed: physics step cost and closed-loop real-time factor.

Run: .venv/bin/python benchmarks/sim_speed.py
Prints a table and one JSON line. Not a test: numbers depend on the machine.
"""

from __future__ import annotations

import json
import time

import numpy as np

from iap.dynamics.full_plant import PlantInputs
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.loop import Simulation


def physics_step_us(name: str, n_steps: int = 20_000) -> float:
    sim = Simulation(load_scenario(name))
    s = sim.initial_state()
    n = sim.model.n
    u = PlantInputs(np.full(n, sim.model.hover_thrust_total_n / n), np.zeros((n, 3)))
    sim.plant.advance(s, u, 1e-3, 10)  # compile / warm up
    t0 = time.perf_counter()
    sim.plant.advance(s, u, 1e-3, n_steps)
    return (time.perf_counter() - t0) / n_steps * 1e6


def closed_loop(name: str, duration_s: float = 10.0) -> tuple[float, float]:
    sc = with_overrides(load_scenario(name), duration_s=duration_s)
    Simulation(with_overrides(sc, duration_s=0.1)).run()  # warm up
    r = Simulation(sc).run()
    return r.wall_time_s, r.simulated_s / r.wall_time_s


def main() -> None:
    rows = []
    for name in ("paper-flight", "paper-sim"):
        step = physics_step_us(name)
        wall, rtf = closed_loop(name)
        rows.append(
            {
                "scenario": name,
                "physics_step_us": step,
                "wall_10s_sim_s": wall,
                "realtime_factor": rtf,
            }
        )
    print(
        f"{'scenario':<14}{'physics step (us)':>20}{'10 s flight wall (s)':>24}{'x real time':>14}"
    )
    for r in rows:
        print(
            f"{r['scenario']:<14}{r['physics_step_us']:>20.2f}{r['wall_10s_sim_s']:>24.2f}"
            f"{r['realtime_factor']:>14.2f}"
        )
    print(json.dumps({"benchmark": "sim_speed", "results": rows}))


if __name__ == "__main__":
    main()
