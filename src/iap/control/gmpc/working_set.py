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

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from iap.control.gmpc.acados_solver import H_LOWER
from iap.control.gmpc.backend import ChannelBackend
from iap.model.types import BoolArray, FloatArray, IntArray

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
        self._fixed_pos = np.array(fixed_pos, dtype=np.int64)
        self._fixed_rows = np.array(fixed_rows, dtype=np.int64)
        self._slot_pos = np.array(slot_pos, dtype=np.int64).reshape(len(screened), self.k)
        self._score = np.full((horizon, self.n_full + 1), -np.inf)  # column n_full: padding
        N = horizon
        self._C = np.zeros((N, self.n_full, nx))
        self._D = np.zeros((N, self.n_full, nu))
        # the same rows transposed, (N, cols, n_full): the residual kernels read them
        # with the rows contiguous (vector loads; about 1.9x faster, the same sums)
        self._Ct = np.zeros((N, nx, self.n_full))
        self._Dt = np.zeros((N, nu, self.n_full))
        self._ug = np.zeros((N, self.n_full))
        self._lg = H_LOWER * np.ones(self.n_rows)
        self._sent: np.ndarray | None = None  # (N, n_rows) full-row indices in the solver
        self._sent_pad: np.ndarray | None = None  # (N, blocks, k) the same, padded entries
        self._dirty = {f: np.ones(N, dtype=bool) for f in ("C", "D", "ug")}
        self.resolves = 0  # QPs solved again because a row was missing
        compile_kernels()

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
            if new.shape != store.shape:
                new = np.broadcast_to(new, store.shape)
            changed = (store != new).reshape(len(store), -1).any(axis=1)
            if np.any(changed):
                store[changed] = new[changed]
                self._dirty[name] |= changed
                if name != "ug":
                    self._transposed(name)[changed] = store[changed].transpose(0, 2, 1)

    def set_row_block(self, field: str, rows: slice, values: FloatArray) -> None:
        """The full rows ``rows`` of "C" or "D", per stage (N, len(rows), cols); as
        :meth:`set_rows` for the rest of the rows unchanged."""
        store = self._C if field == "C" else self._D
        start, stop, step = rows.indices(store.shape[1])
        values = np.ascontiguousarray(values, dtype=float)
        if step != 1 or values.shape != (self.N, stop - start, store.shape[2]):
            raise ValueError(f"set_row_block: {values.shape} for the rows {rows} of {field}")
        _block_update_into(store, self._transposed(field), self._dirty[field], values, start)

    def _transposed(self, field: str) -> FloatArray:
        """The transposed store of "C" or "D" (N, cols, n_full)."""
        return self._Ct if field == "C" else self._Dt

    def invalidate(self) -> None:
        """Send every stage again on the next load (the solver forgot its data)."""
        self._sent = self._sent_pad = None

    def residuals(self, X: FloatArray, U: FloatArray) -> FloatArray:
        """(N, n_full): C x_k + D u_k - ug_k at the stages of (X, U); > 0 is violated."""
        r = np.empty((self.N, self.n_full))
        X, U = np.ascontiguousarray(X, dtype=float), np.ascontiguousarray(U, dtype=float)
        _residuals_into(r, self._ug, self._Ct, X, self._Dt, U)
        return r

    # ---- the working set -----------------------------------------------------------
    def _choose(self, score: FloatArray, hysteresis: bool) -> np.ndarray:
        """Each stage's working set from ``score`` (N, n_full; larger: nearer active):
        every row of an unscreened block, the k best of a screened one. With
        ``hysteresis`` a stage keeps a block's rows unless a row outside them scores
        ``SWAP_HYSTERESIS`` above the worst one in (fewer resends; the check at the
        solution keeps the result exact either way). Returns (N, n_rows) full-row
        indices."""
        self._score[:, : self.n_full] = score
        # (N, blocks, longest); C order, the layout the kernels are compiled for
        return self._choose_padded(np.ascontiguousarray(self._score[:, self._pad]), hysteresis)

    def _choose_padded(self, padded: FloatArray, hysteresis: bool) -> np.ndarray:
        """:meth:`_choose` from the screened blocks' scores, padded (N, blocks, longest;
        -inf where padding)."""
        N, k = self.N, self.k
        if hysteresis and self._sent_pad is not None:
            top = self._sent_pad.copy()
            swap = np.empty(top.shape[:2], dtype=bool)
            _swaps_into(swap, padded, top, SWAP_HYSTERESIS)
        else:
            top = np.empty((N, len(self._pad), k), dtype=int)
            swap = np.ones(top.shape[:2], dtype=bool)
        if np.any(swap):
            best = np.argpartition(-padded[swap], k - 1, axis=1)[:, :k]
            best.sort(axis=1)
            top[swap] = best
        chosen = np.empty((N, self.n_rows), dtype=np.int64)
        _chosen_into(chosen, self._fixed_pos, self._fixed_rows, self._slot_pos, self._pad, top)
        self._sent_pad = top
        return chosen

    def _send(self, solver: ChannelBackend, chosen: np.ndarray) -> None:
        """Send the stages whose working set or rows changed (every stage the first
        time, with lg); each field's rows are gathered for all of them at once and sent
        in one call (:meth:`ChannelBackend.set_stage_constraints`)."""
        first = self._sent is None
        changed = (
            np.ones(self.N, dtype=bool) if self._sent is None else np.any(chosen != self._sent, 1)
        )
        for field, store in (("C", self._C), ("D", self._D)):
            stages = np.flatnonzero(self._dirty[field] | changed)
            if len(stages):
                rows = np.empty((len(stages), self.n_rows, store.shape[2]))
                _gather_into(rows, store, stages, chosen)
                solver.set_stage_constraints(stages, field, rows)
        stages = np.flatnonzero(self._dirty["ug"] | changed)
        if len(stages):
            ug = np.empty((len(stages), self.n_rows, 1))
            _gather_into(ug, self._ug[:, :, None], stages, chosen)
            solver.set_stage_constraints(stages, "ug", ug[:, :, 0])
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
        if self.screened:  # the screened rows' scaled residuals, in one compiled call
            padded = np.empty((self.N, *self._pad.shape))
            X, U = np.ascontiguousarray(X, dtype=float), np.ascontiguousarray(U, dtype=float)
            _padded_scores_into(padded, self._pad, self._ug, self._Ct, X, self._Dt, U)
            chosen = self._choose_padded(padded, hysteresis=True)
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
        missing = np.empty(r.shape, dtype=bool)
        if not _missing_into(missing, r, self._sent, VIOLATION_TOL):
            return False
        # the violated rows first, then the rows active at the solution, then the rest
        active = np.zeros_like(missing)
        np.put_along_axis(active, self._sent, True, axis=1)
        score = self._scaled(r) + 1e3 * (active & (r > -VIOLATION_TOL)) + 1e6 * missing
        self._send(solver, self._choose(score, hysteresis=False))
        self.resolves += 1
        return True


# ---- compiled kernels (numba): the per-step bookkeeping, stage by stage ---------------
@functools.cache
def compile_kernels() -> None:
    """Compile (or load from numba's cache) every kernel below for the array types the
    bookkeeping passes them, once per process, when the first working set is built: a
    kernel compiled on its first call would stall that step by 0.1–0.3 s (seen as one
    270 ms step in a benchmark). Shapes do not matter to numba, types and layouts do."""

    def ints(*shape: int) -> IntArray:
        return np.zeros(shape, dtype=np.int64)

    r = np.zeros((1, 2))
    stage = np.zeros((1, 2, 1))
    transposed = np.zeros((1, 1, 2))
    _residuals_into(r, r, transposed, np.zeros((2, 1)), transposed, np.zeros((1, 1)))
    _padded_scores_into(
        np.zeros((1, 1, 1)), ints(1, 1), r, transposed, np.zeros((2, 1)), transposed, r
    )
    _block_update_into(stage, transposed, np.zeros(1, dtype=bool), stage, 0)
    _swaps_into(np.zeros((1, 1), dtype=bool), np.zeros((1, 1, 2)), ints(1, 1, 1), 0.0)
    _chosen_into(ints(1, 2), ints(1), ints(1), ints(1, 1), ints(1, 1), ints(1, 1, 1))
    _missing_into(np.zeros((1, 2), dtype=bool), r, ints(1, 1), 0.0)
    every_row = np.broadcast_to(np.arange(1), (1, 1))  # an unscreened channel's choice
    for chosen in (ints(1, 1), every_row):
        _gather_into(np.zeros((1, 1, 1)), stage, ints(1), chosen)


@njit(cache=True)
def _residuals_into(
    r: FloatArray, ug: FloatArray, Ct: FloatArray, X: FloatArray, Dt: FloatArray, U: FloatArray
) -> None:
    """r (N, n_full) = C_k x_k + D_k u_k - ug_k, stage by stage, from the transposed
    rows Ct (N, nx, n_full) and Dt (N, nu, n_full) (:func:`_stage_residuals`)."""
    for k in range(r.shape[0]):
        _stage_residuals(r[k], ug[k], Ct[k], X[k], Dt[k], U[k])


@njit(cache=True)
def _stage_residuals(
    out: FloatArray, ug: FloatArray, Ct: FloatArray, x: FloatArray, Dt: FloatArray, u: FloatArray
) -> None:
    """out (n_full,) = C x + D u - ug of one stage, from Ct = C^T and Dt = D^T: the one
    formula of the residuals and of the scores. Each row is summed column by column (C,
    then D) from -ug; the loop runs over the rows innermost, so the rows' sums are
    independent chains the CPU overlaps (one row at a time waits on each addition's
    latency: about 3x slower at 90 rows of 18 columns), and it reads Ct's and Dt's rows
    contiguously, in vector loads. The arithmetic of every row is the same either way."""
    n = out.shape[0]
    for i in range(n):
        out[i] = -ug[i]
    for j in range(x.shape[0]):
        xj = x[j]
        cj = Ct[j]
        for i in range(n):
            out[i] += cj[i] * xj
    for j in range(u.shape[0]):
        uj = u[j]
        dj = Dt[j]
        for i in range(n):
            out[i] += dj[i] * uj


@njit(cache=True)
def _block_update_into(
    store: FloatArray, mirror: FloatArray, dirty: BoolArray, values: FloatArray, start: int
) -> None:
    """store[k, start:start+m] = values[k] and mirror[k, :, start:start+m] = values[k]^T
    at each stage k where they differ, marked in ``dirty`` (store (N, n_full, cols),
    mirror (N, cols, n_full), values (N, m, cols))."""
    n_stages, m, cols = values.shape
    for k in range(n_stages):
        same = True
        for i in range(m):
            for j in range(cols):
                if store[k, start + i, j] != values[k, i, j]:
                    same = False
        if same:
            continue
        dirty[k] = True
        for i in range(m):
            for j in range(cols):
                store[k, start + i, j] = values[k, i, j]
                mirror[k, j, start + i] = values[k, i, j]


@njit(cache=True)
def _padded_scores_into(
    padded: FloatArray,
    pad: IntArray,
    ug: FloatArray,
    Ct: FloatArray,
    X: FloatArray,
    Dt: FloatArray,
    U: FloatArray,
) -> None:
    """padded (N, blocks, longest) = the scaled residual (:func:`_stage_residuals`, from
    the transposed rows) /
    max(|ug_k|, 1e-9) of full row pad[b, m] (the arithmetic of ``WorkingSetRows._scaled``),
    -inf where pad is padding (index n_full)."""
    n_full = ug.shape[1]
    r = np.empty(n_full)
    for k in range(padded.shape[0]):
        _stage_residuals(r, ug[k], Ct[k], X[k], Dt[k], U[k])
        for b in range(padded.shape[1]):
            for m in range(padded.shape[2]):
                i = pad[b, m]
                if i == n_full:
                    padded[k, b, m] = -np.inf
                else:
                    padded[k, b, m] = r[i] / max(abs(ug[k, i]), 1e-9)


@njit(cache=True)
def _chosen_into(
    chosen: IntArray,
    fixed_pos: IntArray,
    fixed_rows: IntArray,
    slot_pos: IntArray,
    pad: IntArray,
    top: IntArray,
) -> None:
    """chosen (N, n_rows): the unscreened rows at their positions, then screened block
    b's chosen rows pad[b, top[k, b, j]] at slot_pos[b, j], stage by stage."""
    for k in range(chosen.shape[0]):
        for i in range(fixed_pos.shape[0]):
            chosen[k, fixed_pos[i]] = fixed_rows[i]
        for b in range(slot_pos.shape[0]):
            for j in range(slot_pos.shape[1]):
                chosen[k, slot_pos[b, j]] = pad[b, top[k, b, j]]


@njit(cache=True)
def _swaps_into(swap: BoolArray, padded: FloatArray, top: IntArray, hysteresis: float) -> None:
    """swap (N, blocks) = a row outside a block's working set ``top`` (N, blocks, k;
    padded indices) scores more than ``hysteresis`` above the worst row inside it
    (``padded``: (N, blocks, longest) scores, -inf where padding)."""
    n_stages, n_blocks, longest = padded.shape
    k = top.shape[2]
    inside = np.zeros(longest, dtype=np.bool_)  # the block's rows in its working set
    for s in range(n_stages):
        for b in range(n_blocks):
            worst_in = np.inf
            for j in range(k):
                worst_in = min(worst_in, padded[s, b, top[s, b, j]])
                inside[top[s, b, j]] = True
            best_out = -np.inf
            for m in range(longest):
                if not inside[m]:
                    best_out = max(best_out, padded[s, b, m])
            for j in range(k):
                inside[top[s, b, j]] = False
            swap[s, b] = best_out > worst_in + hysteresis


@njit(cache=True)
def _missing_into(missing: BoolArray, r: FloatArray, sent: IntArray, tol: float) -> bool:
    """missing (N, n_full) = r > tol on the rows not in ``sent`` (N, n_rows, full-row
    indices). Returns whether any is."""
    any_missing = False
    for s in range(r.shape[0]):
        for i in range(r.shape[1]):
            missing[s, i] = r[s, i] > tol
        for j in range(sent.shape[1]):
            missing[s, sent[s, j]] = False
        for i in range(r.shape[1]):
            any_missing = any_missing or missing[s, i]
    return any_missing


@njit(cache=True)
def _gather_into(out: FloatArray, store: FloatArray, stages: IntArray, chosen: IntArray) -> None:
    """out[j] = the rows chosen[stages[j]] of store[stages[j]] (store: (N, n_full, cols))."""
    for j in range(stages.shape[0]):
        s = stages[j]
        for i in range(chosen.shape[1]):
            out[j, i] = store[s, chosen[s, i]]
