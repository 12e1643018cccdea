"""The faster BLASFEO routines (iap.control.gmpc.blasfeo_fast): the same bits as the
installed BLASFEO, really reached by HPIPM, and the same flight as without them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from ctypes import CDLL

from iap.control.gmpc import blasfeo_fast
from iap.control.gmpc.acados_env import acados_install_dir
from iap.control.gmpc.c_library import compiled

LIBBLASFEO = acados_install_dir() / "lib" / "libblasfeo.so"

# one flight in a fresh interpreter: the routines are installed (or not) at acados' load
_FLY = """
import hashlib, json
import numpy as np
from iap.control.gmpc import acados_env, blasfeo_fast
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.loop import Simulation
acados_env.acados_template()
before = blasfeo_fast.calls()
traj = Simulation(with_overrides(load_scenario("paper-flight"), duration_s=1.0)).run().trajectory
digest = hashlib.sha256()
for col in sorted(c for c in traj if c != "solve_time_ms"):  # wall time differs
    digest.update(col.encode() + np.ascontiguousarray(traj[col]).tobytes())
print("RESULT " + json.dumps({"status": blasfeo_fast.status(), "calls": blasfeo_fast.calls() - before,
                              "digest": digest.hexdigest(), "rows": len(next(iter(traj.values())))}))
"""


def _fly(**env: str) -> dict:
    run = subprocess.run(
        [sys.executable, "-c", _FLY], env=os.environ | env, capture_output=True, text=True
    )
    lines = [ln for ln in run.stdout.splitlines() if ln.startswith("RESULT ")]
    assert run.returncode == 0 and lines, run.stderr[-2000:]
    result: dict = json.loads(lines[-1][len("RESULT ") :])
    return result


def test_the_faster_inf_norm_returns_blasfeos_bits(tmp_path):
    ours = CDLL(str(compiled(blasfeo_fast.SOURCE, tmp_path, "test")))
    assert blasfeo_fast._first_difference(ours, CDLL(str(LIBBLASFEO))) is None


def test_the_check_refuses_a_routine_that_differs(tmp_path):
    """A norm that skips NaNs (fmax's own rule, not BLASFEO's) is caught."""
    source = tmp_path / "skips_nan.c"
    source.write_text(
        blasfeo_fast.SOURCE.read_text().replace(
            "*ptr_norm = nan ? NAN : norm;", "*ptr_norm = norm;"
        )
    )
    wrong = CDLL(str(compiled(source, tmp_path, "test")))
    found = blasfeo_fast._first_difference(wrong, CDLL(str(LIBBLASFEO)))
    assert found is not None and "nan" in found


def test_a_blasfeo_that_differs_keeps_its_own_routine_and_says_so(tmp_path, monkeypatch, caplog):
    """install() against a library whose norm differs loads nothing and warns once."""
    source = tmp_path / "skips_nan.c"
    source.write_text(
        blasfeo_fast.SOURCE.read_text().replace(
            "*ptr_norm = nan ? NAN : norm;", "*ptr_norm = norm;"
        )
    )
    other = compiled(source, tmp_path, "test")
    monkeypatch.setattr(blasfeo_fast, "_status", blasfeo_fast._status)
    monkeypatch.setattr(blasfeo_fast, "_installed", blasfeo_fast._installed)
    with caplog.at_level("WARNING", logger=blasfeo_fast.__name__):
        status = blasfeo_fast.install.__wrapped__(other, tmp_path)
    assert status.startswith("not installed: differs from") and "nan" in status
    assert blasfeo_fast.status() == status and "infinity norm" in caplog.text


def test_hpipm_reaches_the_faster_routine_and_flies_the_same():
    fast = _fly()
    plain = _fly(**{blasfeo_fast.OFF_VARIABLE: "1"})
    assert fast["status"] == "installed" and fast["calls"] > 10 * fast["rows"]
    assert plain["status"].startswith("off") and plain["calls"] == 0
    assert fast["digest"] == plain["digest"]  # every logged column, bit for bit
