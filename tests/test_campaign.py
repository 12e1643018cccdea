"""Campaigns: sampling, a 20-run LocalCluster campaign, resume after a kill, exact replay."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from iap.campaign.report import load_rows, wilson_interval
from iap.campaign.runner import load_campaign, prepare, run_campaign
from iap.campaign.sampling import (
    CampaignSpec,
    build_run,
    check_fields,
    parse_distribution,
    parse_vary,
)
from iap.campaign.store import ResultStore
from iap.errors import CampaignError
from iap.scenario.loader import load_scenario, with_overrides
from iap.so3 import matrix_from_rotvec, tilt_rad

CLI = [sys.executable, "-m", "iap.cli.app"]
GROUPS = ("initial", "target", "mismatch", "disturbance")


def _spec(seed=3, groups=GROUPS, vary=None, duration=2.0, kind="geometric"):
    sc = with_overrides(
        load_scenario("paper-flight"), duration_s=duration, **{"controller.kind": kind}
    )
    return CampaignSpec(sc.model_dump(mode="json"), seed, groups, vary or {})


def test_runs_are_reproducible_from_seed_and_index_alone():
    spec = _spec()
    a, b = build_run(spec, 7), build_run(spec, 7)
    assert a.params == b.params and a.scenario == b.scenario
    assert build_run(spec, 8).params != a.params
    # adding a --vary leaves the other fields' draws unchanged
    c = build_run(_spec(vary={"limits.speed_max_mps": "uniform(1.5,2.5)"}), 7)
    assert {k: v for k, v in c.params.items() if k != "limits.speed_max_mps"} == a.params
    assert 1.5 <= c.scenario.limits.speed_max_mps <= 2.5


def test_sampled_ranges_and_mismatch():
    spec = _spec()
    for i in range(30):
        r = build_run(spec, i)
        R0 = matrix_from_rotvec(r.scenario.initial.attitude_rotvec_rad)
        assert np.degrees(tilt_rad(R0)) <= 35.0 + 1e-9
        assert abs(r.params["initial_yaw_deg"]) <= 180.0
        m = r.params["mass_scale"]
        assert 0.8 <= m <= 1.2 and 0.9 <= r.scenario.simulation.thrust_gain <= 1.1
        assert r.controller_scenario.platform.mass_kg == pytest.approx(1.5 * m)
        assert r.scenario.platform.mass_kg == 1.5  # the plant keeps the truth
        # the controller is told the gain's declared bound, never the sampled gain
        assert r.controller_scenario.controller.gmpc.thrust_gain_max == 1.1


@pytest.mark.parametrize(
    "spec, match",
    [
        ("mass_scale", "vary"),
        ("mass_scale=uniform(1)", "vary.mass_scale"),
        ("mass_scale=normal(1,-2)", "vary.mass_scale"),
        ("mass_scale=gamma(1,2)", "vary.mass_scale"),
        ("x=const(1,2)", "vary.x"),
    ],
)
def test_bad_vary_specs_name_the_field(spec, match):
    with pytest.raises(CampaignError, match=re.escape(f"field '{match}'")) as err:
        parse_vary([spec])
    assert err.value.field == match


def test_vary_fields_are_checked_against_the_scenario():
    sc = load_scenario("paper-flight")
    check_fields(sc, {"sub_uav[1].thrust_max_n": "uniform(30,35)", "mass_scale": "const(1)"})
    for bad in ("limits.nope", "limits", "sub_uav[9].mass_kg"):
        with pytest.raises(CampaignError, match=re.escape(f"'vary.{bad}'")):
            check_fields(sc, {bad: "uniform(0,1)"})
    assert parse_distribution("f", "choice(pid, 2, true)").args == ("pid", 2, True)


def test_wilson_interval():
    low, high = wilson_interval(0, 20)
    assert low == 0.0 and 0.1 < high < 0.2  # 16.1 %
    low, high = wilson_interval(50, 100)
    assert low == pytest.approx(0.4038, abs=1e-3) and high == pytest.approx(0.5962, abs=1e-3)


def test_20_run_campaign_on_a_local_cluster_and_exact_replay(tmp_path):
    camp = prepare(
        tmp_path / "c", _spec(vary={"initial.velocity_mps[0]": "uniform(-1,1)"}), 20, False
    )
    seen = []
    out = run_campaign(camp, n_workers=2, progress=lambda d, t, e: seen.append(d))
    assert out.ran == 20 and out.n_workers == 2 and seen[-1] == 20
    rows = load_rows(camp.dir)
    assert [r["index"] for r in rows] == list(range(20))
    assert all(r["status"] in ("converged", "not_converged", "diverged") for r in rows)
    assert len({r["worker_pid"] for r in rows}) == 2  # both workers ran
    assert all(r["param.mass_scale"] is not None for r in rows)
    # replay through the CLI: reproduces the recorded summary exactly
    k = max(rows, key=lambda r: r["param.mass_scale"])["index"]
    proc = subprocess.run(
        [
            *CLI,
            "run",
            "--from-campaign",
            str(camp.dir),
            "--index",
            str(k),
            "--no-plots",
            "--out",
            str(tmp_path / "replay"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert "matches the recorded summary exactly" in proc.stderr
    replayed = json.loads((tmp_path / "replay" / "summary.json").read_text())
    assert replayed["final_position_error_m"] == rows[k]["final_position_error_m"]
    assert (tmp_path / "replay" / "controller_scenario.json").is_file()


def test_the_tasks_of_a_lost_worker_are_rerun(tmp_path):
    """Kill a worker process (SIGKILL) after its first run: its tasks run elsewhere."""
    camp = prepare(tmp_path / "c", _spec(duration=2.0), 12, False)
    killed = []

    def kill_once(row):
        if not killed:
            killed.append(row["worker_pid"])
            os.kill(row["worker_pid"], signal.SIGKILL)

    out = run_campaign(camp, n_workers=2, on_row=kill_once)
    rows = load_rows(camp.dir)
    assert killed and [r["index"] for r in rows] == list(range(12))
    assert ResultStore(camp.dir).recorded_indices().__len__() == 12
    assert out.errors == 0 and all(r["status"] != "error" for r in rows)
    assert {r["worker_pid"] for r in rows} - set(killed)  # others (or a restart) took over


def test_a_run_that_raises_is_recorded_with_its_error(tmp_path):
    # a negative sampled mass fails validation inside the run: recorded, not dropped
    camp = prepare(
        tmp_path / "c", _spec(groups=(), vary={"platform.mass_kg": "choice(-1, 1.5)"}), 6, False
    )
    run_campaign(camp, n_workers=1)
    rows = load_rows(camp.dir)
    assert len(rows) == 6
    bad = [r for r in rows if r["param.platform.mass_kg"] == -1]
    assert bad and all(r["status"] == "error" and "platform.mass_kg" in r["message"] for r in bad)
    assert all(r["status"] != "error" for r in rows if r["param.platform.mass_kg"] == 1.5)


def test_resume_after_the_campaign_is_killed_mid_way(tmp_path):
    out_dir = tmp_path / "c"
    args = [
        *CLI,
        "campaign",
        "paper-flight",
        "--runs",
        "30",
        "--duration",
        "2",
        "--workers",
        "2",
        "--controller",
        "geometric",
        "--randomize",
        "initial,disturbance",
        "--seed",
        "5",
        "--out",
        str(out_dir),
    ]
    proc = subprocess.Popen(
        args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    store_dir = out_dir / "results"
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline:
            if store_dir.is_dir() and list(store_dir.glob("part-*.parquet")):
                break
            assert proc.poll() is None, "campaign ended before it could be killed"
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the campaign and its workers, mid-way
        proc.wait(timeout=60)
    first = ResultStore(out_dir).recorded_indices()
    assert 0 < len(first) < 30
    done = subprocess.run([*args, "--resume"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    indices = ResultStore(out_dir).recorded_indices()
    assert sorted(indices) == list(range(30))  # each index exactly once
    assert load_campaign(out_dir).n_runs == 30
    report = json.loads((out_dir / "campaign_report.json").read_text())
    assert report["runs_recorded"] == 30 and len(report["worst_cases"]) == 10
    assert report["worst_cases"][0]["replay"].startswith(f"iap run --from-campaign {out_dir}")
    assert (out_dir / "report.html").stat().st_size > 10_000
    # a resume with other settings is refused with a one-line error
    bad = subprocess.run(
        [*args[:-2], "--seed", "6", "--out", str(out_dir), "--resume"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "option '--resume'" in bad.stderr


def test_resume_moves_a_damaged_part_aside_and_reruns_its_runs(tmp_path, capsys):
    from iap.cli.app import main

    camp = prepare(tmp_path / "c", _spec(groups=("initial",), duration=0.3), 4, False)
    run_campaign(camp, n_workers=1, flush_every_rows=1)
    store = ResultStore(camp.dir)
    parts = store.parts()
    assert len(parts) == 4
    damaged = parts[1]
    lost = store._read(damaged, columns=["index"]).column("index").to_pylist()
    damaged.write_bytes(damaged.read_bytes()[:100])  # truncated (a full disk, a cut copy)
    with pytest.raises(CampaignError, match=re.escape(str(damaged))):  # named, not ArrowInvalid
        load_rows(camp.dir)
    out = run_campaign(camp, n_workers=1)
    moved = camp.dir / "results" / "damaged" / damaged.name
    assert out.damaged_parts == (moved,) and moved.is_file() and not damaged.exists()
    assert out.ran == len(lost) == 1
    assert sorted(ResultStore(camp.dir).recorded_indices()) == [0, 1, 2, 3]
    # through the CLI the moved part is named; a damaged campaign.json is exit 2, named
    damaged2 = ResultStore(camp.dir).parts()[0]
    damaged2.write_bytes(b"PAR1 not a parquet file")
    args = ["campaign", "paper-flight", "--runs", "4", "--duration", "0.3", "--workers", "1"]
    args += ["--controller", "geometric", "--seed", "3", "--out", str(camp.dir), "--resume"]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert f"moved aside a damaged results part: {camp.dir / 'results' / 'damaged'}" in err
    (camp.dir / "campaign.json").write_text('{"format_version": 1, "scen')
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {camp.dir / 'campaign.json'}: field '(file)'"), err
    assert "JSONDecodeError" in err and len(err.splitlines()) == 1


def test_the_cli_names_the_option_that_set_a_bad_campaign_setting(capsys):
    """Library errors name the setting (vary.FIELD); the CLI names the option."""
    from iap.cli.app import main

    assert main(["campaign", "paper-flight", "--runs", "2", "--vary", "mass_scale=gamma(1)"]) == 2
    err = capsys.readouterr().err
    assert "option '--vary mass_scale'" in err and len(err.strip().splitlines()) == 1
    assert main(["campaign", "paper-flight", "--runs", "2", "--randomize", "nope"]) == 2
    assert "option '--randomize'" in capsys.readouterr().err
