"""Where gmpc's QP time goes: HPIPM's iterations and time per iteration, per channel.

Run: .venv/bin/python benchmarks/qp_iterations.py [scenario] [duration_s]
(default paper-flight, 10 s). Flies the scenario with gmpc on one pinned core (the
caller's pinning, e.g. ``taskset -c 1``) and reads, after every acados solve, the QP's
own status and iterations (``AcadosChannelSolver.last_qp``) and acados' timers
(``time_qp_solver_call``: HPIPM alone; ``time_lin``: the linearisation). Prints a table
per channel and solver mode, the steps that solved a channel's QP more than once (the
working sets' re-solves, docs/gmpc.md "Where the p99 comes from"), and one JSON line.
Iteration counts are exact; times depend on the machine and its load (state it).
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from typing import Any

import numpy as np

from iap.control.gmpc.acados_solver import AcadosChannelSolver, acados_status
from iap.control.gmpc.backend import SolveStatus
from iap.control.gmpc.controller import GmpcController
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.loop import Simulation


class _Log:
    """The solves of one flight: (step, channel, mode, QP status, iterations, µs, µs)."""

    def __init__(self) -> None:
        self.step = -1
        self.rows: list[tuple[int, str, str, int, int, float, float]] = []


class _Watched:
    """An AcadosChannelSolver whose solves are logged (every other call passes)."""

    def __init__(self, inner: AcadosChannelSolver, log: _Log):
        self._inner, self._log = inner, log
        self._mode = "robust" if "robust" in inner.description else "speed"

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def solve(self) -> Any:
        status = self._inner.solve()
        qp_status, iters = self._inner.last_qp()
        acados = self._inner._solver  # its own timers (s)
        qp_us = float(np.sum(acados.get_stats("time_qp_solver_call"))) * 1e6
        lin_us = float(np.sum(acados.get_stats("time_lin"))) * 1e6
        self._log.rows.append(
            (self._log.step, self._inner.ch.name, self._mode, qp_status, iters, qp_us, lin_us)
        )
        return status


def measure(name: str, duration_s: float) -> dict[str, Any]:
    sc = with_overrides(load_scenario(name), duration_s=duration_s, **{"controller.kind": "gmpc"})
    sim = Simulation(sc)
    ctl = sim.controller
    assert isinstance(ctl, GmpcController)
    log = _Log()
    ctl.instrument(lambda solver, i: _Watched(solver, log))
    compute = ctl.compute

    def counted(*args: Any, **kwargs: Any) -> Any:
        log.step += 1
        return compute(*args, **kwargs)

    ctl.compute = counted  # type: ignore[method-assign]
    sim.run()
    rows = [r for r in log.rows if r[0] > 0]  # step 0: the converged first solve
    per: dict[str, Any] = {}
    for ch, mode in sorted({(r[1], r[2]) for r in rows}):
        sel = [r for r in rows if r[1] == ch and r[2] == mode]
        it = np.array([r[4] for r in sel])
        qp = np.array([r[5] for r in sel])
        per[f"{ch}/{mode}"] = {
            "solves": len(sel),
            "iterations_median": float(np.median(it)),
            "iterations_p90": float(np.percentile(it, 90)),
            "iterations_max": int(it.max()),
            "at_iteration_limit": sum(acados_status(r[3]) is SolveStatus.MAX_ITER for r in sel),
            "qp_us_median": float(np.median(qp)),
            "us_per_iteration_median": float(np.median(qp / np.maximum(it, 1))),
            "lin_us_median": float(np.median([r[6] for r in sel])),
        }
    solves_per_step: dict[tuple[int, str], int] = defaultdict(int)
    for r in rows:
        solves_per_step[(r[0], r[1])] += 1
    resolved = sorted({s for (s, _), n in solves_per_step.items() if n > 1})
    return {
        "scenario": name,
        "duration_s": duration_s,
        "steps": log.step,
        "channels": per,
        "steps_with_a_resolve": len(resolved),
        "resolve_steps_t_s": [round(s * ctl.period_s, 2) for s in resolved],
    }


def format_table(m: dict[str, Any]) -> str:
    lines = [
        f"{m['scenario']}, {m['duration_s']} s, {m['steps']} steps after the first",
        "channel/mode      solves  iters med / p90 / max  at limit  QP us med  us/iter  lin us",
    ]
    for key, c in m["channels"].items():
        lines.append(
            f"{key:<17} {c['solves']:6d}  {c['iterations_median']:5.1f} / "
            f"{c['iterations_p90']:5.1f} / {c['iterations_max']:3d}  {c['at_iteration_limit']:8d}"
            f"  {c['qp_us_median']:9.0f}  {c['us_per_iteration_median']:7.1f}"
            f"  {c['lin_us_median']:6.0f}"
        )
    times = m["resolve_steps_t_s"]
    span = f" ({times[0]}–{times[-1]} s)" if times else ""
    lines.append(f"steps that solved a QP again: {m['steps_with_a_resolve']}{span}")
    return "\n".join(lines)


def main() -> None:
    name = sys.argv[1] if len(sys.argv) > 1 else "paper-flight"
    duration = float(sys.argv[2]) if len(sys.argv) > 2 else 10.0
    m = measure(name, duration)
    print(format_table(m))
    print(json.dumps(m))


if __name__ == "__main__":
    main()
