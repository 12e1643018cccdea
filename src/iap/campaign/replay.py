"""Replay one run of a campaign and check it reproduces its recorded summary exactly.

The run is rebuilt from the campaign folder alone (campaign.json: base scenario, seed,
groups, --vary; :func:`iap.campaign.sampling.build_run`) and flown through
:func:`iap.analysis.runner.run_to_dir`. Every deterministic summary field is compared for
exact equality with the recorded row; wall-clock fields (wall time, real-time factor,
solver timings) are not deterministic and are skipped. Exactness needs the same code:
campaign.json records a fingerprint of the iap source, and a replay says when it differs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from iap.analysis.runner import run_to_dir
from iap.campaign.report import load_rows
from iap.campaign.runner import SOLVER_PREFIX, flatten_summary, load_campaign
from iap.campaign.sampling import build_run
from iap.errors import CampaignError
from iap.fingerprint import code_fingerprint

WALL_CLOCK_FIELDS = {"wall_time_s", "realtime_factor"}


def deterministic(key: str) -> bool:
    if key in WALL_CLOCK_FIELDS:
        return False
    # solver timings are wall clock: *time*, *_ms (e.g. first_solve_ms)
    return not (key.startswith(SOLVER_PREFIX) and ("time" in key or key.endswith("_ms")))


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


@dataclass
class Replay:
    index: int
    out_dir: Path
    summary: dict
    recorded: dict | None  # the campaign's row (None if the run was never recorded)
    compared: list[str]
    mismatches: dict[str, tuple[Any, Any]]  # field -> (recorded, replayed)
    code_changed: bool = False  # the iap source differs from the campaign's


def replay_run(campaign_dir: Path, index: int, out_dir: Path, *, plots: bool = True) -> Replay:
    camp = load_campaign(campaign_dir)
    if not 0 <= index < camp.n_runs:
        raise CampaignError("index", f"a run index in 0 .. {camp.n_runs - 1}", index)
    setup = build_run(camp.spec, index)
    summary = run_to_dir(
        setup.scenario, out_dir, plots=plots, controller_scenario=setup.controller_scenario
    )
    recorded = next((r for r in load_rows(campaign_dir) if r["index"] == index), None)
    compared, mismatches = [], {}
    if recorded is not None:
        for key, value in flatten_summary(summary).items():
            if not deterministic(key):
                continue
            compared.append(key)
            if not _same(recorded.get(key), value):
                mismatches[key] = (recorded.get(key), value)
    changed = bool(camp.code) and camp.code != code_fingerprint()
    return Replay(index, Path(out_dir), summary, recorded, compared, mismatches, changed)
