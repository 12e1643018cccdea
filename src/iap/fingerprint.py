"""What identifies the code that computed a result: a hash of the installed iap source.

A campaign's replay is exact, and the benchmark's cached reference closed loop is
valid, only with the code that produced them (iap.campaign, iap.bench).
"""

from __future__ import annotations

import hashlib
from pathlib import Path


def code_fingerprint() -> str:
    """sha256 of the installed iap package's source (.py, .toml, .c), 16 hex digits."""
    root = Path(__file__).parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*")):
        if f.suffix in (".py", ".toml", ".c") and "__pycache__" not in f.parts:
            h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:16]
