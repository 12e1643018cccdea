"""The compiled whole-horizon transfers of ``stage_io.c``, built once and loaded.

:func:`library` compiles ``stage_io.c`` (gcc, which the acados build needs anyway)
into the solver cache under a file lock, named by the source's hash, and loads it with
ctypes. :class:`iap.control.gmpc.acados_solver.AcadosChannelSolver` passes it acados'
own functions as pointers: one call sets every stage's parameters, the guess, or a
field of many stages' constraint rows, instead of one ctypes call per stage.
"""

from __future__ import annotations

import ctypes
import fcntl
import functools
import hashlib
import subprocess
from ctypes import c_char_p, c_int, c_void_p
from pathlib import Path
from typing import Any

from iap.errors import IapError

SOURCE = Path(__file__).with_name("stage_io.c")


@functools.cache
def library(cache_dir: Path) -> ctypes.CDLL:
    """The loaded transfers, compiled into ``cache_dir`` first if needed."""
    code = SOURCE.read_bytes()
    so = cache_dir / f"stage_io-{hashlib.sha256(code).hexdigest()[:16]}.so"
    cache_dir.mkdir(parents=True, exist_ok=True)
    with open(cache_dir / "stage_io.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not so.exists():
            tmp = so.with_suffix(".tmp.so")
            cmd = ["gcc", "-O2", "-shared", "-fPIC", "-o", str(tmp), str(SOURCE)]
            r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode != 0:
                raise IapError(f"{SOURCE}: gcc failed to build the solver transfers: {r.stderr}")
            tmp.rename(so)
    lib = ctypes.CDLL(str(so))
    lib.iap_set_params.argtypes = [c_void_p, c_void_p, c_void_p, c_int, c_int]
    lib.iap_set_params.restype = c_int
    lib.iap_out_stages.argtypes = [
        c_void_p,
        c_void_p,
        c_void_p,
        c_void_p,
        c_char_p,
        c_int,
        c_void_p,
        c_int,
    ]
    lib.iap_out_stages.restype = None
    lib.iap_in_stages.argtypes = [
        c_void_p,
        c_void_p,
        c_void_p,
        c_void_p,
        c_char_p,
        c_void_p,
        c_int,
        c_void_p,
        c_int,
    ]
    lib.iap_in_stages.restype = c_int
    return lib


def address(fn: Any) -> int:
    """A ctypes function's address, to pass as a pointer."""
    return int(ctypes.cast(fn, c_void_p).value or 0)
