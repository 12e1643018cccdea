"""The code's own rules, checked by the suite so that CI runs them (issue 12):
formatting and lint (ruff), strict types on the core layers (mypy, [tool.mypy] in
pyproject.toml) and the import layers (import-linter, [tool.importlinter])."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _run(tool: str, *args: str) -> subprocess.CompletedProcess:
    exe = BIN / tool
    if not exe.exists():
        pytest.fail(f"{tool} is not installed next to {sys.executable} (pip install -e '.[test]')")
    return subprocess.run([str(exe), *args], cwd=ROOT, capture_output=True, text=True, timeout=600)


def test_code_is_formatted():
    r = _run("ruff", "format", "--check", "src", "tests")
    assert r.returncode == 0, r.stdout + r.stderr


def test_lint_is_clean():
    r = _run("ruff", "check", "src", "tests")
    assert r.returncode == 0, r.stdout + r.stderr


def test_core_layers_type_check_strictly():
    r = _run("mypy")  # the packages and strictness are in [tool.mypy]
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr


def test_no_module_imports_from_a_layer_above_it():
    r = _run("lint-imports", "--no-cache")
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr
