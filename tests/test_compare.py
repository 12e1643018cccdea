"""`iap compare` on both paper scenarios: one table, overlays, diagnosis, report."""

import json
import subprocess
import sys

import pytest

from iap.analysis.compare import TABLE_ROWS, parse_controllers
from iap.cli.app import main
from iap.control.registry import CONTROLLER_KINDS, controller_entry
from iap.errors import FieldError


def run_cli(*args):
    proc = subprocess.run(
        [sys.executable, "-m", "iap.cli.app", *args], capture_output=True, text=True, timeout=900
    )
    return proc.returncode, proc.stdout + proc.stderr


@pytest.mark.parametrize("scenario", ["paper-flight", "paper-sim"])
def test_compare_paper_scenarios(tmp_path, scenario):
    kinds = ",".join(CONTROLLER_KINDS)  # every registered controller, as the default
    code, out = run_cli(
        "compare", scenario, "--controllers", kinds, "--duration", "3", "--out", str(tmp_path)
    )
    assert code == 0, out
    data = json.loads((tmp_path / "comparison.json").read_text())
    assert data["controllers"] == list(CONTROLLER_KINDS)
    assert list(data["table"]) == [label for label, _ in TABLE_ROWS]
    for kind in CONTROLLER_KINDS:
        s = json.loads((tmp_path / kind / "summary.json").read_text())
        assert s["controller"] == kind and s["simulated_s"] == pytest.approx(3.0)
        assert data["table"]["status"][kind] == s["status"]
        assert kind in out and data["diagnosis"][kind]["text"].startswith("status")
        assert data["descriptions"][kind] == controller_entry(kind).description  # registry's
    html = (tmp_path / "report.html").read_text()
    assert "Comparison" in html and html.count("data:image/png;base64") == 5
    for png in ("compare_errors.png", "compare_speed.png", "compare_saturation.png"):
        assert (tmp_path / png).stat().st_size > 1000
    if scenario == "paper-sim":
        assert data["table"]["obstacle clearance"]["pid"].endswith(" m")


def test_pid_from_the_paper_initial_error_is_explained(tmp_path):
    """From the paper's 13 m error the PID saturates and breaks the speed bound."""
    code, out = run_cli(
        "compare",
        "paper-flight",
        "--controllers",
        "geometric,pid",
        "--out",
        str(tmp_path),
        "--no-plots",
    )
    assert code == 0, out
    d = json.loads((tmp_path / "comparison.json").read_text())["diagnosis"]
    assert d["pid"]["clipped_fraction"] > 0.0 and d["pid"]["over_speed_s"] > 0.0
    assert d["geometric"]["over_speed_s"] == 0.0
    assert "saturation" in d["pid"]["text"] and "windup" in d["pid"]["text"]


def test_lqr_has_its_column_and_is_explained(tmp_path):
    """The LQR baseline in a comparison: a column, its registry description, and from the
    paper's 13 m error the saturation and speed facts of a law blind to the bound."""
    code, out = run_cli(
        "compare", "paper-flight", "--controllers", "pid,lqr", "--out", str(tmp_path), "--no-plots"
    )
    assert code == 0, out
    data = json.loads((tmp_path / "comparison.json").read_text())
    assert data["controllers"] == ["pid", "lqr"]
    assert all("lqr" in cells for cells in data["table"].values())
    assert data["descriptions"]["lqr"].startswith("Error-state LQR on SO(3) x R^3")
    d = data["diagnosis"]["lqr"]
    assert d["clipped_fraction"] > 0.0 and d["note"] is None
    assert "does not know the bound" in d["text"] and "windup" not in d["text"]


@pytest.mark.parametrize("text", ["", "geometric,magic", "pid,pid"])
def test_bad_controller_list_names_the_option(text, capsys):
    with pytest.raises(FieldError, match="field 'controllers'"):  # the library: the setting
        parse_controllers(text)
    assert main(["compare", "paper-flight", "--controllers", text, "--no-plots"]) == 2
    assert "option '--controllers'" in capsys.readouterr().err  # the CLI: its option
