"""Write the scenario's MPC as C: the generated acados solvers, a C driver and a
recorded closed loop to replay (``iap export-solver``; docs/export-solver.md).

The folder holds ``solvers/<name>/`` (the generated sources of the four solvers:
each channel's fast HPIPM solver and its robust twin), ``solvers.h``/``solvers.c``
(the table the driver calls them through), ``driver.c``, ``loop.bin`` (the recorded
loop: :mod:`iap.export.record`), ``Makefile`` and ``build.sh`` (builds ``replay``
against the acados installation this export came from) and ``recorded.json``.
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path
from typing import Any

from iap.control.gmpc import blasfeo_fast
from iap.control.gmpc.acados_env import acados_install_dir
from iap.control.gmpc.acados_solver import AcadosChannelSolver, cache_root
from iap.control.gmpc.controller import GmpcController
from iap.errors import FieldError
from iap.export.record import LoopRecorder, RecordingSolver
from iap.scenario.schema import Scenario
from iap.sim.loop import Simulation

#: The build command users run in the folder (also what the test runs).
BUILD_COMMAND = "bash build.sh"


@dataclass(frozen=True)
class ExportResult:
    out_dir: Path
    solvers: list[str]
    steps: int
    solves: int
    python_compute_ms: dict[str, float | None]  # median, p99 of the controller's compute


class _Stepped:
    """The controller as the loop sees it, marking each outer step in the recording."""

    def __init__(self, inner: GmpcController, recorder: LoopRecorder):
        self._inner, self._rec = inner, recorder

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def compute(self, state: Any, reference: Any) -> Any:
        self._rec.step(state.t_s)
        return self._inner.compute(state, reference)


def export_solver(scenario: Scenario, out_dir: Path) -> ExportResult:
    """Fly ``scenario`` with gmpc (acados) while recording, then write the folder."""
    if scenario.controller.kind != "gmpc":
        raise FieldError(
            "controller.kind", "gmpc (the MPC is what is exported)", scenario.controller.kind
        )
    sim = Simulation(scenario)
    ctl = sim.controller
    assert isinstance(ctl, GmpcController)
    solvers = ctl.acados_solvers()
    out_dir.mkdir(parents=True, exist_ok=True)
    recorder = LoopRecorder(out_dir / "loop.bin", solvers)
    ctl.instrument(lambda solver, i: RecordingSolver(solver, recorder, i))
    sim.controller = _Stepped(ctl, recorder)  # type: ignore[assignment]
    try:
        result = sim.run()
    finally:
        recorder.close()
    if result.counters.error:
        raise RuntimeError(f"the recorded run failed: {result.counters.error}")
    names = [_copy_sources(s, out_dir / "solvers") for s in solvers]
    _write_table(out_dir, solvers)
    _write_build(out_dir, names)
    stats = ctl.stats()  # the whole compute call in Python, first step apart
    py = {"median_ms": stats["solve_time_ms_median"], "p99_ms": stats["solve_time_ms_p99"]}
    info = {
        "scenario": scenario.name,
        "duration_s": result.simulated_s,
        "solvers": names,
        "outer_steps": recorder.steps,
        "solves": recorder.solves,
        "python_compute": py,
        "build": BUILD_COMMAND,
        "run": "./replay",
    }
    (out_dir / "recorded.json").write_text(json.dumps(info, indent=2) + "\n")
    return ExportResult(out_dir, names, recorder.steps, recorder.solves, py)


def _sources(makefile: Path) -> list[str]:
    """The C files the generated Makefile compiles into the solver (model and OCP)."""
    return re.findall(r"^(?:MODEL|OCP)_SRC\+=\s*(\S+)$", makefile.read_text(), re.M)


def _copy_sources(solver: AcadosChannelSolver, dest: Path) -> str:
    src = cache_root() / solver.name / "c_generated_code"
    out = dest / solver.name
    for rel in _sources(src / "Makefile"):
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src / rel, out / rel)
    for header in src.rglob("*.h"):
        rel_h = header.relative_to(src)
        if not rel_h.name.startswith("acados_sim_solver"):
            (out / rel_h).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(header, out / rel_h)
    return solver.name


#: The generated solver functions the driver calls: (field of iap_solver_api, the
#: function's name after ``<solver>_acados_``, return type as it precedes a name,
#: parameters). One table for
#: the struct (solvers.h), the declarations and the rows (solvers.c).
_API = (
    ("create_capsule", "create_capsule", "void *", "void"),
    ("create", "create", "int ", "void *"),
    ("update_params", "update_params", "int ", "void *, int, double *, int"),
    ("solve", "solve", "int ", "void *"),
    ("reset", "reset", "int ", "void *, int"),
    ("get_config", "get_nlp_config", "ocp_nlp_config *", "void *"),
    ("get_dims", "get_nlp_dims", "ocp_nlp_dims *", "void *"),
    ("get_in", "get_nlp_in", "ocp_nlp_in *", "void *"),
    ("get_out", "get_nlp_out", "ocp_nlp_out *", "void *"),
)


def _write_table(out_dir: Path, solvers: list[AcadosChannelSolver]) -> None:
    fields = "".join(f"  {ret}(*{field})({args});\n" for field, _, ret, args in _API)
    (out_dir / "solvers.h").write_text(
        "/* Generated by iap export-solver: the solvers the driver calls. */\n"
        '#pragma once\n#include "acados_c/ocp_nlp_interface.h"\n'
        f"typedef struct {{\n  const char *name;\n  int nu;\n{fields}}} iap_solver_api;\n"
        f"#define IAP_N_SOLVERS {len(solvers)}\n"
        "extern const iap_solver_api IAP_SOLVERS[IAP_N_SOLVERS];\n"
    )
    decl = [f"{ret}{s.name}_acados_{fn}({args});" for s in solvers for _, fn, ret, args in _API]
    rows = [
        f'  {{"{s.name}", {s.nu}, '
        + ", ".join(f"{s.name}_acados_{fn}" for _, fn, _, _ in _API)
        + "},"
        for s in solvers
    ]
    (out_dir / "solvers.c").write_text(
        '/* Generated by iap export-solver. */\n#include "solvers.h"\n'
        + "\n".join(decl)
        + "\nconst iap_solver_api IAP_SOLVERS[IAP_N_SOLVERS] = {\n"
        + "\n".join(rows)
        + "\n};\n"
    )


def _write_build(out_dir: Path, names: list[str]) -> None:
    shutil.copy2(Path(str(files("iap.export") / "driver.c")), out_dir / "driver.c")
    # HPIPM's faster inf norm, linked ahead of libblasfeo, when it was checked against
    # this acados' BLASFEO in this process (the export's flight loaded the solvers)
    fast = blasfeo_fast.status() == "installed"
    if fast:
        shutil.copy2(blasfeo_fast.SOURCE, out_dir / blasfeo_fast.SOURCE.name)
    acados = acados_install_dir().resolve()
    dirs = " ".join(f"solvers/{n}" for n in names)
    (out_dir / "Makefile").write_text(
        "# Generated by iap export-solver: builds ./replay (no Python).\n"
        f"ACADOS_DIR ?= {acados}\n"
        "CC ?= gcc\n"
        "CFLAGS ?= -O2 -fPIC -std=c99\n"
        "CPPFLAGS += -I. -I$(ACADOS_DIR)/include -I$(ACADOS_DIR)/include/acados "
        "-I$(ACADOS_DIR)/include/blasfeo/include -I$(ACADOS_DIR)/include/hpipm/include\n"
        f"SOLVER_DIRS := {dirs}\n"
        "# the faster, exact BLASFEO routines (docs/gmpc.md); FAST_BLASFEO= leaves them out\n"
        f"FAST_BLASFEO ?= {blasfeo_fast.SOURCE.name if fast else ''}\n"
        "SRC := driver.c solvers.c $(FAST_BLASFEO) "
        "$(foreach d,$(SOLVER_DIRS),$(shell find $(d) -name '*.c'))\n"
        "OBJ := $(SRC:.c=.o)\n"
        "replay: $(OBJ)\n"
        "\t$(CC) $(OBJ) -o $@ -L$(ACADOS_DIR)/lib -Wl,--disable-new-dtags,-rpath,$(ACADOS_DIR)/lib "
        "-lacados -lhpipm -lblasfeo -lm\n"
        "%.o: %.c\n"
        "\t$(CC) $(CFLAGS) $(CPPFLAGS) -c $< -o $@\n"
        "clean:\n\trm -f replay $(OBJ)\n"
        ".PHONY: clean\n"
    )
    (out_dir / "build.sh").write_text(
        "#!/bin/sh\n# Build ./replay; ACADOS_DIR=... to use another acados installation.\n"
        'set -e\ncd "$(dirname "$0")"\nmake -j"$(nproc 2>/dev/null || echo 1)" replay\n'
    )
    (out_dir / "build.sh").chmod(0o755)
