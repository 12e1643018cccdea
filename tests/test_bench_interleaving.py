"""`iap bench mpc` times its solvers taking turns, block by block of the states, so that
their ratios compare the same machine (its speed drifts within minutes)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from iap.bench.mpc import interleaved_times


class _Recorder:
    def __init__(self, name: str, calls: list[tuple[str, int]]):
        self.name, self.calls = name, calls

    def compute(self, state, reference):
        assert reference == f"reference of {self.name}"  # each its own simulation's
        self.calls.append((self.name, state))


def test_every_solver_sees_every_state_in_order_and_the_turns_rotate():
    calls: list[tuple[str, int]] = []
    walkers = {
        n: (_Recorder(n, calls), SimpleNamespace(reference=f"reference of {n}"))
        for n in ("a", "b", "c")
    }
    times = interleaved_times(walkers, list(range(7)), block=3)  # type: ignore[arg-type]
    for n in "abc":
        assert [s for m, s in calls if m == n] == list(range(7))
        assert len(times[n]) == 7 and np.all(times[n] >= 0)
    # blocks of 3 states; who goes first rotates: a b c, then b c a, then c a b
    turns = [calls[i][0] for i in range(0, len(calls)) if i == 0 or calls[i][0] != calls[i - 1][0]]
    assert turns == ["a", "b", "c", "b", "c", "a", "c", "a", "b"]
    assert calls[9:12] == [("b", 3), ("b", 4), ("b", 5)]
    assert calls[-1] == ("b", 6)  # the last, short block
