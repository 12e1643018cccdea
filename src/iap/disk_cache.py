"""Deterministic, costly results kept on disk, so that a new process loads them.

A new process that flies gmpc first computes the producible wrench sets
(:mod:`iap.model.producible_set`: thousands of SOCPs, seconds) and identifies the
actuator lag (:mod:`iap.control.actuator_lag`: a simulation). Both depend only on their
inputs and on the code. :func:`memo` keeps each result in
``$IAP_CACHE_DIR/results/<kind>/`` (default ``~/.cache/iap``, beside the compiled
acados solvers), named by a hash of its key and of the installed iap source
(:func:`iap.fingerprint.code_fingerprint`), so any change of the code computes them
again. A result is a dataclass of arrays and numbers, written as JSON (floats round-trip
exactly) under a temporary name and then renamed, so that parallel processes never read
half a file; a file that does not load is computed again and replaced.

``IAP_NO_DISK_CACHE=1`` turns it off: the benchmarks that time these computations, and
the tests (their monkeypatched computations must not reach a user's cache).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from iap.fingerprint import code_fingerprint

OFF_ENV = "IAP_NO_DISK_CACHE"

T = TypeVar("T")


def cache_base() -> Path:
    """Where iap keeps everything it caches: ``$IAP_CACHE_DIR``, default
    ``$XDG_CACHE_HOME/iap`` (``~/.cache/iap``); the compiled solvers in ``acados/``, the
    benchmark's references in ``bench/``, the results here in ``results/``."""
    return Path(
        os.environ.get("IAP_CACHE_DIR")
        or os.path.join(os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "iap")
    )


def results_dir() -> Path:
    """``cache_base() / "results"``."""
    return cache_base() / "results"


@functools.cache
def _code() -> str:
    return code_fingerprint()


def memo(kind: str, key: str, cls: type[T], compute: Callable[[], T]) -> T:
    """The ``cls`` instance (a dataclass) stored for ``key`` under ``kind``, or
    ``compute()`` stored there first. ``key`` must name every input of the result."""
    if os.environ.get(OFF_ENV):
        return compute()
    digest = hashlib.sha256(f"{_code()}\0{key}".encode()).hexdigest()[:32]
    path = results_dir() / kind / f"{digest}.json"
    try:
        return _decode(cls, json.loads(path.read_text()))
    except (OSError, ValueError, TypeError, KeyError):
        pass  # absent, or not a result of this shape: computed again
    value = compute()
    _store(path, json.dumps(_encode(value)))
    return value


def _store(path: Path, text: str) -> None:
    """``text`` into ``path``, renamed into place whole; a read-only or full cache keeps
    nothing (the result is used, not kept)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    except OSError:
        return
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except OSError:
        Path(tmp).unlink(missing_ok=True)


def _encode(value: Any) -> dict[str, Any]:
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(value):
        v = getattr(value, f.name)
        if isinstance(v, np.ndarray):
            fields[f.name] = {"array": v.tolist(), "dtype": str(v.dtype), "shape": list(v.shape)}
        else:
            fields[f.name] = v
    return fields


def _decode(cls: type[T], data: dict[str, Any]) -> T:
    kwargs = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        v = data[f.name]
        if isinstance(v, dict):
            v = np.array(v["array"], dtype=v["dtype"]).reshape(v["shape"])
        kwargs[f.name] = v
    return cls(**kwargs)
