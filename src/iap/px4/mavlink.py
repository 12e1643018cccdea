"""MAVLink 2 links for the PX4 bridge and the ground-station input (pymavlink).

pymavlink picks its wire protocol when ``pymavlink.mavutil`` is imported: MAVLink 2 only
if the environment variable ``MAVLINK20`` is set at that moment (``mavutil.set_dialect``
reads it again). This module sets it and selects the ``common`` dialect before anything
else imports pymavlink; if pymavlink was imported earlier in MAVLink 1 mode it switches
the dialect again. Importing it therefore sets ``MAVLINK20=1`` for the whole process.

Link addresses are pymavlink's: ``udpin:HOST:PORT`` (listen; replies go to the last
sender), ``udpout:HOST:PORT`` (send to), ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, or a
serial device ``/dev/ttyACM0`` with an optional baud rate, ``/dev/ttyACM0,921600``
(default 921600, PX4's usual companion-link rate on TELEM2).

Signing (MAVLink 2, HMAC-SHA-256 truncated to 48 bits, by pymavlink ``setup_signing``):
each link has its own 32-byte key. Modes: ``off``; ``sign`` -- sign everything sent,
accept unsigned and badly signed messages (counted); ``require`` -- sign everything
sent and reject unsigned or wrongly signed messages (counted), except RADIO_STATUS,
which radios inject unsigned (the MAVLink signing guide's example of an allowed
unsigned message).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from typing import Any

from iap.errors import FieldError

os.environ["MAVLINK20"] = "1"
os.environ.setdefault("MAVLINK_DIALECT", "common")

from pymavlink import mavutil  # noqa: E402  (after MAVLINK20 is set, on purpose)

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0" or mavutil.current_dialect != "common":
    mavutil.set_dialect("common")  # imported before us without MAVLINK20: switch now

mavlink2 = mavutil.mavlink  # the generated `common` dialect module, MAVLink 2 wire format
if mavlink2.WIRE_PROTOCOL_VERSION != "2.0":  # pragma: no cover - pymavlink changed
    raise ImportError("pymavlink did not switch to MAVLink 2 (MAVLINK20 is set)")

SIGNING_MODES = ("off", "sign", "require")
UNSIGNED_ALLOWED_MSG_IDS = frozenset({mavlink2.MAVLINK_MSG_ID_RADIO_STATUS})
DEFAULT_SERIAL_BAUD = 921600
_URL_PREFIXES = ("udpin:", "udpout:", "udp:", "tcp:", "tcpin:")


class Px4Error(FieldError):
    """Bad bridge / ground-station input: the setting (``speed``, ``links``, ``signing``,
    ...), what was expected, what came. The CLI names the option that set it."""


@dataclass(frozen=True)
class Signing:
    """MAVLink 2 signing of one link: a 32-byte secret key and the mode."""

    key: bytes
    mode: str = "require"  # "sign" or "require" ("off" is no Signing at all)

    def __post_init__(self) -> None:
        if len(self.key) != 32:
            raise Px4Error("signing key", "32 bytes", f"{len(self.key)} bytes")
        if self.mode not in ("sign", "require"):
            raise Px4Error("signing", "'sign' or 'require'", self.mode)


def parse_signing_key(text: str, field: str = "signing_key") -> bytes:
    """A 32-byte key from 64 hex digits, or ``pass:PHRASE`` = SHA-256(PHRASE).

    The passphrase form is what MAVProxy's ``signing setup`` does with a passphrase.
    """
    text = text.strip()
    if text.startswith("pass:"):
        phrase = text[len("pass:") :]
        if not phrase:
            raise Px4Error(field, "a non-empty passphrase after 'pass:'", text)
        return hashlib.sha256(phrase.encode()).digest()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise Px4Error(field, "64 hex digits (32 bytes) or 'pass:PHRASE'", text)
    return key


def check_url(url: str, field: str) -> str:
    """The link address if pymavlink can open it (see the module docstring)."""
    url = url.strip()
    if url.startswith(_URL_PREFIXES):
        host_port = url.split(":", 1)[1]
        host, _, port = host_port.rpartition(":")
        if host and port.isdigit() and 0 <= int(port) <= 65535:
            return url
        raise Px4Error(field, "HOST:PORT after the link type (e.g. udpout:127.0.0.1:14540)", url)
    device, _, baud = url.partition(",")
    if device.startswith("/dev/") or device.upper().startswith("COM"):
        if baud and not baud.isdigit():
            raise Px4Error(field, "a serial device with an integer baud rate", url)
        return url
    raise Px4Error(
        field,
        "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or /dev/DEVICE[,BAUD]",
        url,
    )


def open_link(
    url: str,
    source_system: int,
    source_component: int,
    signing: Signing | None = None,
    link_id: int = 0,
    field: str = "link",
    tlog: str | os.PathLike | None = None,
) -> Any:
    """A pymavlink connection speaking MAVLink 2 as (source_system, source_component).

    ``tlog``: a .tlog file that gets every packet sent and received (iap.px4.tlog).
    """
    url = check_url(url, field)
    for name, value in (("source system", source_system), ("source component", source_component)):
        if not 1 <= value <= 255:
            raise Px4Error(name, "an integer in 1..255", value)
    kwargs: dict[str, Any] = {}
    device = url
    if not url.startswith(_URL_PREFIXES):
        device, _, baud = url.partition(",")
        kwargs["baud"] = int(baud) if baud else DEFAULT_SERIAL_BAUD
    try:
        conn = mavutil.mavlink_connection(
            device,
            source_system=source_system,
            source_component=source_component,
            dialect="common",
            **kwargs,
        )
    except (OSError, ValueError) as err:
        raise Px4Error(field, "a link that can be opened", f"{url} ({err})") from err
    if signing is not None:
        require = signing.mode == "require"

        def allow_unsigned(_mav, msg_id: int) -> bool:
            return (not require) or msg_id in UNSIGNED_ALLOWED_MSG_IDS

        conn.setup_signing(
            signing.key,
            sign_outgoing=True,
            allow_unsigned_callback=allow_unsigned,
            link_id=link_id,
        )
    if tlog is not None:
        from iap.px4.tlog import attach  # here: iap.px4.tlog imports this module

        try:
            attach(conn, tlog)
        except Exception:
            conn.close()
            raise
    return conn


def bound_port(conn: Any) -> int:
    """The local UDP port of a link (useful after binding ``udpin:127.0.0.1:0``)."""
    return int(conn.port.getsockname()[1])


def drain(conn: Any, limit: int = 1000) -> list:
    """Every message waiting on a link, without blocking (bad frames included)."""
    out = []
    for _ in range(limit):
        msg = conn.recv_msg()
        if msg is None:
            break
        out.append(msg)
    return out


def signing_counts(conn: Any) -> dict[str, int]:
    """pymavlink's per-link signature counters (good, bad, unsigned accepted, rejected)."""
    s = conn.mav.signing
    return {
        "signed_good": int(s.goodsig_count),
        "signed_bad": int(s.badsig_count),
        "unsigned_accepted": int(s.unsigned_count),
        "rejected": int(s.reject_count),
    }
