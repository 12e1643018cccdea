"""The translational terminal row sqrt(V_t / eps_t) <= 1 in gmpc's real-time iteration
(docs/gmpc.md, "Sixth pass"): its curvature in the QP, the plan it gives on the
approach, and what "terminal constraints held exactly" claims.

Every solver here is the real one (acados code-generated, IPOPT through CasADi).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from iap.control.gmpc import controller as controller_module
from iap.control.gmpc.controller import GmpcController
from iap.control.gmpc.problem import TERMINAL_ROW_FLOOR, terminal_curvature_rows
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.loop import Simulation


def test_the_curvature_rows_are_the_rows_hessian_with_no_gradient():
    """r(z) = terminal_curvature_rows: r(z_bar) = 0, and its Gauss-Newton Hessian
    J^T J at z_bar is lam * the Hessian of g(z) = sqrt(|z|^2 + floor), for points
    far from the set, near it and at its centre."""
    z, z_bar, lam = ca.SX.sym("z", 6), ca.SX.sym("z_bar", 6), ca.SX.sym("lam")
    r = terminal_curvature_rows(z, lam, z_bar)
    g = ca.sqrt(ca.dot(z, z) + TERMINAL_ROW_FLOOR)
    f = ca.Function("f", [z, z_bar, lam], [r, ca.jacobian(r, z), ca.hessian(g, z)[0]])
    rng = np.random.default_rng(3)
    for scale in (40.0, 1.0, 1e-3, 0.0):
        zb = scale * rng.normal(size=6)
        value, J, H = (np.asarray(a) for a in f(zb, zb, 480.0))
        assert np.max(np.abs(value)) == 0.0
        assert np.allclose(J.T @ J, 480.0 * H, rtol=1e-9, atol=1e-9 * np.max(np.abs(H)))


def _approach(duration_s: float, monkeypatch) -> tuple[list[tuple], dict]:
    """paper-flight to ``duration_s``; per step: (t, the QP's translational terminal
    slack, whether the step counted as holding the terminal constraints, V_t / eps_t at
    the plan's last state from the weights and that stage's reference)."""
    rows: list[tuple] = []
    refs: dict = {}
    load, held = GmpcController._load_step, GmpcController._terminal_held

    def loading(self, guess, x_rot, x_trans, step_refs, p_m):
        refs["last"] = step_refs[-1]
        return load(self, guess, x_rot, x_trans, step_refs, p_m)

    def holding(self, fallback, t):
        exact, slack = held(self, fallback, t)
        if self._prev is not None and fallback == controller_module.FALLBACK_NONE:
            p, v = self._prev[3][-1, 0:3], self._prev[3][-1, 3:6]
            ref, w = refs["last"], self.cfg.weights
            p_e = p - ref.p_m
            v_e = v - ref.v_mps + self.gains.k3_per_s * p_e
            V = 0.5 * w.h21 * p_e @ p_e + 0.5 * w.h22 * v_e @ v_e
            s_t = float(self.trans.terminal_slack()[self.trans_ocp.ng_e])
            rows.append((t, s_t, exact, V / self.eps_t))
        return exact, slack

    monkeypatch.setattr(GmpcController, "_load_step", loading)
    monkeypatch.setattr(GmpcController, "_terminal_held", holding)
    sc = with_overrides(load_scenario("paper-flight"), duration_s=duration_s)
    return rows, Simulation(sc).run().controller_stats


@pytest.fixture(scope="module")
def approach():
    with pytest.MonkeyPatch.context() as mp:
        return _approach(7.0, mp)


def test_the_plan_no_longer_alternates_on_the_approach(approach):
    """Linearised at the guess, the row left the QP free to slide the terminal state
    along its tangent plane; on the approach (5.0-6.2 s) the plan then alternated
    between two solutions from step to step (terminal slack 0.28, 0.20, 0, 0.67, 0,
    1.34, ...), and 27 steps solved their QP again for rows the alternation left out
    of the working sets. With the row's curvature the slack falls step by step and
    nothing is solved again after the first step."""
    rows, stats = approach
    slack = np.array([s for t, s, _, _ in rows if 5.0 <= t <= 6.2])
    assert len(slack) > 50
    assert np.all(np.diff(slack) <= 1e-6)  # never up: no alternation
    assert slack[0] > 3.0 and slack[-1] == pytest.approx(0.0, abs=1e-6)
    assert stats["working_set"]["resolves"] <= 1


def test_held_exactly_means_the_plan_ends_inside_the_set(approach):
    """A step counts as holding the terminal constraints only when the plan's last
    state is inside Omega_t (V_t / eps_t <= 1, computed here from the weights). The
    QP's slack alone does not say it: the linearised row's half-space contains the
    set, and with zero slack the plan once ended at V_t / eps_t = 49."""
    rows, stats = approach
    inside = [v for _, _, exact, v in rows if exact]
    assert len(inside) > 30
    assert max(inside) <= 1.0 + 1e-5
    assert stats["terminal_exact_steps"] == len(inside)


@pytest.mark.parametrize("backend", ["acados", "ipopt"])
def test_each_backend_reports_the_terminal_rows_multiplier(backend):
    """Far from the target the terminal row binds with its slack s > 0; its penalty is
    zu s + Zu s^2 / 2 with zu = Zu = the terminal slack weight, so the row's multiplier
    is that weight times (1 + s). Both backends report it (acados from its stage-N
    multipliers, IPOPT from the NLP's)."""
    sc = with_overrides(load_scenario("paper-flight"), duration_s=0.02)
    sim = Simulation(sc)
    if backend == "ipopt":
        sim.controller = GmpcController(sim.model, sim.bounds, sc, sim.reference, backend="ipopt")
    sim.run()
    ctl = sim.controller
    s = float(ctl.trans.terminal_slack()[ctl.trans_ocp.ng_e])
    lam = float(ctl.trans.terminal_multipliers()[0])
    assert s > 1.0
    assert lam == pytest.approx(ctl.cfg.terminal_slack_weight * (1.0 + s), rel=1e-5)
