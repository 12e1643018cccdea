"""Swarmlink scalability: bus load and worst-case setpoint latency against n and rate.

Run: .venv/bin/python benchmarks/bus_scalability.py [--write docs/bus-scalability.md]
Prints tables and one JSON line. Analysis (iap.bus.study): exact frame lengths of
representative frames and worst-case stuffing, response-time bound of a setpoint group;
cross-checked by short bus-only simulations (iap.bus.link on the discrete-event bus).
Telemetry is sent at the setpoint rate (each sub-UAV reports as often as it is
commanded); a second table gives the largest n with telemetry at 50 Hz.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from iap.bus.study import analyse, simulate_bus_only
from iap.bus.timing import BusTiming
from iap.model.platform import PlatformModel
from iap.scenario.loader import load_scenario
from iap.scenario.schema import BusConfig, PlatformSpec, SubUavSpec

NS = [3, 4, 6, 8, 12, 16, 20, 24, 32]
RATES_HZ = [100, 200, 250, 300, 400, 500]
BUSES = [  # (label, timing, auth)
    ("classic 500 kbit/s", BusTiming(False, 500e3), False),
    ("classic 1 Mbit/s", BusTiming(False, 1e6), False),
    ("FD 1 / 2 Mbit/s", BusTiming(True, 1e6, 2e6), False),
    ("FD 1 / 4 Mbit/s", BusTiming(True, 1e6, 4e6), False),
    ("FD 1 / 8 Mbit/s", BusTiming(True, 1e6, 8e6), False),
    ("FD 1 / 4 Mbit/s + SecOC (8-byte MAC)", BusTiming(True, 1e6, 4e6), True),
]
LOAD_MAX = 0.5


def largest_n(timing, auth, rate_hz, telemetry_hz) -> int:
    best = 0
    for n in range(1, 33):
        a = analyse(n, timing, rate_hz, telemetry_hz, auth=auth)
        if a.load_worst <= LOAD_MAX and a.setpoint_latency_worst_s is not None:
            best = n
    return best


def cell(a) -> str:
    lat = a.setpoint_latency_worst_s
    return f"{100 * a.load_worst:.0f}% / {'-' if lat is None else f'{1e3 * lat:.2f}'}"


def simulated(label, timing, auth, n, rate_hz):
    """A bus-only simulation of n sub-UAVs in a star (paper-sim's sub-UAV spec)."""
    base = load_scenario("paper-sim").sub_uav[0]
    subs = [
        SubUavSpec(**{**base.model_dump(), "position_m": (0.5 * np.cos(a), 0.5 * np.sin(a), 0.0)})
        for a in 2 * np.pi * np.arange(n) / n
    ]
    model = PlatformModel.from_specs(
        PlatformSpec(mass_kg=1.5, inertia_kgm2=((0.03, 0, 0), (0, 0.03, 0), (0, 0, 0.05))), subs
    )
    cfg = BusConfig(
        kind="fd" if timing.fd else "classic",
        nominal_bitrate_bps=int(timing.nominal_bitrate_bps),
        data_bitrate_bps=int(timing.data_bitrate_bps) if timing.fd else 4_000_000,
        setpoint_rate_hz=rate_hz,
        telemetry_rate_hz=rate_hz,
        auth={"enabled": auth},
    )
    out = simulate_bus_only(cfg, model, duration_s=0.5, step_s=0.004, seed=1)
    a = analyse(n, timing, rate_hz, rate_hz, auth=auth)
    return {
        "bus": label,
        "n": n,
        "rate_hz": rate_hz,
        "load_sim": out["load"],
        "load_analysis_actual": a.load_typical,
        "load_analysis_worst": a.load_worst,
        "latency_sim_max_s": out["setpoint_latency_s"]["max"],
        "latency_sim_p99_s": out["setpoint_latency_s"]["p99"],
        "latency_bound_s": a.setpoint_latency_worst_s,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--write", type=Path, help="write the markdown study here")
    args = ap.parse_args(argv)
    md = []
    results = {"load_max": LOAD_MAX, "tables": {}, "largest_n_250hz": {}, "simulated": []}
    for label, timing, auth in BUSES:
        md.append(f"\n### {label}\n")
        md.append("| n | " + " | ".join(f"{r} Hz" for r in RATES_HZ) + " |")
        md.append("|---|" + "---|" * len(RATES_HZ))
        table = {}
        for n in NS:
            row = [analyse(n, timing, r, r, auth=auth) for r in RATES_HZ]
            table[n] = [(a.load_worst, a.setpoint_latency_worst_s) for a in row]
            md.append(f"| {n} | " + " | ".join(cell(a) for a in row) + " |")
        results["tables"][label] = table
    md.append("\n### Largest n at 250 Hz with worst-case load <= 50 %\n")
    md.append("| bus | telemetry at 250 Hz | telemetry at 50 Hz |")
    md.append("|---|---|---|")
    for label, timing, auth in BUSES:
        a, b = largest_n(timing, auth, 250, 250), largest_n(timing, auth, 250, 50)
        results["largest_n_250hz"][label] = {"telemetry_250hz": a, "telemetry_50hz": b}
        md.append(f"| {label} | {a} | {b} |")
    md.append("\n### Cross-check: bus-only simulation (0.5 s) against the analysis\n")
    md.append(
        "| bus | n | rate | load sim | load analysis (actual / worst) | "
        "latency sim p99 / max (ms) | bound (ms) |"
    )
    md.append("|---|---|---|---|---|---|---|")
    for label, timing, auth in (BUSES[1], BUSES[3], BUSES[5]):
        for n in (6, 16):
            r = simulated(label, timing, auth, n, 250)
            results["simulated"].append(r)
            bound = r["latency_bound_s"]
            md.append(
                f"| {label} | {n} | 250 Hz | {100 * r['load_sim']:.1f}% | "
                f"{100 * r['load_analysis_actual']:.1f}% / {100 * r['load_analysis_worst']:.1f}% "
                f"| {1e3 * r['latency_sim_p99_s']:.3f} / {1e3 * r['latency_sim_max_s']:.3f} | "
                f"{'overloaded' if bound is None else f'{1e3 * bound:.3f}'} |"
            )
    text = "\n".join(md)
    print(text)
    print(json.dumps(results["largest_n_250hz"] | {"simulated": results["simulated"]}))
    if args.write:
        head = (
            args.write.read_text().split("<!-- generated -->")[0]
            if args.write.exists()
            else "# Swarmlink scalability\n\n"
        )
        args.write.write_text(head + "<!-- generated -->\n" + text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
