"""`iap bench mpc`'s reference closed loop (IPOPT to convergence, most of the
benchmark's time) is computed once per code and scenario, then loaded."""

from __future__ import annotations

import numpy as np

from iap.bench import mpc
from iap.scenario.loader import with_overrides


def test_reference_loop_is_computed_once_then_loaded_unchanged(tmp_path, monkeypatch):
    monkeypatch.setattr(mpc, "reference_path", lambda sc: tmp_path / "reference.npz")
    sc = mpc.bench_scenario(20, 0.1)
    said: list[str] = []
    traj, cost = mpc.reference_loop(sc, said.append)
    again, cost_again = mpc.reference_loop(sc, said.append)
    assert said[0].endswith("...") and said[1].endswith(str(tmp_path / "reference.npz"))
    assert cost_again == cost and np.isfinite(cost)
    assert again.keys() == traj.keys() and len(traj["t_s"]) == 6
    assert all(np.array_equal(again[k], traj[k], equal_nan=True) for k in traj)


def test_reference_path_follows_the_code_and_the_scenario(monkeypatch):
    sc = mpc.bench_scenario(20, 0.1)
    path = mpc.reference_path(sc)
    assert mpc.reference_path(mpc.bench_scenario(20, 0.1)) == path  # same code and scenario
    assert mpc.reference_path(with_overrides(sc, duration_s=0.2)) != path
    assert mpc.reference_path(mpc.bench_scenario(40, 0.1)) != path
    monkeypatch.setattr(mpc, "code_fingerprint", lambda: "edited")
    assert mpc.reference_path(sc) != path
