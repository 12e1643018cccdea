"""Our small C sources next to the solvers, compiled once per source into the cache.

:func:`compiled` builds ``name.c`` with gcc (which the acados build needs anyway) into
``cache_dir/name-<hash of the source>.so`` under a file lock (parallel test and Dask
workers build it once) and returns the path. Used by :mod:`.stage_io` and
:mod:`.blasfeo_fast`.
"""

from __future__ import annotations

import fcntl
import hashlib
import subprocess
from pathlib import Path

from iap.errors import IapError


def compiled(source: Path, cache_dir: Path, what: str) -> Path:
    """The shared library of ``source`` (C), compiled into ``cache_dir`` first if absent;
    ``what`` names it in gcc's error."""
    code = source.read_bytes()
    so = cache_dir / f"{source.stem}-{hashlib.sha256(code).hexdigest()[:16]}.so"
    cache_dir.mkdir(parents=True, exist_ok=True)
    with open(cache_dir / f"{source.stem}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not so.exists():
            tmp = so.with_suffix(".tmp.so")
            cmd = ["gcc", "-O2", "-shared", "-fPIC", "-o", str(tmp), str(source)]
            r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode != 0:
                raise IapError(f"{source}: gcc failed to build {what}: {r.stderr}")
            tmp.rename(so)
    return so
