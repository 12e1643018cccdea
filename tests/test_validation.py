"""Bad input ends in one line naming the file and field (or option, or path) and exit 2,
before any output exists; dubious but flyable scenarios fly with a warning (issue 10)."""

import json
import os
import re

import pytest

from iap.cli.app import main
from iap.scenario.loader import builtin_text

GEOMETRIC = builtin_text("paper-flight").replace('kind = "gmpc"', 'kind = "geometric"', 1)


def edit(old: str, new: str, count: int = 1, base: str = GEOMETRIC) -> str:
    assert old in base, old
    return base.replace(old, new, count)


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    assert "Traceback" not in err
    return err


OBSTACLE_AT = "[[obstacle]]\ncenter_m = {c}\nradius_m = 1.0\n\n[controller]"
GAINS_TINY = (
    "[controller.geometric]\nk1_per_s = 1e-300\nk2_per_s = 1e-300\nk3_per_s = 1e-300\n"
    "k4_per_s = 1e-300\n\n[sub_uav_control]"
)

# (label, file text, pattern the one line must match: file, field, expected, got)
BAD_FILES = [
    (
        "target beyond the divergence limit",
        edit("position_m = [-10.0, -8.0, -2.0]", "position_m = [-150.0, 0.0, -2.0]"),
        r"field 'target\.position_m': expected a target within .*divergence_position_error_m"
        r" = 100 m.*150 m away",
    ),
    (
        "1e308 mass",
        edit("mass_kg = 1.50 ", "mass_kg = 1e308 "),
        r"field 'platform\.mass_kg': expected less than or equal to 1000000, got 1e\+308",
    ),
    (
        "1e308 target",
        edit("position_m = [-10.0, -8.0, -2.0]", "position_m = [-10.0, 1e308, -2.0]"),
        r"field 'target\.position_m\[1\]': expected less than or equal to 1000000",
    ),
    (
        "negative seed",
        edit("seed = 0", "seed = -5"),
        r"'simulation\.seed'.*greater than or equal to 0",
    ),
    ("float seed", edit("seed = 0", "seed = 1.5"), r"'simulation\.seed'.*valid integer"),
    ("duration 1e308", edit("duration_s = 25.0", "duration_s = 1e308"), r"'duration_s'.*3600"),
    ("duration 1e9", edit("duration_s = 25.0", "duration_s = 1e9"), r"'duration_s'.*3600"),
    (
        "physics step 1e-300",
        edit("physics_step_s = 0.001", "physics_step_s = 1e-300"),
        r"'simulation\.physics_step_s': expected greater than or equal to 0\.00001, got 1e-300",
    ),
    (
        "rate that does not divide the physics rate",
        edit("rate_hz = 50.0 ", "rate_hz = 300.0 "),
        r"'controller\.rate_hz': expected a rate that divides the physics rate 1000 Hz, got 300",
    ),
    (
        "string as a number",
        edit("mass_kg = 1.50 ", 'mass_kg = "1.5" '),
        r"'platform\.mass_kg': expected a valid number, got '1\.5'",
    ),
    (
        "bool as a number",
        edit("mass_kg = 1.50 ", "mass_kg = true "),
        r"'platform\.mass_kg': expected a valid number, got True",
    ),
    (
        "bool as an int",
        edit("seed = 0", "seed = true"),
        r"'simulation\.seed': expected a valid integer, got True",
    ),
    (
        "obstacle containing the target",
        edit("[controller]", OBSTACLE_AT.format(c="[-10.0, -8.0, -2.0]")),
        r"'obstacle\[0\]': expected an obstacle that does not contain target\.position_m",
    ),
    (
        "inertia against the triangle inequality",
        edit(
            "inertia_kgm2 = [[0.03, 0.0, 0.0], [0.0, 0.03, 0.0], [0.0, 0.0, 0.05]]",
            "inertia_kgm2 = [[0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.05]]",
        ),
        r"'platform\.inertia_kgm2': expected principal moments that satisfy the triangle",
    ),
    (
        "motor lag too fast for the physics step",
        edit("motor_time_constant_s = 0.03 ", "motor_time_constant_s = 0.0003 "),
        r"'sub_uav\[0\]\.motor_time_constant_s': expected at least physics_step_s / 2\.5 = "
        r"0\.0004 s .*got 0\.0003",
    ),
    (
        "gmpc with gains of 1e-300",
        edit("[sub_uav_control]", GAINS_TINY, base=builtin_text("paper-flight")),
        r"'controller\.geometric': expected gains for which gmpc's terminal sets exist",
    ),
    (
        "gmpc with a rate bound below the reference's rate",
        builtin_text("track-6d").replace(
            "[sub_uav_control]",
            "[controller.gmpc]\ntilt_rate_max_radps = 0.01\n\n[sub_uav_control]",
        ),
        r"'controller\.gmpc\.tilt_rate_max_radps': expected a roll and pitch rate bound above "
        r"the reference's 0\.\d+ rad/s .*got 0\.01",
    ),
]


@pytest.mark.parametrize("text, pattern", [b[1:] for b in BAD_FILES], ids=[b[0] for b in BAD_FILES])
@pytest.mark.parametrize("command", ["check", "run"])
def test_a_bad_file_is_one_line_naming_file_and_field_and_exit_2_before_any_output(
    tmp_path, capsys, command, text, pattern
):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    out = tmp_path / "o"
    args = [command, str(f)] + (
        ["--samples", "5"] if command == "check" else ["--out", str(out), "--no-plots"]
    )
    assert main(args) == 2
    err = one_error_line(capsys)
    assert err.startswith(f"error: {f}: field '"), err
    assert re.search(pattern, err), err
    assert not out.exists()  # validation before work


def test_undecodable_deep_and_unreadable_files_name_the_file(tmp_path, capsys):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(GEOMETRIC.encode() + b"\n# caf\xe9\n")
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    for f, pattern in ((bad, "expected UTF-8 text, got 'byte 0xe9"), (deep, "nested at most")):
        assert main(["check", str(f)]) == 2
        err = one_error_line(capsys)
        assert err.startswith(f"error: {f}: field '(file)'") and pattern in err, err
    locked = tmp_path / "locked.toml"
    locked.write_text(GEOMETRIC)
    locked.chmod(0)
    try:
        if os.access(locked, os.R_OK):
            pytest.skip("running as root: every file is readable")
        assert main(["check", str(locked)]) == 2
        assert "locked.toml: field '(file)': expected a readable file" in one_error_line(capsys)
    finally:
        locked.chmod(0o600)


@pytest.mark.parametrize(
    "args, pattern",
    [
        (["run", "paper-flight", "--duration", "abc"], r"'--duration'"),
        (["run", "paper-flight", "--seed", "1.5"], r"'--seed'"),
        (["run", "paper-flight", "--seed", "-5"], r"'simulation\.seed'.*-5"),
        (["run", "paper-flight", "--bogus"], r"--bogus"),
        (["flyaway"], r"No such command 'flyaway'"),
        (["check", "paper-flight", "--samples"], r"'--samples' requires an argument"),
        (["check"], r"Missing argument 'scenario'"),
        (["campaign", "paper-flight"], r"Missing option '--runs'"),
        (["check", "paper-flight", "--samples", "0"], r"'--samples'.*1 \.\. 10000, got 0"),
        (["campaign", "paper-flight", "--runs", "0"], r"'--runs'"),
        (["bus", "paper-flight", "--duration", "0"], r"'--duration'.*> 0"),
        (["run", "paper-flight", "--duration", "1e308"], r"'duration_s'.*3600"),
    ],
    ids=lambda a: " ".join(a) if isinstance(a, list) else None,
)
def test_usage_errors_exit_2_with_one_line_naming_the_option(tmp_path, capsys, args, pattern):
    assert main([*args, *(["--out", str(tmp_path / "o")] if args[0] == "run" else [])]) == 2
    assert re.search(pattern, one_error_line(capsys))
    assert not (tmp_path / "o").exists()


def test_an_out_path_that_is_a_file_or_under_one_is_named(tmp_path, capsys):
    a_file = tmp_path / "f"
    a_file.write_text("x")
    for out in (a_file, a_file / "sub"):
        args = ["run", "paper-flight", "--controller", "geometric", "--out", str(out)]
        assert main([*args, "--duration", "0.1", "--no-plots"]) == 2
        err = one_error_line(capsys)
        assert "option '--out'" in err and str(out) in err, err


def run_short(tmp_path, capsys, text: str, duration: str = "0.3", plots: bool = False):
    f = tmp_path / "s.toml"
    f.write_text(text)
    out = tmp_path / "o"
    args = ["run", str(f), "--out", str(out), "--duration", duration]
    code = main(args + ([] if plots else ["--no-plots"]))
    console = capsys.readouterr().err
    assert "Traceback" not in console and "error:" not in console, console
    return code, json.loads((out / "summary.json").read_text()), console


def test_a_platform_that_cannot_hover_is_not_producible_for_check_and_never_converged(
    tmp_path, capsys
):
    weak = edit("thrust_max_n = 35.0", "thrust_max_n = 19.0", 3)  # 57 N < 61.2 N weight
    weak = weak.replace("position_m = [-10.0, -8.0, -2.0]", "position_m = [0.0, 0.0, 0.0]")
    weak = weak.replace("[-0.35355339059327373, -0.35355339059327373, 0.0]", "[0.0, 0.0, 0.0]")
    f = tmp_path / "weak.toml"
    f.write_text(weak)
    assert main(["check", str(f), "--samples", "5"]) == 1
    captured = capsys.readouterr()
    assert "cannot hover" in captured.out + captured.err
    code, s, console = run_short(tmp_path, capsys, weak, duration="0.5")
    assert "warning: sub_uav.thrust_max_n: the platform cannot hover" in console
    assert code == 0 and s["status"] == "not_converged" and not s["converged"]
    assert "not at rest" in s["message"] and s["warnings"], s["message"]  # it falls


@pytest.mark.parametrize(
    "label, text, warning, statuses",
    [
        (
            "start inside an obstacle",
            edit("[controller]", OBSTACLE_AT.format(c="[0.0, 0.0, 0.0]")),
            "inside obstacle[0]",
            ("not_converged",),
        ),
        (
            "start tilted 69 deg against a 35 deg limit",
            edit(
                "attitude_rotvec_rad = [0.0, 0.0, 0.0]  ",
                "attitude_rotvec_rad = [1.2043, 0.0, 0.0]",
            ),
            "the start tilts 69.0 deg, beyond limits.tilt_max_deg = 35",
            ("not_converged", "lost_control"),
        ),
        (
            "start upside down",
            edit(
                "attitude_rotvec_rad = [0.0, 0.0, 0.0]  ",
                "attitude_rotvec_rad = [3.14159, 0.0, 0.0]",
            ),
            "(upside down)",
            ("lost_control", "not_converged"),
        ),
        (
            "target below the ground",
            edit("position_m = [-10.0, -8.0, -2.0]", "position_m = [-10.0, -8.0, 5.0]"),
            "the target is below the start and below z = 0",
            ("not_converged",),
        ),
    ],
    ids=lambda v: v if isinstance(v, str) and " " in v and len(v) < 50 else None,
)
def test_a_dubious_start_flies_with_a_warning_in_the_console_and_the_summary(
    tmp_path, capsys, label, text, warning, statuses
):
    code, s, console = run_short(tmp_path, capsys, text)
    assert s["status"] in statuses, s["message"]
    assert code == (1 if s["status"] == "lost_control" else 0)
    assert any(warning in w for w in s["warnings"]), s["warnings"]
    assert "warning: " in console and warning in console


def test_upside_down_start_loses_control_by_falling(tmp_path, capsys):
    text = edit(
        "attitude_rotvec_rad = [0.0, 0.0, 0.0]  ", "attitude_rotvec_rad = [3.14159, 0.0, 0.0]"
    )
    code, s, _ = run_short(tmp_path, capsys, text, duration="1.0")
    assert code == 1 and s["status"] == "lost_control" and "falling" in s["message"], s


def test_wrote_names_only_files_that_were_written(tmp_path, capsys):
    # one outer step: no report even with plots
    code, s, console = run_short(tmp_path, capsys, GEOMETRIC, duration="0.01", plots=True)
    assert code == 0 and s["outer_steps"] == 1
    wrote = next(line for line in console.splitlines() if line.startswith("wrote "))
    assert "report.html" not in wrote and "no report.html: 1 outer step" in console
    assert not (tmp_path / "o" / "report.html").exists()
    code, s, console = run_short(tmp_path, capsys, GEOMETRIC, duration="0.1")  # --no-plots
    assert "report.html" not in next(x for x in console.splitlines() if x.startswith("wrote"))
    assert "no report.html: --no-plots" in console
