"""PX4 bridge cost: time per outer step to send n SET_ATTITUDE_TARGET and read replies,
and the closed loop's speed with and without the bridge (loopback PX4-like endpoints).

Run: .venv/bin/python benchmarks/px4_bridge.py
Prints a table and one JSON line. Not a test: numbers depend on the machine. The
endpoints run as threads of this process, so their work (and the GIL) is in the numbers.
"""

from __future__ import annotations

import json
import time

import numpy as np

from iap.px4.bridge import LinkSpec, Px4Bridge
from iap.px4.endpoint import Px4LikeEndpoint
from iap.px4.run import run_bridge
from iap.px4.thrust_map import ThrustMap
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.loop import Simulation


def send_us(n: int, steps: int = 2000) -> float:
    eps = [Px4LikeEndpoint("udpin:127.0.0.1:0", i + 1).start() for i in range(n)]
    try:
        links = [LinkSpec(f"udpout:127.0.0.1:{e.port}", i + 1) for i, e in enumerate(eps)]
        with Px4Bridge(links, [ThrustMap(35.0)] * n) as br:
            R, T = np.stack([np.eye(3)] * n), np.full(n, 15.0)
            br.send(R, T)
            t0 = time.perf_counter()
            for _ in range(steps):
                br.send(R, T)
            return (time.perf_counter() - t0) / steps * 1e6
    finally:
        for e in eps:
            e.close()


def closed_loop(name: str, duration_s: float = 10.0) -> tuple[float, float]:
    sc = with_overrides(load_scenario(name), duration_s=duration_s)
    Simulation(with_overrides(sc, duration_s=0.1)).run()  # warm up the compiled kernel
    plain = Simulation(sc).run().wall_time_s
    n = len(sc.sub_uav)
    eps = [Px4LikeEndpoint("udpin:127.0.0.1:0", i + 1).start() for i in range(n)]
    try:
        links = [LinkSpec(f"udpout:127.0.0.1:{e.port}", i + 1) for i, e in enumerate(eps)]
        rep = run_bridge(sc, links, realtime=False, linger_s=0.0)
    finally:
        for e in eps:
            e.close()
    return plain, rep["wall_time_s"]


def main() -> None:
    rows = []
    for name in ("paper-flight", "paper-sim"):
        n = len(load_scenario(name).sub_uav)
        plain, bridged = closed_loop(name)
        rows.append(
            {
                "scenario": name,
                "n_links": n,
                "send_and_poll_us_per_step": send_us(n),
                "wall_10s_sim_plain_s": plain,
                "wall_10s_sim_bridged_s": bridged,
            }
        )
    print(
        f"{'scenario':<14}{'links':>6}{'send+poll/step (us)':>22}"
        f"{'10 s sim wall plain (s)':>26}{'bridged (s)':>14}"
    )
    for r in rows:
        print(
            f"{r['scenario']:<14}{r['n_links']:>6}{r['send_and_poll_us_per_step']:>22.1f}"
            f"{r['wall_10s_sim_plain_s']:>26.2f}{r['wall_10s_sim_bridged_s']:>14.2f}"
        )
    print(json.dumps({"benchmark": "px4_bridge", "results": rows}))


if __name__ == "__main__":
    main()
