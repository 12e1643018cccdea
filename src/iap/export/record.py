"""Record every call the gmpc controller makes into its acados solvers, as a loop file
the exported C driver replays (``driver.c`` reads the same format).

The recording sits at the C interface: each call of an
:class:`~iap.control.gmpc.acados_solver.AcadosChannelSolver` becomes one record with
the acados function it reaches and the numbers it passes, in the order they were
made, so the C driver feeds the same generated solvers the same data and must get the
same commands (bit for bit, since it is the same arithmetic). The controller's glue
(the observer, the warm-start shift, the reference preview, the projection into U)
stays in Python: the loop file holds what it computed.

File format (little-endian): ``b"IAPLOOP1"``, int32 number of solvers, then per
solver int32 name length, the name (ASCII), int32 nx, nu, N; then records:
int32 op, int32 solver, int32 stage, int32 field length, the field (ASCII), int32 n,
n float64. Ops: :data:`OPS`.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from iap.control.gmpc.acados_solver import AcadosChannelSolver, acados_status
from iap.control.gmpc.backend import SolveStatus, StageLoops
from iap.model.types import FloatArray

MAGIC = b"IAPLOOP1"
#: op -> code. COST: ocp_nlp_cost_model_set; CONSTRAINT: ocp_nlp_constraints_model_set;
#: ITERATE: ocp_nlp_out_set; PARAMS: <name>_acados_update_params; RESET:
#: <name>_acados_reset(capsule, 1); SOLVE: <name>_acados_solve, data = (status code,
#: u0 read after it); STEP: an outer step starts, data = (t s,).
OPS = {"COST": 1, "CONSTRAINT": 2, "ITERATE": 3, "PARAMS": 4, "RESET": 5, "SOLVE": 6, "STEP": 7}


class LoopRecorder:
    """Writes the loop file as the calls happen."""

    def __init__(self, path: Path, solvers: list[AcadosChannelSolver]):
        self._f: BinaryIO = open(path, "wb")
        self.solvers = solvers
        self.solves = 0
        self.steps = 0
        self._f.write(MAGIC + struct.pack("<i", len(solvers)))
        for s in solvers:
            name = s.name.encode()
            self._f.write(
                struct.pack("<i", len(name)) + name + struct.pack("<iii", s.nx, s.nu, s.N)
            )

    def record(self, op: str, solver: int, stage: int, field: str, data: Any) -> None:
        values = np.ascontiguousarray(np.ravel(data), dtype="<f8")
        name = field.encode()
        self._f.write(struct.pack("<iiii", OPS[op], solver, stage, len(name)) + name)
        self._f.write(struct.pack("<i", values.size) + values.tobytes())

    def step(self, t_s: float) -> None:
        self.steps += 1
        self.record("STEP", -1, 0, "", [t_s])

    def close(self) -> None:
        self._f.close()


class RecordingSolver(StageLoops):
    """An AcadosChannelSolver that records each call (same methods, same results)."""

    def __init__(self, inner: AcadosChannelSolver, recorder: LoopRecorder, index: int):
        self._inner, self._rec, self._i = inner, recorder, index

    def __getattr__(self, name: str) -> Any:  # name, N, nx, ch, build_time_s, ...
        return getattr(self._inner, name)

    def set_cost(self, stage: int, field: str, value: FloatArray) -> None:
        # column-major, as acados' own cost_set passes it
        full = self._inner.full_cost(stage, field, value)  # what the solver takes
        self._rec.record("COST", self._i, stage, field, np.ravel(np.asarray(full), order="F"))
        self._inner.set_cost(stage, field, value)

    def set_params(self, stage: int, p: FloatArray) -> None:
        self._rec.record("PARAMS", self._i, stage, "", p)
        self._inner.set_params(stage, p)

    def set_x0(self, x0: FloatArray) -> None:
        for field in ("lbx", "ubx"):
            self._rec.record("CONSTRAINT", self._i, 0, field, x0)
        self._inner.set_x0(x0)

    def set_constraint(self, stage: int, field: str, value: FloatArray) -> None:
        self._rec.record("CONSTRAINT", self._i, stage, field, value)
        self._inner.set_constraint(stage, field, value)

    def set_matrix(self, stage: int, field: str, value: FloatArray) -> None:
        self._rec.record("CONSTRAINT", self._i, stage, field, np.ravel(value, order="F"))
        self._inner.set_matrix(stage, field, value)

    def set_iterate(self, X: FloatArray, U: FloatArray) -> None:
        for i, x in enumerate(X):
            self._rec.record("ITERATE", self._i, i, "x", x)
        for i, u in enumerate(U):
            self._rec.record("ITERATE", self._i, i, "u", u)
        self._inner.set_iterate(X, U)

    def reset_memory(self) -> None:
        self._rec.record("RESET", self._i, 0, "", [])
        self._inner.reset_memory()

    def solve(self) -> SolveStatus:
        code = self._inner.solve_code()
        self._rec.solves += 1
        self._rec.record("SOLVE", self._i, 0, "", [code, *self._inner.get_u0()])
        return acados_status(code)
