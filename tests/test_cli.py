"""The `iap` CLI end to end: the paper's scenarios, outputs, and bad input."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from iap.analysis.plots import PAPER_FIGURES
from iap.cli.app import main
from iap.scenario.loader import builtin_text
from iap.sim.trajectory_log import trajectory_columns

SUMMARY_KEYS = {
    "scenario",
    "controller",
    "n_sub_uavs",
    "duration_s",
    "status",
    "converged",
    "settling_time_s",
    "final_position_error_m",
    "final_attitude_error_deg",
    "max_speed_mps",
    "min_obstacle_clearance_m",
    "max_input_violation",
    "max_joint_angle_deg",
    "joint_limit_contact_s",
    "max_thrust_n",
    "min_thrust_n",
    "wall_time_s",
    "realtime_factor",
}


def run_cli(*args) -> tuple[int, str]:
    proc = subprocess.run(
        [sys.executable, "-m", "iap.cli.app", *args], capture_output=True, text=True, timeout=600
    )
    return proc.returncode, proc.stdout + proc.stderr


def test_paper_flight_geometric_converges(tmp_path):
    code, out = run_cli("run", "paper-flight", "--controller", "geometric", "--out", str(tmp_path))
    assert code == 0, out
    s = json.loads((tmp_path / "summary.json").read_text())
    assert SUMMARY_KEYS <= s.keys()
    assert s["scenario"] == "paper-flight" and s["controller"] == "geometric"
    assert s["n_sub_uavs"] == 3 and s["status"] == "converged" and s["converged"]
    assert 6.5 <= s["settling_time_s"] <= 20.0  # 13 m at <= 2 m/s takes >= 6.5 s
    assert s["final_position_error_m"] < 0.1 and s["final_attitude_error_deg"] < 2.0
    assert s["max_speed_mps"] <= 2.0 + 1e-3
    assert s["max_input_violation"] < 0.5  # applied wrench: the inner loops lag the command
    assert s["max_joint_angle_deg"] < 55.0 and s["joint_limit_contact_s"] == 0.0
    assert s["min_obstacle_clearance_m"] is None
    header = (tmp_path / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header == trajectory_columns(3)
    for f in ("report.html", *PAPER_FIGURES):
        assert (tmp_path / f).stat().st_size > 1000, f
    html = (tmp_path / "report.html").read_text()
    assert "converged" in html and html.count("data:image/png;base64") == 6


def test_paper_sim_geometric_runs_with_disturbances_and_obstacle(tmp_path):
    code, out = run_cli(
        "run", "paper-sim", "--controller", "geometric", "--out", str(tmp_path), "--no-plots"
    )
    assert code == 0, out
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["n_sub_uavs"] == 6 and s["status"] in ("converged", "not_converged")
    # The geometric law ignores the obstacle, which sits on the straight path: it is
    # the MPC's job (issue 3) to keep clear. Here: the clearance is computed and negative.
    assert s["min_obstacle_clearance_m"] is not None and s["min_obstacle_clearance_m"] < 0.0
    assert s["final_position_error_m"] < 0.2
    header = (tmp_path / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert "f6_z_n" in header and "joint6_deg" in header


def test_diverged_run_stops_cleanly_and_keeps_its_log(tmp_path):
    text = (
        builtin_text("paper-flight")
        .replace(
            "thrust_max_n = 35.0",
            "thrust_max_n = 15.0",  # 45 N total < 61 N weight: falls
        )
        .replace("divergence_position_error_m", "x")
    )
    f = tmp_path / "weak.toml"
    f.write_text(text + "\n")
    code, out = run_cli("run", str(f), "--out", str(tmp_path / "o"), "--no-plots")
    assert code == 1, out  # exit codes: 1 for a diverged run
    assert "warning: sub_uav.thrust_max_n: the platform cannot hover" in out
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["status"] == "diverged" and not s["converged"] and "divergence" in s["message"]
    assert "lost control" in s["message"] and any("cannot hover" in w for w in s["warnings"])
    rows = (tmp_path / "o" / "trajectory.csv").read_text().splitlines()
    assert len(rows) > 10 and s["simulated_s"] < s["duration_s"]


BAD = [
    ("missing", "torque_norm_max_nm = 6.0", "# removed", r"limits\.torque_norm_max_nm.*required"),
    ("unknown", "[limits]", "[limits]\ncolour = 3", r"limits\.colour.*unknown field"),
    (
        "shape",
        "position_m = [0.5, 0.0, 0.0]",
        "position_m = [0.5, 0.0]",
        r"sub_uav\[0\]\.position_m",
    ),
    (
        "negative mass",
        "mass_kg = 1.58                            # kg [paper, Table 1]",
        "mass_kg = -1.0",
        r"sub_uav\[0\]\.mass_kg.*greater than 0.*-1",
    ),
    (
        "inertia not SPD",
        "inertia_kgm2 = [[0.03, 0.0, 0.0], [0.0, 0.03, 0.0], [0.0, 0.0, 0.05]]",
        "inertia_kgm2 = [[0.03, 0.0, 0.0], [0.0, -0.03, 0.0], [0.0, 0.0, 0.05]]",
        r"platform\.inertia_kgm2.*positive definite",
    ),
    (
        "inertia not symmetric",
        "inertia_kgm2 = [[0.03, 0.0, 0.0], [0.0, 0.03, 0.0], [0.0, 0.0, 0.05]]",
        "inertia_kgm2 = [[0.03, 0.01, 0.0], [0.0, 0.03, 0.0], [0.0, 0.0, 0.05]]",
        r"platform\.inertia_kgm2.*symmetric",
    ),
    (
        "collinear",
        "[-0.25, 0.4330127018922193, 0.0]\nmass_kg = 1.58\ninertia_kgm2 = [[0.015, 0.0, 0.0], [0.0, 0.015, 0.0], [0.0, 0.0, 0.028]]\nthrust_min_n = 0.5\nthrust_max_n = 35.0\njoint_cone_deg = 55.0\nmotor_time_constant_s = 0.03\n\n[[sub_uav]]\nposition_m = [-0.25, -0.4330127018922193, 0.0]",
        "[0.0, 0.0, 0.0]\nmass_kg = 1.58\ninertia_kgm2 = [[0.015, 0.0, 0.0], [0.0, 0.015, 0.0], [0.0, 0.0, 0.028]]\nthrust_min_n = 0.5\nthrust_max_n = 35.0\njoint_cone_deg = 55.0\nmotor_time_constant_s = 0.03\n\n[[sub_uav]]\nposition_m = [-0.5, 0.0, 0.0]",
        r"position_m.*non-collinear",
    ),
    (
        "cone",
        "joint_cone_deg = 55.0                     # deg",
        "joint_cone_deg = 90.0 #",
        r"sub_uav\[0\]\.joint_cone_deg.*less than 90",
    ),
    (
        "thrust range",
        "thrust_min_n = 0.5                        # N",
        "thrust_min_n = 40.0 #",
        r"sub_uav\[0\]\.thrust_min_n': expected at most thrust_max_n = 35.0, got 40.0$",
    ),
    (
        "tilt",
        "tilt_max_deg = 35.0",
        "tilt_max_deg = 20.0",
        r"field 'target\.attitude_rotvec_rad': expected an attitude .*tilt_max_deg = 20.0, got .*tilt 28.65 deg",
    ),
    ("nan", "duration_s = 25.0", "duration_s = nan", r"duration_s.*finite"),
    (
        "rate",
        "rate_hz = 50.0                            # Hz",
        "rate_hz = 300.0 # Hz",
        r"controller\.rate_hz.*divides the physics rate",
    ),
]


@pytest.mark.parametrize("label,old,new,pattern", BAD, ids=[b[0] for b in BAD])
def test_bad_scenario_gives_one_line_and_exit_2(tmp_path, capsys, label, old, new, pattern):
    text = builtin_text("paper-flight")
    assert old in text, f"fixture text for {label!r} not found"
    f = tmp_path / "bad.toml"
    f.write_text(text.replace(old, new, 1))
    args = ["run", str(f), "--out", str(tmp_path / "o"), "--duration", "0.1", "--no-plots"]
    code = main(args)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    assert re.search(pattern, err), err
    assert "Traceback" not in err


def test_check_prints_derived_quantities_and_margin():
    code, out = run_cli("check", "paper-flight", "--samples", "40")
    # exit 1 when U is not producible: paper-flight's U is not today (margin -0.357)
    producible = re.search(r"U inside producible wrench set\s*│\s*(yes|NO)", out).group(1)
    assert code == (0 if producible == "yes" else 1), out
    assert "6.24" in out and "U margin" in out


def test_schema_and_scenarios(tmp_path):
    code, out = run_cli("schema")
    assert code == 0 and json.loads(out)["title"] == "Scenario"
    code, out = run_cli("scenarios")
    assert code == 0 and "paper-flight" in out and "paper-sim" in out
    target = tmp_path / "pf.toml"
    code, out = run_cli("scenarios", "--export", "paper-flight", "--to", str(target))
    assert code == 0 and target.read_text() == builtin_text("paper-flight")
    code, out = run_cli("check", str(target), "--samples", "20")
    assert code in (0, 1) and "valid" in out and "error" not in out, out  # 1: U not producible


def test_unknown_controller_and_debug_traceback(tmp_path, capsys):
    assert main(["run", "paper-flight", "--controller", "nope", "--out", str(tmp_path)]) == 2
    assert "controller.kind" in capsys.readouterr().err
    with pytest.raises(Exception, match="controller.kind"):
        main(["--debug", "run", "paper-flight", "--controller", "nope", "--out", str(tmp_path)])
    assert not Path(tmp_path / "summary.json").exists()


def test_ctrl_c_writes_an_interrupted_summary_and_exits_130(tmp_path):
    out = tmp_path / "o"
    # the longest flight a scenario allows, so that it cannot end before the signal
    # even on a loaded machine (it ended first once, at 600 s, in a fresh clone with the
    # numba caches cold and four other processes on two cores)
    args = ["run", "paper-flight", "--controller", "geometric", "--duration", "3600"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "iap.cli.app", *args, "--out", str(out), "--no-plots"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # a process started with SIGINT ignored keeps ignoring it (Python then installs
        # no KeyboardInterrupt handler); the pytest worker may have inherited or set
        # SIG_IGN, and then the flight ignored the signal (seen twice in the full suite)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    csv = out / "trajectory.csv"
    # the signal goes only once the flight is logging, a user's Ctrl-C mid-flight
    deadline = time.monotonic() + 900
    while time.monotonic() < deadline and proc.poll() is None:
        if csv.is_file() and len(csv.read_text().splitlines()) > 5:
            break
        time.sleep(0.1)
    else:
        proc.kill()
        pytest.fail(f"the flight did not start logging (exit code {proc.poll()})")
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()  # not an hour of flight left behind
        raise
    assert proc.returncode == 130, (proc.returncode, err)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and not s["converged"]
    assert s["message"].startswith("interrupted (Ctrl-C) at t = ")
    assert 0.0 < s["simulated_s"] < 3600.0 and "Traceback" not in err


def test_version_and_gcs_send_without_an_echo_exit_codes(capsys):
    assert main(["--version"]) == 0 and capsys.readouterr().out.startswith("iap ")
    args = ["gcs-send", "udpout:127.0.0.1:9", "--position", "1,2,-3", "--wait-ack", "0.2"]
    assert main(args) == 1  # no echo: exit 1 (it returned 0 before)
    assert "no echo from system 1" in capsys.readouterr().out


# ---- outputs: no silent overwrite, one run per folder, unwrapped piped output ----------


def test_export_refuses_an_existing_file_unless_force(tmp_path, capsys):
    target = tmp_path / "pf.toml"
    target.write_text("# my edits\n")
    assert main(["scenarios", "--export", "paper-flight", "--to", str(target)]) == 2
    err = capsys.readouterr().err
    assert "option '--to'" in err and "--force" in err and len(err.strip().splitlines()) == 1
    assert target.read_text() == "# my edits\n"
    assert main(["scenarios", "--export", "paper-flight", "--to", str(target), "--force"]) == 0
    assert target.read_text() == builtin_text("paper-flight")


def test_an_out_folder_holds_only_the_current_run(tmp_path, capsys):
    out = tmp_path / "o"
    short = ["--duration", "0.3", "--out", str(out)]
    assert main(["run", "paper-flight", "--controller", "geometric", *short]) == 0
    assert (out / "report.html").is_file() and (out / "flight.mcap").is_file()
    (out / "notes.txt").write_text("mine")
    capsys.readouterr()
    # another controller into the same folder: refused, nothing touched
    assert main(["run", "paper-flight", "--controller", "pid", *short, "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert "option '--out'" in err and "paper-flight [geometric]" in err and "--force" in err
    assert json.loads((out / "summary.json").read_text())["controller"] == "geometric"
    # with --force: the old run's files are gone (report, figures, mcap), others stay
    pid = ["run", "paper-flight", "--controller", "pid", *short, "--no-plots"]
    assert main([*pid, "--force"]) == 0
    assert "replacing the previous run in" in capsys.readouterr().err
    left = {p.name for p in out.iterdir()}
    assert left == {"summary.json", "trajectory.csv", "scenario.json", "notes.txt"}, left
    # the same scenario and controller again: its own folder, replaced and said so
    assert main(pid) == 0
    assert "replacing the previous run in" in capsys.readouterr().err


def test_piped_output_is_not_wrapped_at_80_columns(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "COLUMNS"}
    proc = subprocess.run(
        [sys.executable, "-m", "iap.cli.app", "scenarios"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr
    from iap.scenario.loader import load_scenario

    description = load_scenario("paper-flight").description
    assert len(description) > 40
    row = next(line for line in proc.stdout.splitlines() if "paper-flight" in line)
    assert description in row and len(row) > 80  # one line, the whole description


def test_controller_options_list_the_registered_kinds():
    import typer.main

    from iap.cli.app import app
    from iap.control.registry import CONTROLLER_KINDS

    group = typer.main.get_command(app)
    found = 0
    for name, cmd in group.commands.items():
        for p in cmd.params:
            if "--controller" in getattr(p, "opts", []):
                found += 1
                assert all(k in p.help for k in CONTROLLER_KINDS), (name, p.help)
    assert found >= 4  # run, campaign, px4-bridge, bus


def test_one_line_result_of_a_moving_target_gives_the_tracking_errors(tmp_path, capsys):
    args = ["run", "track-6d", "--controller", "geometric", "--duration", "8", "--no-plots"]
    assert main([*args, "--out", str(tmp_path)]) == 0
    line = next(x for x in capsys.readouterr().err.splitlines() if x.startswith("converged"))
    assert "tracking RMS" in line and " m / " in line and "max " in line, line
    assert "settling" not in line


def test_compile_and_build_notes_reach_stderr(tmp_path, monkeypatch, capsys):
    import logging

    from numba.core import event

    from iap.cli.console import install_log_handler
    from iap.control.gmpc import acados_solver
    from iap.dynamics import kernel

    install_log_handler()
    monkeypatch.setattr(kernel._CompileNotice, "said", False)
    with event.trigger_event("numba:compile", data={"dispatcher": kernel.rkmk4_advance}):
        pass
    assert "compiling the physics kernel (numba)" in capsys.readouterr().err

    class FakeSolver:  # what acados would build: only the build/no-build matters here
        def __init__(self, ocp, json_file, build, generate, verbose):
            self.built = build

    class FakeTemplate:
        AcadosOcpSolver = FakeSolver

    monkeypatch.setenv("IAP_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(acados_solver, "acados_template", lambda: FakeTemplate)
    assert acados_solver.load_or_build("iap_test_shape", lambda export: None)[2] is True
    err = capsys.readouterr().err
    assert "building the MPC solver for this problem shape (iap_test_shape)" in err
    assert acados_solver.load_or_build("iap_test_shape", lambda export: None)[2] is False
    assert "building" not in capsys.readouterr().err  # from the cache: no note
    logging.getLogger("iap").info("a note")  # library code logs; the CLI shows it
    assert "a note" in capsys.readouterr().err


def test_compare_folder_holds_only_the_current_comparison(tmp_path, capsys):
    out = str(tmp_path / "c")
    base = ["compare", "paper-flight", "--duration", "0.3", "--out", out]
    assert main([*base, "--controllers", "geometric,pid"]) == 0
    assert (tmp_path / "c" / "report.html").is_file()
    assert main([*base, "--controllers", "geometric", "--no-plots"]) == 0
    left = {p.name for p in (tmp_path / "c").iterdir()}
    assert "report.html" not in left and not any(n.endswith(".png") for n in left), left
    assert not (tmp_path / "c" / "pid" / "summary.json").exists()
    capsys.readouterr()
    assert main(["compare", "paper-sim", "--duration", "0.3", "--out", out, "--no-plots"]) == 2
    assert "option '--out'" in capsys.readouterr().err
