"""`iap export-solver`: the exported C driver replays the recorded loop and gets the
Python controller's commands (bit for bit: same solvers, same data)."""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

from iap.cli.app import main
from iap.control.gmpc import blasfeo_fast
from iap.export.record import MAGIC, OPS

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="needs make and a C compiler")


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("export") / "paper-flight"
    assert main(["export-solver", "paper-flight", str(out), "--duration", "1"]) == 0
    subprocess.run(["bash", "build.sh"], cwd=out, check=True, capture_output=True)
    return out


def _replay(folder: Path, loop: str = "loop.bin") -> tuple[int, dict]:
    p = subprocess.run(["./replay", loop], cwd=folder, capture_output=True, text=True)
    return p.returncode, json.loads(p.stdout.strip().splitlines()[-1])


def test_the_c_driver_matches_the_python_controller(exported: Path) -> None:
    recorded = json.loads((exported / "recorded.json").read_text())
    code, result = _replay(exported)
    assert code == 0
    assert result["match"] is True
    assert result["max_abs_diff"] <= 1e-9
    assert result["status_mismatches"] == 0
    assert result["steps"] == recorded["outer_steps"] == 51  # 1 s at 50 Hz, t = 0 and 1 s
    assert result["solves"] == recorded["solves"] >= 2 * result["steps"]
    for key in ("median_ms", "p99_ms", "solve_median_ms"):
        assert result[key] > 0.0


def test_the_driver_links_the_faster_blasfeo_routines(exported: Path) -> None:
    """The driver defines HPIPM's faster inf norm itself (the dynamic linker binds
    libhpipm's calls to it); the match above is with it."""
    assert blasfeo_fast.status() == "installed"
    assert "FAST_BLASFEO ?= blasfeo_fast.c" in (exported / "Makefile").read_text()
    symbols = subprocess.run(["nm", "-D", "replay"], cwd=exported, capture_output=True, text=True)
    assert " T blasfeo_dvecnrm_inf" in symbols.stdout


def _solve_records(data: bytes) -> list[int]:
    """Byte offsets of the first u0 entry of every SOLVE record."""
    i = len(MAGIC)
    (n_solvers,) = struct.unpack_from("<i", data, i)
    i += 4
    for _ in range(n_solvers):
        (n,) = struct.unpack_from("<i", data, i)
        i += 4 + n + 12
    out = []
    while i < len(data):
        op, _, _, flen = struct.unpack_from("<iiii", data, i)
        i += 16 + flen
        (n,) = struct.unpack_from("<i", data, i)
        i += 4
        if op == OPS["SOLVE"]:
            out.append(i + 8)  # after the status code
        i += 8 * n
    return out


def test_the_driver_reports_a_command_that_differs(exported: Path) -> None:
    data = bytearray((exported / "loop.bin").read_bytes())
    at = _solve_records(bytes(data))[10]
    (u,) = struct.unpack_from("<d", data, at)
    struct.pack_into("<d", data, at, u + 1e-6)
    (exported / "changed.bin").write_bytes(bytes(data))
    code, result = _replay(exported, "changed.bin")
    assert code == 1
    assert result["match"] is False
    assert np.isclose(result["max_abs_diff"], 1e-6, rtol=1e-3)


def test_bad_input_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "x").write_text("")
    assert main(["export-solver", "paper-flight", str(tmp_path), "--duration", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "DIR" in err[0] and "--force" in err[0]
    toml = tmp_path / "pf.toml"
    assert main(["scenarios", "--export", "paper-flight", "--to", str(toml)]) == 0
    toml.write_text(toml.read_text().replace('kind = "gmpc"', 'kind = "geometric"'))
    capsys.readouterr()
    assert main(["export-solver", str(toml), str(tmp_path / "n")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "gmpc" in err[0]
    assert not (tmp_path / "n").exists()  # validated before any output
