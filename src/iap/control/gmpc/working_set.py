"""Working sets of polytope facets: each QP carries a few facets of every round bound
per stage, the ones nearest the warm start, and every facet is checked at the solution.

Why. HPIPM's time per interior-point iteration follows the number of linear rows per
stage (docs/gmpc.md, "Where the time goes"): 90 rotational rows (42 command-torque
facets, 42 applied-torque facets, 6 lead rows) and 94 translational ones (32 speed
facets, 6 lead rows, 16 force sides, 40 producible-force facets). At a solution only a
few of a polytope's facets are active: a point of a 3-D polytope's boundary lies on at
most 3 facets in general position.

Exactness. Let z* solve the QP that carries the working set S of rows. Every row holds
at z* => z* solves the QP with all rows: their feasible set is a subset of S's, and z*
lies in it. With soft rows (exact L1 penalty, slacks s >= 0) the same holds in (z, s):
an omitted soft row that holds has zero slack and adds nothing to the cost. The check
allows an omitted row ``VIOLATION_TOL`` (HPIPM's own tolerance on the rows it carries
is about 1e-8), so a step whose check passes applies the full QP's solution to that
tolerance, and its guarantees are the full formulation's. A violated row joins its
stage's working set (after the violated rows come the rows active at the solution,
then the others by residual) and the step's QP is solved again from the same warm
start; :class:`WorkingSetRows` does the bookkeeping, the controller the re-solve (at
most ``facet_working_set_rounds`` solves, then the step fails and the fallbacks take
over, as for any failed solve).

The rows are the channel's linear constraints C x + D u <= ug on stages 0..N-1, in
blocks (:class:`RowBlock`): a block either goes to the solver whole or through
``keep`` slots. The reduced layout keeps the blocks' order, so rows that acados softens
(the leading ones) stay leading.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from iap.control.gmpc.acados_solver import H_LOWER
from iap.control.gmpc.backend import ChannelBackend
from iap.model.types import FloatArray

#: A row counts as violated when C x + D u - ug exceeds this (N, N m or m/s: the rows'
#: units); HPIPM's own feasibility tolerance on the rows it carries is about 1e-8.
VIOLATION_TOL = 1e-6
#: A stage's working set changes only when a row outside it is this much nearer active
#: (residual over the row's bound) than the farthest row in it.
SWAP_HYSTERESIS = 0.05


@dataclass(frozen=True)
class RowBlock:
    """``rows`` consecutive rows of the full layout; ``keep`` of them per stage go to
    the solver (``keep >= rows``: the block is sent whole)."""

    name: str
    rows: int
    keep: int

    @property
    def slots(self) -> int:
        return min(self.rows, self.keep)

    @property
    def screened(self) -> bool:
        return self.keep < self.rows


def blocks_of(sizes: Sequence[tuple[str, int, bool]], keep: int) -> list[RowBlock]:
    """Blocks from (name, rows, screened) triples: a screened block keeps ``keep``
    rows per stage (``keep`` = 0: every row, no working set)."""
    return [
        RowBlock(name, n, keep if (screened and keep > 0) else n)
        for name, n, screened in sizes
        if n > 0
    ]


class WorkingSetRows:
    """A channel's full linear rows per stage and the working set sent to its solver.

    ``set_rows`` updates the full rows; ``load(solver, X, U)`` chooses each stage's
    working set at the guess (X, U) and sends what changed; after a solve,
    ``recheck(solver, X, U)`` tests every row at the solution and, when one is violated,
    widens the working sets and returns True (solve again). With no screened block the
    working set is every row, and only changed stages are sent.

    The screened blocks share one slot count k, so they are chosen together: their
    rows' scores are gathered into one padded (N, blocks, longest block) array.
    """

    def __init__(self, blocks: Sequence[RowBlock], horizon: int, nx: int, nu: int):
        self.blocks = list(blocks)
        self.N, self.nx, self.nu = horizon, nx, nu
        self.n_full = sum(b.rows for b in self.blocks)
        self.n_rows = sum(b.slots for b in self.blocks)  # what the solver carries
        screened = [b for b in self.blocks if b.screened]
        self.screened = bool(screened)
        self.k = screened[0].slots if screened else 0
        assert all(b.slots == self.k for b in screened), "one slot count per channel"
        # full-row index of padded entry (block, j); padding points at column n_full,
        # whose score is -inf
        longest = max((b.rows for b in screened), default=0)
        self._pad = np.full((len(screened), longest), self.n_full)
        fixed_pos: list[int] = []
        fixed_rows: list[int] = []
        slot_pos: list[np.ndarray] = []
        full0 = pos0 = 0
        for b in self.blocks:
            if b.screened:
                self._pad[len(slot_pos), : b.rows] = np.arange(full0, full0 + b.rows)
                slot_pos.append(np.arange(pos0, pos0 + b.slots))
            else:
                fixed_pos.extend(range(pos0, pos0 + b.rows))
                fixed_rows.extend(range(full0, full0 + b.rows))
            full0, pos0 = full0 + b.rows, pos0 + b.slots
        self._fixed_pos, self._fixed_rows = np.array(fixed_pos), np.array(fixed_rows)
        self._slot_pos = np.array(slot_pos).reshape(len(screened), self.k)
        self._score = np.full((horizon, self.n_full + 1), -np.inf)  # column n_full: padding
        self._stage_ix = np.arange(horizon)[:, None, None]  # index grids for (N, blocks, k)
        self._block_ix = np.arange(len(screened))[None, :, None]
        N = horizon
        self._C = np.zeros((N, self.n_full, nx))
        self._D = np.zeros((N, self.n_full, nu))
        self._ug = np.zeros((N, self.n_full))
        self._lg = H_LOWER * np.ones(self.n_rows)
        self._sent: np.ndarray | None = None  # (N, n_rows) full-row indices in the solver
        self._sent_pad: np.ndarray | None = None  # (N, blocks, k) the same, padded entries
        self._dirty = {f: np.ones(N, dtype=bool) for f in ("C", "D", "ug")}
        self._shared = {"C": True, "D": True}  # the same C (D) on every stage
        self.resolves = 0  # QPs solved again because a row was missing

    def soft_rows(self, n_soft_full: int) -> int:
        """The solver's number of leading soft rows, for the full layout's ``n_soft_full``."""
        out, seen = 0, 0
        for b in self.blocks:
            if seen >= n_soft_full:
                break
            assert seen + b.rows <= n_soft_full, "a block straddles the soft rows"
            out, seen = out + b.slots, seen + b.rows
        return out

    # ---- the full rows -------------------------------------------------------------
    def set_rows(
        self,
        C: FloatArray | None = None,
        D: FloatArray | None = None,
        ug: FloatArray | None = None,
    ) -> None:
        """Full rows, (n_full, ...) for every stage or (N, n_full, ...) per stage; the
        stages whose rows changed are sent on the next load."""
        for name, new, store in (("C", C, self._C), ("D", D, self._D), ("ug", ug, self._ug)):
            if new is None:
                continue
            if name in self._shared:  # one matrix for every stage (residuals' fast path)
                self._shared[name] = new.ndim == 2
            new = np.broadcast_to(new, store.shape)
            changed = np.any(store != new, axis=tuple(range(1, new.ndim)))
            if np.any(changed):
                store[changed] = new[changed]
                self._dirty[name] |= changed

    def invalidate(self) -> None:
        """Send every stage again on the next load (the solver forgot its data)."""
        self._sent = self._sent_pad = None

    def residuals(self, X: FloatArray, U: FloatArray) -> FloatArray:
        """(N, n_full): C x_k + D u_k - ug_k at the stages of (X, U); > 0 is violated."""
        N = self.N
        r = -self._ug
        for name, M, Y in (("C", self._C, X[:N]), ("D", self._D, U[:N])):
            if self._shared[name]:
                r = r + Y @ M[0].T
            else:  # column by column: cheaper than N small matrix products
                for j in range(Y.shape[1]):
                    r = r + M[:, :, j] * Y[:, j, None]
        return r

    # ---- the working set -----------------------------------------------------------
    def _choose(self, score: FloatArray, hysteresis: bool) -> np.ndarray:
        """Each stage's working set from ``score`` (N, n_full; larger: nearer active):
        every row of an unscreened block, the k best of a screened one. With
        ``hysteresis`` a stage keeps a block's rows unless a row outside them scores
        ``SWAP_HYSTERESIS`` above the worst one in (fewer resends; the check at the
        solution keeps the result exact either way). Returns (N, n_rows) full-row
        indices."""
        N, k = self.N, self.k
        self._score[:, : self.n_full] = score
        padded = self._score[:, self._pad]  # (N, blocks, longest)
        if hysteresis and self._sent_pad is not None:
            top = self._sent_pad.copy()
            inside = np.zeros(padded.shape, dtype=bool)
            inside[self._stage_ix, self._block_ix, top] = True
            worst_in = np.min(padded[self._stage_ix, self._block_ix, top], axis=2)
            best_out = np.max(np.where(inside, -np.inf, padded), axis=2)
            swap = best_out > worst_in + SWAP_HYSTERESIS  # (N, blocks)
        else:
            top = np.empty((N, len(self._pad), k), dtype=int)
            swap = np.ones(top.shape[:2], dtype=bool)
        if np.any(swap):
            best = np.argpartition(-padded[swap], k - 1, axis=1)[:, :k]
            best.sort(axis=1)
            top[swap] = best
        chosen = np.empty((N, self.n_rows), dtype=int)
        chosen[:, self._fixed_pos] = self._fixed_rows
        chosen[:, self._slot_pos] = self._pad[self._block_ix[0], top]
        self._sent_pad = top
        return chosen

    def _send(self, solver: ChannelBackend, chosen: np.ndarray) -> None:
        """Send the stages whose working set or rows changed (every stage the first
        time, with lg); each field's rows are gathered for all of them at once, already
        in the column-major order acados reads."""
        first = self._sent is None
        changed = (
            np.ones(self.N, dtype=bool) if self._sent is None else np.any(chosen != self._sent, 1)
        )
        for field, store in (("C", self._C), ("D", self._D)):
            stages = np.flatnonzero(self._dirty[field] | changed)
            if len(stages):
                rows = np.take_along_axis(store[stages], chosen[stages, :, None], axis=1)
                solver.set_stage_constraints(stages, field, rows)
        stages = np.flatnonzero(self._dirty["ug"] | changed)
        if len(stages):
            ug = np.take_along_axis(self._ug[stages], chosen[stages], axis=1)
            solver.set_stage_constraints(stages, "ug", ug)
        if first:
            lg = np.broadcast_to(self._lg, (self.N, len(self._lg)))
            solver.set_stage_constraints(range(self.N), "lg", lg)
        for d in self._dirty.values():
            d[:] = False
        self._sent = chosen

    def _scaled(self, r: FloatArray) -> FloatArray:
        """Residuals over their rows' bounds: comparable across a block's facets."""
        out: FloatArray = r / np.maximum(np.abs(self._ug), 1e-9)
        return out

    def load(self, solver: ChannelBackend, X: FloatArray, U: FloatArray) -> None:
        """Choose the working sets at the guess (X, U) and send what changed."""
        if self.screened:
            chosen = self._choose(self._scaled(self.residuals(X, U)), hysteresis=True)
        else:
            chosen = np.broadcast_to(np.arange(self.n_full), (self.N, self.n_full))
        self._send(solver, chosen)

    def recheck(self, solver: ChannelBackend, X: FloatArray, U: FloatArray) -> bool:
        """True when a row outside the working set is violated at the solution (X, U):
        the violated rows then join their stages' working sets (sent) and the QP must
        be solved again."""
        if not self.screened:
            return False
        assert self._sent is not None  # loaded before the solve
        r = self.residuals(X, U)
        missing = r > VIOLATION_TOL
        np.put_along_axis(missing, self._sent, False, axis=1)
        if not np.any(missing):
            return False
        # the violated rows first, then the rows active at the solution, then the rest
        active = np.zeros_like(missing)
        np.put_along_axis(active, self._sent, True, axis=1)
        score = self._scaled(r) + 1e3 * (active & (r > -VIOLATION_TOL)) + 1e6 * missing
        self._send(solver, self._choose(score, hysteresis=False))
        self.resolves += 1
        return True
