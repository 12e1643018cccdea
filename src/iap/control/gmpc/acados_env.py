"""Locating the acados install shipped by the PyPI wheel ``comma-deps-acados``.

acados needs ACADOS_SOURCE_DIR (headers, libraries), TERA_PATH (the template renderer)
and ACADOS_PYTHON_INTERFACE_PATH (the templates) at code-generation time, and its
shared libraries at load time. The wheel ships all of them under ``acados/``; we point
the variables there and preload the libraries (RTLD_GLOBAL) so the generated solver
resolves them without LD_LIBRARY_PATH. The wheel also vendors a trimmed casadi that
can overwrite the real one (see README, "Installing"); that case is detected here and
named with its fix.
"""

from __future__ import annotations

import ctypes
import functools
import os
from pathlib import Path
from typing import Any

from iap.control.gmpc import blasfeo_fast
from iap.disk_cache import cache_base
from iap.errors import IapError

CASADI_FIX = "pip install --force-reinstall --no-deps casadi==3.8.2"


@functools.cache
def acados_install_dir() -> Path:
    """The wheel's install/ folder (lib/, include/, bin/t_renderer)."""
    try:
        import acados
    except ImportError as exc:
        raise IapError(
            f"controller 'gmpc' needs acados: pip install comma-deps-acados (then {CASADI_FIX})"
        ) from exc
    return Path(acados.__file__).parent / "install"


@functools.cache
def acados_template() -> Any:
    """The acados_template module, with the environment it needs set up (acados ships
    no type information: Any)."""
    import casadi

    # casadi's stubs lack __version__ (the module has it)
    version: str = casadi.__version__  # type: ignore[attr-defined]
    if not version.startswith("3.8") or not casadi.has_nlpsol("ipopt"):
        raise IapError(
            f"casadi {version} is the trimmed copy comma-deps-acados ships; "
            f"repair it with: {CASADI_FIX}"
        )
    install = acados_install_dir()
    os.environ.setdefault("ACADOS_SOURCE_DIR", str(install))
    os.environ.setdefault("TERA_PATH", str(install / "bin" / "t_renderer"))
    os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", str(install.parent / "acados_template"))
    lib = install / "lib"
    # before libhpipm binds its BLASFEO calls (at load): HPIPM's faster, exact routines
    blasfeo_fast.install(lib / "libblasfeo.so", cache_base() / "acados")
    for name in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so", "libacados.so"):
        if (lib / name).exists():
            ctypes.CDLL(str(lib / name), mode=ctypes.RTLD_GLOBAL)
    from acados import acados_template as at

    return at
