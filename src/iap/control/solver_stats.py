"""Solve-time statistics of optimising outer controllers (summary.json ``solver``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


def solve_time_stats(
    solver: str,
    times_s: Sequence[float],
    failures: int | Mapping[str, int],
    horizon: int,
    step_s: float,
    setup_s: float,
) -> dict[str, Any]:
    """Counts and solve times in ms; the first solve (cold, to convergence) apart.

    ``failures``: a count, or counts by reason (gmpc), reported as given."""
    ts = np.array(times_s[1:] or times_s) * 1e3
    return {
        "solver": solver,
        "horizon_steps": horizon,
        "step_s": step_s,
        "solves": len(times_s),
        "first_solve_ms": times_s[0] * 1e3 if times_s else None,
        "solve_time_ms_median": float(np.median(ts)) if ts.size else None,
        "solve_time_ms_p99": float(np.percentile(ts, 99)) if ts.size else None,
        "solve_time_ms_max": float(ts.max()) if ts.size else None,
        "failures": failures,
        "setup_time_s": setup_s,
    }
