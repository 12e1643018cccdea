"""`iap bench mpc`: the same OCP solved by gmpc, do-mpc (IPOPT) and a naive acados OCP.

The problem: paper-flight with every constraint of (8) active in the run, one sphere
obstacle on the straight path, dt = 0.05 s, N = 20 and N = 40. For each horizon:

1. the reference closed loop: gmpc's problem solved to convergence by IPOPT at every
   step (``GmpcController(backend="ipopt")``); its states are *the* trajectory;
2. every solver is then called at exactly those states, in order (so each warm-starts
   from its own previous solution), timing the whole ``compute`` call -- the time a
   flight computer would spend -- on one pinned core. The solvers take turns, block
   by block of the states (:func:`interleaved_times`), so that their times sample the
   same phases of the machine and their ratios are fair;
3. every solver also flies the closed loop itself; its closed-loop cost
   sum_k T (N_r + N_t) (the OCP's stage cost along the flown trajectory) is compared
   with the reference's.
Prints a table and one JSON line with the ratios.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from iap.analysis.metrics import summarize
from iap.control.base import OuterController, PlatformState
from iap.disk_cache import cache_base
from iap.fingerprint import code_fingerprint
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.loop import Simulation
from iap.so3 import E3, matrix_from_quat_wxyz, vee

SOLVERS = ("gmpc", "acados-naive", "do-mpc")


def bench_scenario(horizon: int, duration_s: float):
    """paper-flight with a 1 m sphere just off the straight path, horizon N."""
    sc = load_scenario("paper-flight")
    start, goal = np.array(sc.initial.position_m), np.array(sc.target.position_m)
    centre = 0.5 * (start + goal) + np.array([0.0, 0.15, 0.0])
    return with_overrides(
        sc,
        **{
            "name": f"bench-mpc-N{horizon}",
            "duration_s": duration_s,
            "controller.gmpc.horizon_steps": horizon,
            "obstacle": [{"center_m": tuple(centre), "radius_m": 1.0}],
        },
    )


def make_controller(name: str, sim: Simulation, sc) -> OuterController:
    if name == "gmpc":
        from iap.control.gmpc.controller import GmpcController

        return GmpcController(sim.model, sim.bounds, sc, sim.reference)
    if name == "ipopt":
        from iap.control.gmpc.controller import GmpcController

        return GmpcController(sim.model, sim.bounds, sc, sim.reference, backend="ipopt")
    if name == "acados-naive":
        from iap.bench.naive_acados import NaiveAcadosMpc

        return NaiveAcadosMpc(sim.model, sim.bounds, sc, sim.reference)
    if name == "do-mpc":
        from iap.bench.dompc import DoMpcController

        return DoMpcController(sim.model, sim.bounds, sc, sim.reference)
    raise ValueError(f"unknown solver {name!r}")


def closed_loop_cost(sc, sim: Simulation, traj: dict) -> float:
    """sum_k T (N_r + N_t) along a logged closed loop (the OCP's stage cost, eq. 8)."""
    w, g = sc.controller.gmpc.weights, sc.controller.geometric
    m, grav, wc = sim.model.mass_total_kg, sim.model.gravity_mps2, sim.model.com_in_mp_m
    T = 1.0 / sc.controller.rate_hz
    J = 0.0
    for k in range(len(traj["t_s"])):
        R = matrix_from_quat_wxyz([traj[f"q_{c}"][k] for c in "wxyz"])
        Rd = matrix_from_quat_wxyz([traj[f"qd_{c}"][k] for c in "wxyz"])
        p = np.array([traj[f"p_{a}_m"][k] for a in "xyz"]) + R @ wc
        pd = np.array([traj[f"pd_{a}_m"][k] for a in "xyz"]) + Rd @ wc
        v = np.array([traj[f"v_{a}_mps"][k] for a in "xyz"])
        om = np.array([traj[f"w_{a}_radps"][k] for a in "xyz"])
        u = np.array(
            [traj[f"u_cmd_{s}"][k] for s in ("fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm")]
        )
        Re = Rd.T @ R
        eR = vee(Re)
        we = om + g.k1_per_s * eR
        pe = p - pd
        ve = v + g.k3_per_s * pe
        dF = R @ u[:3] + m * grav * E3
        J += T * (
            w.q_attitude * (3 - np.trace(Re))
            + w.q11 * eR @ eR
            + w.q12 * we @ we
            + w.r1 * u[3:] @ u[3:]
            + w.q21 * pe @ pe
            + w.q22 * ve @ ve
            + w.r21 * dF @ dF
        )
    return float(J)


@dataclass
class SolverResult:
    name: str
    times_ms: np.ndarray
    failures: int
    closed_loop_cost: float
    closed_loop_status: str

    def row(self, ref_cost: float) -> dict:
        t = self.times_ms
        return {
            "solver": self.name,
            "median_ms": float(np.median(t)),
            "p99_ms": float(np.percentile(t, 99)),
            "max_ms": float(t.max()),
            "failures": self.failures,
            "closed_loop_cost_rel": self.closed_loop_cost / ref_cost - 1.0,
            "closed_loop_status": self.closed_loop_status,
        }


def _states(sim: Simulation, traj: dict) -> list[PlatformState]:
    """The PlatformState of every logged step (system COM, as controllers see)."""
    out = []
    wc = sim.model.com_in_mp_m
    for k in range(len(traj["t_s"])):
        R = matrix_from_quat_wxyz([traj[f"q_{c}"][k] for c in "wxyz"])
        p = np.array([traj[f"p_{a}_m"][k] for a in "xyz"]) + R @ wc
        v = np.array([traj[f"v_{a}_mps"][k] for a in "xyz"])
        w = np.array([traj[f"w_{a}_radps"][k] for a in "xyz"])
        t = float(traj["t_s"][k])
        out.append(PlatformState(t, p, v, R, w))
    return out


def _failures(stats: dict | None) -> int:
    if not stats:
        return 0
    f = stats.get("failures", 0)
    return int(sum(f.values())) if isinstance(f, dict) else int(f)


def reference_path(sc) -> Path:
    """Where the reference closed loop of scenario ``sc`` is kept: next to the solver
    cache, named by the iap source's fingerprint and the scenario, so any change to
    either computes it again."""
    spec = json.dumps({"code": code_fingerprint(), "scenario": sc.model_dump(mode="json")})
    key = hashlib.sha256(spec.encode()).hexdigest()[:16]
    return cache_base() / "bench" / f"reference-{sc.name}-{key}.npz"


def reference_loop(sc, log=print) -> tuple[dict, float]:
    """The reference closed loop of ``sc`` (gmpc's problem solved to convergence by IPOPT
    at every step): its trajectory and closed-loop cost. Deterministic, so it is computed
    once per code and scenario and loaded from :func:`reference_path` afterwards (it is
    most of the benchmark's time: about 12 min at N = 20, over 30 min at N = 40)."""
    path = reference_path(sc)
    if path.is_file():
        with np.load(path) as z:
            traj = {k: z[k] for k in z.files if k != _COST_KEY}
            cost = float(z[_COST_KEY])
        log(f"{sc.name}: reference closed loop (IPOPT to convergence) from {path}")
        return traj, cost
    log(f"{sc.name}: reference closed loop (IPOPT to convergence) ...")
    sim = Simulation(sc)
    sim.controller = make_controller("ipopt", sim, sc)
    ref = sim.run()
    if ref.counters.error:
        raise RuntimeError(f"reference run failed: {ref.counters.error}")
    traj = {k: np.asarray(v) for k, v in ref.trajectory.items()}
    cost = closed_loop_cost(sc, sim, traj)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.npz")
    np.savez(tmp, **traj, **{_COST_KEY: np.array(cost)})
    tmp.replace(path)  # whole or not at all, also with two benchmarks at once
    return traj, cost


#: the closed-loop cost's entry in a cached reference (trajectory columns never start "__")
_COST_KEY = "__closed_loop_cost__"


#: states each solver takes in turn in :func:`interleaved_times` (1 s of flight at 50 Hz)
BLOCK_STEPS = 50


def interleaved_times(
    walkers: dict[str, tuple[OuterController, Simulation]],
    states: list[PlatformState],
    block: int = BLOCK_STEPS,
) -> dict[str, np.ndarray]:
    """Each controller's ``compute`` time (ms) at every state, in order. The controllers
    take turns block by block of ``block`` states (the order rotating by one each
    block), so all of them sample the same phases of the machine. This VM's speed
    drifts by tens of percent within minutes: timed one after the other, two solvers
    were compared on different machines (the careful naive's ratio came out 0.64x in one
    session and 1.01x in the next). Each controller still sees every state in order
    and warm-starts from its own previous solution."""
    names = list(walkers)
    times: dict[str, list[float]] = {n: [] for n in names}
    for b, start in enumerate(range(0, len(states), block)):
        turn = b % len(names)
        for name in names[turn:] + names[:turn]:
            ctrl, sim = walkers[name]
            for ps in states[start : start + block]:
                t0 = time.perf_counter()
                ctrl.compute(ps, sim.reference)
                times[name].append((time.perf_counter() - t0) * 1e3)
    return {n: np.array(t) for n, t in times.items()}


def run_horizon(horizon: int, duration_s: float, solvers=SOLVERS, log=print) -> dict:
    sc = bench_scenario(horizon, duration_s)
    ref_traj, ref_cost = reference_loop(sc, log)
    states = _states(Simulation(sc), ref_traj)
    walkers = {}
    for name in solvers:
        sim = Simulation(sc)
        walkers[name] = (make_controller(name, sim, sc), sim)
        walkers[name][0].reset()
    log(f"N = {horizon}: {', '.join(solvers)} along the reference trajectory, taking turns ...")
    times = interleaved_times(walkers, states)
    results = {}
    for name in solvers:
        fails = _failures(walkers[name][0].stats())
        log(f"N = {horizon}: {name} in closed loop ...")
        sim = walkers[name][1]
        sim.controller = make_controller(name, sim, sc)
        res = sim.run()
        status = summarize(res, sim.model, sim.bounds)["status"]
        results[name] = SolverResult(
            name, times[name][1:], fails, closed_loop_cost(sc, sim, res.trajectory), status
        )
    rows = [results[n].row(ref_cost) for n in solvers]
    return {"horizon": horizon, "reference_cost": ref_cost, "rows": rows}


def pin_one_core() -> int | None:
    """Run on one core (the goals are per core); returns the core or None."""
    try:
        cpu = sorted(os.sched_getaffinity(0))[-1]
        os.sched_setaffinity(0, {cpu})
        return cpu
    except (AttributeError, OSError):
        return None


def summary_line(per_horizon: list[dict]) -> dict:
    out = {"benchmark": "mpc", "unit": "ms"}
    for h in per_horizon:
        rows = {r["solver"]: r for r in h["rows"]}
        g = rows.get("gmpc")
        key = f"N{h['horizon']}"
        out[key] = {
            n: {k: r[k] for k in ("median_ms", "p99_ms", "max_ms", "failures")}
            | {"cost_rel": r["closed_loop_cost_rel"]}
            for n, r in rows.items()
        }
        if g:
            for other in ("do-mpc", "acados-naive"):
                if other in rows:
                    out[key][f"speedup_vs_{other}"] = rows[other]["median_ms"] / g["median_ms"]
    return out


def format_table(per_horizon: list[dict]) -> str:
    lines = [
        f"{'N':>3} {'solver':<13} {'median ms':>10} {'p99 ms':>9} {'max ms':>9} "
        f"{'fail':>5} {'cost vs conv.':>14} {'closed loop':>12}"
    ]
    for h in per_horizon:
        for r in h["rows"]:
            rel = 100 * r["closed_loop_cost_rel"]
            lines.append(
                f"{h['horizon']:>3} {r['solver']:<13} {r['median_ms']:>10.3f} {r['p99_ms']:>9.3f} "
                f"{r['max_ms']:>9.3f} {r['failures']:>5d} {rel:>+13.3f}% "
                f"{r['closed_loop_status']:>12}"
            )
    lines.append(
        "gmpc solves today's problem (lag state, producible set, observer); acados-naive and "
        "do-mpc keep the issue-3 problem (no lag, U alone, no observer); every cost is the "
        "closed loop's, against IPOPT's converged closed loop of gmpc's problem"
    )
    return "\n".join(lines)


def main(horizons=(20, 40), duration_s: float = 10.0, solvers=SOLVERS, log=print) -> dict:
    cpu = pin_one_core()
    log(f"pinned to core {cpu}" if cpu is not None else "could not pin to one core")
    per_h = [run_horizon(h, duration_s, solvers, log) for h in horizons]
    print(format_table(per_h))
    line = summary_line(per_h)
    print(json.dumps(line))
    return line


if __name__ == "__main__":  # pragma: no cover
    main()
