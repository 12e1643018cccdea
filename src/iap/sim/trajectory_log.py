"""The trajectory log: one row per outer-controller step, streamed to CSV.

Column names are a contract (README, "Outputs"); each column is declared once, with
its unit, description and value, in :mod:`iap.sim.columns`. Rows are written as they come and
flushed every ``flush_every`` rows and on close, so a run that stops early keeps
everything logged until then.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from iap.model.types import FloatArray
from iap.sim.columns import (  # noqa: F401  (CONTROLLER_COLUMNS, WRENCH_SUFFIXES: public here)
    CONTROLLER_COLUMNS,
    WRENCH_SUFFIXES,
    column_docs,
    column_names,
)

#: column pattern -> description with unit, from the declarations (iap.sim.columns)
COLUMN_DOCS = column_docs()


def trajectory_columns(n_sub_uavs: int) -> list[str]:
    """The CSV's columns in order (declared in :data:`iap.sim.columns.LAYOUT`)."""
    return column_names(n_sub_uavs)


class TrajectoryLog:
    """Collects rows in memory (for the summary and plots) and streams them to CSV."""

    def __init__(self, n_sub_uavs: int, csv_path: Path | None = None, flush_every: int = 50):
        self.columns = trajectory_columns(n_sub_uavs)
        self.rows: list[FloatArray] = []
        self._flush_every = flush_every
        self._file = open(csv_path, "w", newline="") if csv_path else None  # noqa: SIM115
        self._writer = csv.writer(self._file) if self._file else None
        if self._writer:
            self._writer.writerow(self.columns)

    def append(self, row: FloatArray) -> None:
        if row.shape != (len(self.columns),):
            raise ValueError(f"row has {row.shape} values, expected {len(self.columns)}")
        self.rows.append(row)
        if self._writer:
            self._writer.writerow([f"{v:.10g}" for v in row])
            if len(self.rows) % self._flush_every == 0 and self._file is not None:
                self._file.flush()

    def close(self) -> None:
        if self._file and not self._file.closed:
            self._file.flush()
            self._file.close()

    def as_dict(self) -> dict[str, FloatArray]:
        data = np.array(self.rows) if self.rows else np.empty((0, len(self.columns)))
        return {c: data[:, j] for j, c in enumerate(self.columns)}
