"""What the PX4 / MAVLink commands share: their options' parsing and the table that
names the bridge's settings by the options that set them.

pymavlink is imported only when one of these commands runs, so the other subcommands
do not pay for it (docs/px4-bridge.md has the frames, fields and SITL commands).
"""

from __future__ import annotations

import math
from pathlib import Path

from iap.cli.errors import OptionError


def split(values: list[str] | None) -> list[str]:
    """Items of a repeatable, comma-separable option."""
    out: list[str] = []
    for v in values or []:
        out += [s.strip() for s in v.split(",") if s.strip()]
    return out


def split_links(values: list[str] | None) -> list[str]:
    """Link addresses; a number right after a serial device is its baud rate."""
    out: list[str] = []
    for item in split(values):
        if item.isdigit() and out and out[-1].startswith("/dev/") and "," not in out[-1]:
            out[-1] += "," + item
        else:
            out.append(item)
    return out


def ints(text: str | None, n: int, field: str, default: list[int]) -> list[int]:

    if text is None:
        return default
    items = [s.strip() for s in text.split(",")]
    if len(items) != n or not all(s.isdigit() for s in items):
        raise OptionError(field, f"{n} comma-separated integers (one per link)", text)
    return [int(s) for s in items]


def floats(text: str, n: int, field: str) -> list[float]:

    try:
        vals = [float(s) for s in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise OptionError(field, f"{n} comma-separated finite numbers", text)
    return vals


def signings(mode: str, keys: list[str] | None, n: int, field: str = "--signing-key"):
    """One Signing per link (or None each) from the mode and 1 or n keys."""
    from iap.px4.mavlink import SIGNING_MODES, Signing

    if mode not in SIGNING_MODES:
        raise OptionError("--signing", f"one of {SIGNING_MODES}", mode)
    items = split(keys)
    if mode == "off":
        if items:
            raise OptionError("--signing", "'sign' or 'require' when a key is given", mode)
        return [None] * n
    if len(items) not in (1, n):
        raise OptionError(
            field, f"1 key or {n} keys (one per link) with --signing {mode}", len(items)
        )
    parsed = [_signing_key(k, field) for k in items]
    parsed = parsed * n if len(parsed) == 1 else parsed
    return [Signing(k, mode) for k in parsed]


def _signing_key(text: str, option: str) -> bytes:
    """One key, a bad one named by the option that gave it."""
    from iap.px4.mavlink import Px4Error, parse_signing_key

    try:
        return parse_signing_key(text)
    except Px4Error as err:
        raise OptionError(option, err.expected, err.got) from err


def check_out_dir(path: Path) -> Path:
    from iap.analysis.runner import check_out_dir as check

    return check(path)


#: The bridge's settings -> the options that set them (library errors name the setting).
PX4_OPTIONS = {
    "speed": "--speed",
    "links": "--links",
    "signing": "--signing",
    "signing_key": "--signing-key",
    "hover_throttle": "--hover-throttle",
    "stick_deadband": "--stick-deadband",
    "tlog": "--tlog",
    "out_dir": "--out",
    "gcs": "--gcs",
    "yaw_rate_max_deg": "--yaw-rate-max-deg",
    "tilt_rate_max_deg": "--tilt-rate-max-deg",
    "stick_timeout": "--stick-timeout",
}
