"""The benchmark's comparison controllers (iap.bench) fly paper-flight for 2 s.

Each must solve every step (no failure), keep its output inside U and make progress
toward the target. The do-mpc tests need the optional ``bench`` extra and fly a
shorter horizon (N = 10) to keep IPOPT's share of the suite's time modest.
"""

from __future__ import annotations

import numpy as np
import pytest

from iap.errors import ScenarioError
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.loop import Simulation


def _fly(make, duration_s: float = 2.0):
    sc = with_overrides(
        load_scenario("paper-flight"),
        **{"duration_s": duration_s, "controller.kind": "geometric"},
    )
    sim = Simulation(sc)
    ctrl = make(sim, sc)
    seen = []
    compute = ctrl.compute

    def record(state, reference):
        out = compute(state, reference)
        seen.append((state, reference.at(state.t_s), out))
        return out

    ctrl.compute = record
    sim.controller = ctrl
    return sim, sim.run(), seen


def _check_flight(sim, result, seen):
    assert result.counters.error is None
    assert result.counters.diverged_reason is None
    stats = result.controller_stats
    assert stats["solves"] == len(seen) == result.counters.outer_steps
    assert stats["failures"] == 0
    assert all(np.isfinite(out.u0_body).all() for _, _, out in seen)
    assert max(sim.bounds.violation(out.u0_body, s.R) for s, _, out in seen) <= 1e-9
    first, last = seen[0][0], seen[-1][0]
    target = seen[0][1].p_m
    gain_m = np.linalg.norm(first.p_m - target) - np.linalg.norm(last.p_m - target)
    assert gain_m > 1.0  # from rest, 2 s of flight toward a target 13 m away


def test_naive_acados_flies_paper_flight():
    from iap.bench.naive_acados import NaiveAcadosMpc

    sim, result, seen = _fly(
        lambda sim, sc: NaiveAcadosMpc(sim.model, sim.bounds, sc, sim.reference)
    )
    _check_flight(sim, result, seen)
    assert all(out.info["status"] in (0, 2) for _, _, out in seen)


def test_dompc_flies_paper_flight():
    pytest.importorskip("do_mpc")
    from iap.bench.dompc import DoMpcController

    sim, result, seen = _fly(
        lambda sim, sc: DoMpcController(sim.model, sim.bounds, sc, sim.reference, horizon_steps=10)
    )
    _check_flight(sim, result, seen)
    assert result.controller_stats["horizon_steps"] == 10
    assert all(out.info["status"] == "Solve_Succeeded" for _, _, out in seen)


@pytest.mark.parametrize("name", ["naive", "do-mpc"])
def test_body_frame_bounds_are_refused_with_the_field_named(name):
    sc = with_overrides(load_scenario("paper-flight"), **{"limits.force_frame": "body"})
    sim = Simulation(with_overrides(sc, **{"controller.kind": "geometric"}))
    if name == "naive":
        from iap.bench.naive_acados import NaiveAcadosMpc as Controller
    else:  # refused before do-mpc is imported
        from iap.bench.dompc import DoMpcController as Controller
    with pytest.raises(ScenarioError, match="limits.force_frame"):
        Controller(sim.model, sim.bounds, sc, sim.reference)
