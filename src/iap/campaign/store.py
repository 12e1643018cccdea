"""The campaign's results table: Parquet part files, one row per run, written as runs land.

``DIR/results/part-*.parquet``: each flush writes one new part file (to a hidden
temporary name, then renamed, so a part is either whole or absent: a campaign killed
mid-write loses at most the rows not yet flushed, never a file). Reading concatenates
the parts, unifying their schemas (a column that is all null in one part and numbers
in another, or missing in older parts, e.g. solver statistics). Resuming skips every
index already in a part.
"""

from __future__ import annotations

import json
import os
import time
import uuid
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from iap.errors import CampaignError

RESULTS_DIR = "results"
DAMAGED_DIR = "damaged"  # inside results/: parts moved aside (never read again)


def _column(values: list) -> pa.Array:
    """A column from Python values; mixed types that Arrow cannot unify become JSON text."""
    try:
        return pa.array(values)
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return pa.array([None if v is None else json.dumps(v) for v in values], pa.string())


class ResultStore:
    def __init__(self, campaign_dir: Path):
        self.dir = Path(campaign_dir) / RESULTS_DIR
        self.dir.mkdir(parents=True, exist_ok=True)
        for stale in self.dir.glob(".*.tmp"):  # left by a kill during a write
            stale.unlink()

    def parts(self) -> list[Path]:
        return sorted(p for p in self.dir.glob("part-*.parquet"))

    def append(self, rows: list[dict]) -> Path | None:
        """Write ``rows`` as one new part file (atomically); None if there are none."""
        if not rows:
            return None
        names = list(dict.fromkeys(k for r in rows for k in r))
        table = pa.table({n: _column([r.get(n) for r in rows]) for n in names})
        stem = f"part-{time.time_ns():020d}-{uuid.uuid4().hex[:8]}"
        tmp = self.dir / f".{stem}.tmp"
        pq.write_table(table, tmp)
        final = self.dir / f"{stem}.parquet"
        os.replace(tmp, final)
        return final

    def quarantine_damaged(self) -> list[Path]:
        """Move every part that cannot be read into results/damaged/; return the new paths.

        Their rows are lost, so their indices count as not recorded (a resume reruns them).
        """
        moved = []
        for p in self.parts():
            try:
                pq.read_table(p)
            except (pa.ArrowException, OSError):
                dest_dir = self.dir / DAMAGED_DIR
                dest_dir.mkdir(exist_ok=True)
                dest = dest_dir / p.name
                os.replace(p, dest)
                moved.append(dest)
        return moved

    def _read(self, path: Path, **kw) -> pa.Table:
        try:
            return pq.read_table(path, **kw)
        except (pa.ArrowException, OSError) as err:
            raise CampaignError(
                "(file)",
                "a readable Parquet part (`iap campaign ... --resume` moves damaged parts "
                "aside and reruns their runs)",
                f"{type(err).__name__}: {err}",
                str(path),
            ) from err

    def read(self) -> pa.Table | None:
        """All rows so far (None before the first part)."""
        tables = [self._read(p) for p in self.parts()]
        if not tables:
            return None
        return pa.concat_tables(tables, promote_options="permissive")

    def recorded_indices(self) -> list[int]:
        """Run indices in the parts (each once per row written)."""
        out: list[int] = []
        for p in self.parts():
            out += self._read(p, columns=["index"]).column("index").to_pylist()
        return out
