"""Monte Carlo campaigns on Dask distributed: many seeded runs, streamed to Parquet.

A campaign folder holds ``campaign.json`` (the base scenario, seed, randomised groups,
--vary specs and number of runs: enough to rebuild any run, see
:mod:`iap.campaign.sampling`) and ``results/`` (:mod:`iap.campaign.store`).

Execution: an embedded ``LocalCluster`` (one single-threaded worker process per core)
unless a scheduler address is given (``Client("tcp://host:8786")``; its workers need
``iap`` installed). Runs are submitted in a bounded window and collected with
``as_completed``; rows are flushed to a new Parquet part every ``flush_every_s``
seconds or ``flush_every_rows`` rows, and at the end (also on Ctrl-C), so an
interrupted campaign resumes where it stopped (``resume=True`` skips recorded
indices). Dask re-runs the tasks of a worker that dies; if a run still comes back
lost (``KilledWorker`` after the scheduler's own retries) it is resubmitted up to
``max_resubmits`` times and then recorded as an error. A run that raises is recorded
with its error (status "error", ``message``), never dropped.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
import traceback
import uuid
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from iap.campaign.sampling import CampaignSpec, build_run, initial_errors, sample_params
from iap.campaign.store import ResultStore
from iap.errors import CampaignError
from iap.fingerprint import code_fingerprint

CAMPAIGN_FILE = "campaign.json"
FORMAT_VERSION = 1
PARAM_PREFIX = "param."
SOLVER_PREFIX = "solver."


# ---- one run (runs on a worker) --------------------------------------------------------


def flatten_summary(summary: dict) -> dict[str, Any]:
    """summary.json as flat columns: the ``solver`` dict becomes ``solver.<key>``."""
    row: dict[str, Any] = {}
    for k, v in summary.items():
        if isinstance(v, dict):
            for sk, sv in v.items():
                row[f"{SOLVER_PREFIX if k == 'solver' else k + '.'}{sk}"] = _scalar(sv)
        else:
            row[k] = _scalar(v)
    return row


def _scalar(v: Any) -> Any:
    if isinstance(v, list | tuple | dict):
        return json.dumps(v)
    if hasattr(v, "item"):  # numpy scalars
        return v.item()
    return v


def run_one(spec_json: dict, index: int) -> dict[str, Any]:
    """Simulate run ``index`` and return its row; any exception becomes an error row."""
    from iap.analysis.metrics import summarize
    from iap.sim.loop import Simulation

    t0 = time.perf_counter()
    row: dict[str, Any] = {"index": index}
    try:
        spec = CampaignSpec.from_json(spec_json)
        params = sample_params(spec, index)
        row |= {f"{PARAM_PREFIX}{k}": _scalar(v) for k, v in params.items()}
        setup = build_run(spec, index, params)
        row["initial_position_error_m"], row["initial_attitude_error_deg"] = initial_errors(setup)
        row["speed_max_mps"] = setup.scenario.limits.speed_max_mps
        sim = Simulation(setup.scenario, setup.controller_scenario)
        result = sim.run()
        row |= flatten_summary(summarize(result, sim.model, sim.bounds))
    except Exception as exc:  # recorded, never dropped
        row |= error_fields(f"{type(exc).__name__}: {exc}", traceback.format_exc(limit=4))
    row["task_wall_s"] = time.perf_counter() - t0
    row["worker_pid"] = os.getpid()
    return row


def error_fields(message: str, tb: str = "") -> dict[str, Any]:
    return {"status": "error", "converged": False, "message": message, "traceback": tb}


# ---- the campaign folder ---------------------------------------------------------------


@dataclass(frozen=True)
class Campaign:
    dir: Path
    spec: CampaignSpec
    n_runs: int
    controller: str
    scenario_name: str
    code: str = ""  # code_fingerprint() of the last session that ran it

    def to_json(self) -> dict:
        return {
            "format_version": FORMAT_VERSION,
            "scenario": self.scenario_name,
            "controller": self.controller,
            "n_runs": self.n_runs,
            "code": self.code,
            "spec": self.spec.to_json(),
        }


def load_campaign(campaign_dir: Path) -> Campaign:
    path = Path(campaign_dir) / CAMPAIGN_FILE
    if not path.is_file():
        raise CampaignError("folder", f"a campaign folder with {CAMPAIGN_FILE}", str(path))
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
        return Campaign(
            Path(campaign_dir),
            CampaignSpec.from_json(d["spec"]),
            int(d["n_runs"]),
            d["controller"],
            d["scenario"],
            d.get("code", ""),
        )
    except (ValueError, KeyError, TypeError, AttributeError, OSError) as err:  # damaged
        raise CampaignError(
            "(file)",
            f"a {CAMPAIGN_FILE} as `iap campaign` writes it (damaged or edited; the results "
            "are untouched: restore the file, or start a new campaign folder)",
            f"{type(err).__name__}: {err}",
            str(path),
        ) from err


def prepare(campaign_dir: Path, spec: CampaignSpec, n_runs: int, resume: bool) -> Campaign:
    """Create the campaign folder, or check that a resumed one is the same campaign."""
    campaign_dir = Path(campaign_dir)
    base = spec.base
    code = code_fingerprint()
    new = Campaign(campaign_dir, spec, n_runs, base["controller"]["kind"], base["name"], code)
    path = campaign_dir / CAMPAIGN_FILE
    if path.is_file():
        if not resume:
            raise CampaignError(
                "folder", "a new folder (or --resume to continue the campaign in it)", str(path)
            )
        old = load_campaign(campaign_dir)
        if old.spec.to_json() != spec.to_json():
            raise CampaignError(
                "resume",
                "the same scenario, controller, --seed, --randomize and --vary as the "
                f"campaign in {campaign_dir}",
                "different settings",
            )
        n_runs = max(n_runs, old.n_runs)
        new = Campaign(campaign_dir, spec, n_runs, new.controller, new.scenario_name, code)
        if old.code and old.code != code:
            logging.getLogger(__name__).warning(
                "the code changed since this campaign started (%s -> %s): runs recorded "
                "before and after may differ in round-off",
                old.code,
                code,
            )
    campaign_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(new.to_json(), indent=2) + "\n")
    os.replace(tmp, path)
    return new


# ---- execution -------------------------------------------------------------------------


@dataclass
class CampaignOutcome:
    n_runs: int
    already_recorded: int
    ran: int
    errors: int
    resubmitted: int
    wall_time_s: float
    n_workers: int
    damaged_parts: tuple[Path, ...] = ()  # moved aside at the start; their runs rerun

    @property
    def runs_per_minute(self) -> float:
        return 60.0 * self.ran / self.wall_time_s if self.wall_time_s > 0 else math.nan


def _client(scheduler: str | None, n_workers: int | None):
    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="15s"), None
        except (OSError, TimeoutError) as exc:
            raise CampaignError(
                "scheduler", "the address of a reachable Dask scheduler", scheduler
            ) from exc
    cluster = LocalCluster(
        n_workers=n_workers or os.cpu_count() or 1,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",  # the embedded cluster listens on loopback only
        dashboard_address=":0",  # any free port (no clash with another cluster's 8787)
        silence_logs=logging.ERROR,
    )
    return Client(cluster), cluster


def run_campaign(
    campaign: Campaign,
    *,
    scheduler: str | None = None,
    n_workers: int | None = None,
    progress: Callable[[int, int, int], None] | None = None,
    on_row: Callable[[dict], None] | None = None,
    flush_every_s: float = 2.0,
    flush_every_rows: int = 64,
    max_resubmits: int = 3,
) -> CampaignOutcome:
    """Run every index of ``campaign`` not yet recorded.

    ``progress(done, total, errors)`` after each run; ``on_row(row)`` with each row.
    """
    from dask.distributed import as_completed

    store = ResultStore(campaign.dir)
    damaged = tuple(store.quarantine_damaged())
    for p in damaged:
        logging.getLogger(__name__).warning("moved aside a damaged part: %s", p)
    recorded = set(store.recorded_indices())
    todo = deque(i for i in range(campaign.n_runs) if i not in recorded)
    already = len(recorded & set(range(campaign.n_runs)))
    done, errors, resubmitted = already, 0, 0
    if progress:
        progress(done, campaign.n_runs, errors)
    t0 = time.perf_counter()
    if not todo:
        return CampaignOutcome(campaign.n_runs, already, 0, 0, 0, 0.0, 0, damaged)
    client, cluster = _client(scheduler, n_workers)
    spec_json = campaign.spec.to_json()
    buffer: list[dict] = []
    last_flush = time.perf_counter()
    lost: dict[int, int] = {}
    ran = 0
    try:
        n_threads = max(1, sum(client.nthreads().values()))
        futures = {}
        queue = as_completed()

        def submit(index: int) -> None:
            key = f"iap-run-{index}-{uuid.uuid4().hex[:10]}"
            f = client.submit(run_one, spec_json, index, key=key, pure=False)
            futures[f] = index
            queue.add(f)

        for _ in range(min(len(todo), 4 * n_threads + 4)):
            submit(todo.popleft())
        for f in queue:
            index = futures.pop(f)
            try:
                row = f.result()
            except Exception as exc:  # a lost worker (KilledWorker) or a transport failure
                lost[index] = lost.get(index, 0) + 1
                if lost[index] <= max_resubmits:
                    resubmitted += 1
                    submit(index)
                    continue
                row = {"index": index} | error_fields(
                    f"lost {lost[index]} times: {type(exc).__name__}: {exc}"
                )
            f.release()
            buffer.append(row)
            ran += 1
            done += 1
            errors += row.get("status") == "error"
            if todo:
                submit(todo.popleft())
            now = time.perf_counter()
            if len(buffer) >= flush_every_rows or now - last_flush >= flush_every_s:
                store.append(buffer)
                buffer, last_flush = [], now
            if on_row:
                on_row(row)
            if progress:
                progress(done, campaign.n_runs, errors)
    finally:
        store.append(buffer)
        n_workers_used = len(client.nthreads())
        client.close()
        if cluster is not None:
            cluster.close()
    return CampaignOutcome(
        campaign.n_runs,
        already,
        ran,
        errors,
        resubmitted,
        time.perf_counter() - t0,
        n_workers_used,
        damaged,
    )
