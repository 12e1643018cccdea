"""Faster, exact BLASFEO routines for HPIPM's inner loop (``blasfeo_fast.c``).

HPIPM calls BLASFEO through the dynamic linker, so a library that defines the same
symbol and sits earlier in the process's global scope takes those calls. :func:`install`
compiles ``blasfeo_fast.c`` once (:func:`iap.control.gmpc.c_library.compiled`), checks
each of its routines against the installed libblasfeo on a fixed set of vectors (random,
signed zeros, subnormals, infinities, NaNs, every length to 40 and several offsets: the
same bits or it is not installed), and loads it with RTLD_GLOBAL. It must run before
libhpipm is loaded, which binds its symbols at load time:
:func:`iap.control.gmpc.acados_env.acados_template` calls it first.

The solution and every iterate stay bit for bit the same; only the time changes
(docs/gmpc.md, "Tenth pass").
``IAP_NO_BLASFEO_FAST=1`` leaves BLASFEO's own routines in place (for comparisons).
"""

from __future__ import annotations

import ctypes
import functools
import logging
import os
from ctypes import POINTER, Structure, c_double, c_int, c_longlong, c_void_p
from pathlib import Path

import numpy as np

from iap.control.gmpc.c_library import compiled

SOURCE = Path(__file__).with_name("blasfeo_fast.c")
OFF_VARIABLE = "IAP_NO_BLASFEO_FAST"
_installed: ctypes.CDLL | None = None
_status = "not loaded"
log = logging.getLogger(__name__)


class _Dvec(Structure):
    """struct blasfeo_dvec, BLASFEO's high-performance layout (blasfeo_common.h)."""

    _fields_ = [
        ("mem", c_void_p),
        ("pa", c_void_p),
        ("m", c_int),
        ("pm", c_int),
        ("memsize", c_int),
    ]


def _check_vectors() -> list[np.ndarray]:
    """The vectors each routine is compared on (fixed seed)."""
    rng = np.random.default_rng(20261225)
    special = np.array([0.0, -0.0, 5e-324, -5e-324, np.inf, -np.inf, np.nan, 1e308, -1e308])
    out = []
    for n in range(41):
        for kind in range(4):
            x = rng.standard_normal(n + 3) * 10.0 ** rng.uniform(-300, 300, n + 3)
            if kind and n:
                x[rng.integers(0, n + 3, size=kind)] = rng.choice(special, size=kind)
            out.append(x)
    return out


def _first_difference(ours: ctypes.CDLL, theirs: ctypes.CDLL) -> str | None:
    """None when ``blasfeo_dvecnrm_inf`` returns the same bits in both; else the case."""
    for f in (ours.blasfeo_dvecnrm_inf, theirs.blasfeo_dvecnrm_inf):
        f.argtypes = [c_int, POINTER(_Dvec), c_int, POINTER(c_double)]
        f.restype = None
    for x in _check_vectors():
        vec = _Dvec(None, x.ctypes.data, len(x), len(x), 0)
        for xi in range(min(3, len(x))):
            m = len(x) - xi - int(xi == 2)
            a, b = c_double(7.0), c_double(-7.0)
            ours.blasfeo_dvecnrm_inf(m, vec, xi, a)
            theirs.blasfeo_dvecnrm_inf(m, vec, xi, b)
            if np.float64(a.value).tobytes() != np.float64(b.value).tobytes():
                return f"blasfeo_dvecnrm_inf, m = {m}, offset {xi}: {a.value!r} against {b.value!r}"
    return None


@functools.cache
def install(libblasfeo: Path, cache_dir: Path) -> str:
    """Load the faster routines ahead of ``libblasfeo`` (once per process) and return
    :func:`status`."""
    global _installed, _status
    if os.environ.get(OFF_VARIABLE) == "1":
        _status = f"off ({OFF_VARIABLE}=1)"
        return _status
    so = compiled(SOURCE, cache_dir, "the faster BLASFEO routines")
    # both local first: the comparison must not change which one HPIPM will bind
    difference = _first_difference(ctypes.CDLL(str(so)), ctypes.CDLL(str(libblasfeo)))
    if difference is not None:
        _status = f"not installed: differs from {libblasfeo} ({difference})"
        log.warning("HPIPM keeps BLASFEO's own infinity norm (about 7 %% slower): %s", _status)
        return _status
    _installed = ctypes.CDLL(str(so), mode=ctypes.RTLD_GLOBAL)
    _status = "installed"
    return _status


def status() -> str:
    """What :func:`install` did in this process: "installed", "off
    (IAP_NO_BLASFEO_FAST=1)", "not installed: ..." with the reason, or "not loaded" (no
    acados solver yet)."""
    return _status


def calls() -> int:
    """How often HPIPM (or anyone) has called the faster routines in this process; 0 if
    they are not installed."""
    if _installed is None:
        return 0
    f = _installed.iap_blasfeo_fast_calls
    f.restype = c_longlong
    return int(f())
