"""Facet working sets (iap.control.gmpc.working_set, issue 11): the QP carries a few
facets per round bound, every facet is checked at the solution, and the applied
solution is the full QP's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from iap.control.gmpc.backend import StageLoops
from iap.control.gmpc.working_set import VIOLATION_TOL, RowBlock, WorkingSetRows, blocks_of
from iap.scenario.loader import load_scenario
from iap.sim.loop import Simulation


class _Recorder(StageLoops):
    """What a channel solver was sent: (stage, field) -> the last value."""

    def __init__(self) -> None:
        self.sent: dict[tuple[int, str], np.ndarray] = {}
        self.calls = 0

    def set_matrix(self, stage, field, value):
        self.sent[(stage, field)] = np.array(value)
        self.calls += 1

    def set_constraint(self, stage, field, value):
        self.set_matrix(stage, field, value)


def _disc_rows(n_sides: int, N: int, keep: int) -> tuple[WorkingSetRows, np.ndarray]:
    """A disc polygon on the state (x in R^2, |x| <= 1) and two fixed rows on u."""
    ang = 2 * math.pi * np.arange(n_sides) / n_sides
    normals = np.column_stack([np.cos(ang), np.sin(ang)])
    rows = WorkingSetRows(
        blocks_of([("disc", n_sides, True), ("u", 2, False)], keep), N, nx=2, nu=1
    )
    C = np.vstack([normals, np.zeros((2, 2))])
    D = np.vstack([np.zeros((n_sides, 1)), [[1.0], [-1.0]]])
    rows.set_rows(C, D, np.ones(n_sides + 2))
    return rows, ang


def test_blocks_of_screens_only_the_polytopes():
    blocks = blocks_of([("speed", 32, True), ("lead", 6, False), ("none", 0, True)], 6)
    assert blocks == [RowBlock("speed", 32, 6), RowBlock("lead", 6, 6)]
    assert [b.slots for b in blocks_of([("speed", 32, True)], 0)] == [32]  # 0: every row


def test_load_sends_the_facets_nearest_the_guess_and_the_fixed_rows():
    rows, ang = _disc_rows(12, N=3, keep=3)
    assert (rows.n_rows, rows.n_full) == (5, 14)
    solver = _Recorder()
    X = np.array([[0.9 * math.cos(a), 0.9 * math.sin(a)] for a in (0.0, 1.6, 3.2, 0.0)])
    rows.load(solver, X, np.zeros((3, 1)))
    for k in range(3):
        C = solver.sent[(k, "C")]
        chosen = np.arctan2(C[:3, 1], C[:3, 0]) % (2 * math.pi)
        nearest = sorted(ang[np.argsort(-np.cos(ang - math.atan2(X[k, 1], X[k, 0])))[:3]])
        assert np.allclose(sorted(chosen), nearest)
        assert np.allclose(solver.sent[(k, "D")][3:], [[1.0], [-1.0]])  # the fixed rows
        assert np.allclose(solver.sent[(k, "lg")], -1e3)
    assert not rows.recheck(solver, X, np.zeros((3, 1)))  # inside the disc: nothing missing


def test_a_violated_facet_outside_the_set_joins_it_and_asks_for_a_resolve():
    rows, ang = _disc_rows(12, N=2, keep=3)
    solver = _Recorder()
    X = np.array([[0.9, 0.0], [0.9, 0.0], [0.9, 0.0]])
    rows.load(solver, X, np.zeros((2, 1)))
    solver.sent.clear()
    # stage 1's solution leaves the disc through the facet at 180 deg (not in its set)
    X_sol = np.array([[0.9, 0.0], [-1.2, 0.0], [0.0, 0.0]])
    assert rows.recheck(solver, X_sol, np.zeros((2, 1)))
    assert rows.resolves == 1
    assert set(solver.sent) == {(1, "C"), (1, "D"), (1, "ug")}  # only the stage that changed
    C1 = solver.sent[(1, "C")]
    assert np.any(np.all(np.isclose(C1, [-1.0, 0.0]), axis=1))
    # with the facet in, the same solution leaves nothing missing
    assert not rows.recheck(solver, X_sol, np.zeros((2, 1)))


def test_hysteresis_keeps_the_set_while_the_guess_moves_a_little():
    rows, _ = _disc_rows(32, N=1, keep=4)
    solver = _Recorder()
    rows.load(solver, np.array([[0.5, 0.0], [0, 0]]), np.zeros((1, 1)))
    calls = solver.calls
    rows.load(solver, np.array([[0.5, 0.01], [0, 0]]), np.zeros((1, 1)))
    assert solver.calls == calls  # nothing re-sent
    rows.load(solver, np.array([[0.0, 0.9], [0, 0]]), np.zeros((1, 1)))
    assert solver.calls > calls  # turned by 90 deg: new facets


def _fly(keep: int, rounds: int = 4, duration_s: float = 4.0):
    sc = load_scenario("paper-flight")
    g = sc.controller.gmpc.model_copy(
        update={"facet_working_set": keep, "facet_working_set_rounds": rounds}
    )
    sc = sc.model_copy(
        update={
            "controller": sc.controller.model_copy(update={"gmpc": g}),
            "duration_s": duration_s,
        }
    )
    sim = Simulation(sc)
    result = sim.run()
    return result.trajectory, sim.controller.stats()


@pytest.fixture(scope="module")
def full_rows_flight():
    return _fly(0)


def test_working_sets_fly_the_full_qps_solution(full_rows_flight, monkeypatch):
    """paper-flight's first 4 s (the constraints are active while it accelerates):
    every solution the controller accepts satisfies every hard row of every stage, not
    only the 6 facets per bound its QP carried (without the check at the solution, a
    facet is left by 0.023 N m); the check had to add facets to get there; and the
    commands equal those with all facets to the QPs' tolerance."""
    accepted: list[float] = []  # the largest hard-row residual of each accepted solution
    recheck = WorkingSetRows.recheck

    def recording(self, solver, X, U):
        again = recheck(self, solver, X, U)
        if not again:  # the translational speed and lead rows are soft (exact penalty)
            soft = {"speed", "lead"} if self.blocks[0].name == "speed" else set()
            hard = np.concatenate([np.full(b.rows, b.name not in soft) for b in self.blocks])
            accepted.append(float(np.max(self.residuals(X, U)[:, hard])))
        return again

    monkeypatch.setattr(WorkingSetRows, "recheck", recording)
    traj_full, stats_full = full_rows_flight
    traj, stats = _fly(6)
    assert len(accepted) >= 2 * 200  # both channels, every step
    assert max(accepted) <= VIOLATION_TOL
    assert stats["working_set"]["rows_rot"] == [18, 90]
    assert stats["working_set"]["rows_trans"] == [24, 94]
    assert stats_full["working_set"] == {
        "rows_rot": [90, 90],
        "rows_trans": [94, 94],
        "resolves": 0,
    }
    assert stats["working_set"]["resolves"] > 0  # the check at the solution was needed
    assert stats["fallback_shifted_steps"] == stats["fallback_terminal_law_steps"] == 0
    for col in ("u_cmd_fx_n", "u_cmd_fy_n", "u_cmd_fz_n", "u_cmd_tx_nm", "u_cmd_ty_nm"):
        assert np.max(np.abs(traj[col] - traj_full[col])) < 1e-4, col
    assert np.max(np.abs(traj["p_x_m"] - traj_full["p_x_m"])) < 1e-6


def test_a_step_whose_sets_stay_short_falls_back():
    """With one solve allowed, a step whose check finds a missing facet is not
    applied: it counts as a failed solve and the fallback flies it."""
    _, stats = _fly(6, rounds=1, duration_s=2.0)
    assert stats["failures"]["status"] > 0
    assert stats["fallback_shifted_steps"] + stats["fallback_terminal_law_steps"] > 0


def test_residuals_follow_every_row_update_bit_for_bit():
    """The kernels read transposed copies of C and D; after full and block updates
    (per stage, some stages unchanged) the residuals are C x + D u - ug summed as the
    docstring says, column by column from -ug, to the last bit."""
    rng = np.random.default_rng(3)
    N, nx, nu = 5, 4, 3
    blocks = blocks_of([("facets", 6, True), ("lead", 2, False)], 3)
    rows = WorkingSetRows(blocks, N, nx=nx, nu=nu)
    rows.set_rows(rng.standard_normal((8, nx)), rng.standard_normal((8, nu)), np.ones(8))
    C = rng.standard_normal((N, 8, nx))
    C[2] = rows._C[2]  # stage 2 unchanged
    rows.set_rows(C=C, ug=rng.uniform(0.5, 2.0, (N, 8)))
    block = rng.standard_normal((N, 6, nu))
    block[0] = rows._D[0, 0:6]  # stage 0's block unchanged
    rows.set_row_block("D", slice(0, 6), block)
    X, U = rng.standard_normal((N + 1, nx)), rng.standard_normal((N, nu))
    want = np.empty((N, 8))
    for k in range(N):
        for i in range(8):
            acc = -rows._ug[k, i]
            for j in range(nx):
                acc += rows._C[k, i, j] * X[k, j]
            for j in range(nu):
                acc += rows._D[k, i, j] * U[k, j]
            want[k, i] = acc
    assert np.array_equal(rows.residuals(X, U), want)
    assert np.array_equal(rows._D[:, 0:6], block)
    with pytest.raises(ValueError, match="set_row_block"):
        rows.set_row_block("D", slice(0, 5), block)  # 6 rows for a block of 5
