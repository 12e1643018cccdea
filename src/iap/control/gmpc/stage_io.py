"""The compiled whole-horizon transfers of ``stage_io.c``, built once and loaded.

:func:`library` compiles ``stage_io.c`` into the solver cache once
(:func:`iap.control.gmpc.c_library.compiled`) and loads it with ctypes.
:class:`iap.control.gmpc.acados_solver.AcadosChannelSolver` passes it acados' own
functions as pointers: one call sets every stage's parameters, the guess, or a field
of many stages' constraint rows, instead of one ctypes call per stage.
"""

from __future__ import annotations

import ctypes
import functools
from ctypes import c_char_p, c_int, c_void_p
from pathlib import Path
from typing import Any

from iap.control.gmpc.c_library import compiled

SOURCE = Path(__file__).with_name("stage_io.c")


@functools.cache
def library(cache_dir: Path) -> ctypes.CDLL:
    """The loaded transfers, compiled into ``cache_dir`` first if needed."""
    lib = ctypes.CDLL(str(compiled(SOURCE, cache_dir, "the solver transfers")))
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
