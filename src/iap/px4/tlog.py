"""Telemetry logs (.tlog) of a MAVLink link, as QGroundControl and MAVExplorer read them.

A .tlog is a plain sequence of records, each the wall-clock time at which the packet
was sent or received -- microseconds since the UNIX epoch as an 8-byte big-endian
unsigned integer -- followed by the MAVLink packet exactly as it was on the wire
(MAVLink 2 header, payload, CRC and, if signed, the 13-byte signature). This is what
QGroundControl writes and what pymavlink's ``mavutil.mavlink_connection("x.tlog")``
(MAVExplorer, MAVProxy's tools) reads back, each message with ``_timestamp`` in s.

:func:`attach` hooks a pymavlink connection so that every packet it sends (pymavlink's
send callback) and every packet it parses (its receive callback; frames that fail the
CRC or signature check are left out, as pymavlink's own logger does) is written, in
the order they passed; the file is flushed per record, so a run that dies keeps its log.
A ``udpin`` link that has not heard anyone yet drops what it sends (it has no address
to send to), and such packets are not logged either: the log is what was on the wire.
"""

from __future__ import annotations

import struct
import threading
import time
from pathlib import Path
from typing import Any

from iap.px4.mavlink import Px4Error


class TlogWriter:
    """Appends timestamped MAVLink packets to one .tlog file."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")  # noqa: SIM115 (closed by close())
        except OSError as err:
            raise Px4Error("tlog", "a writable file", f"{self.path} ({err})") from err
        self._lock = threading.Lock()
        self.records = 0

    def record(self, packet: bytes, t_unix_s: float | None = None) -> None:
        """One record: ``t_unix_s`` (default now) in microseconds, then the packet."""
        usec = int((time.time() if t_unix_s is None else t_unix_s) * 1e6)
        with self._lock:
            if self._file.closed:
                return
            self._file.write(struct.pack(">Q", usec) + bytes(packet))
            self._file.flush()
            self.records += 1

    def close(self) -> None:
        with self._lock:
            self._file.close()


def attach(conn: Any, path: Path | str) -> TlogWriter:
    """Log every packet ``conn`` sends and receives to ``path``; closes with ``conn``."""
    writer = TlogWriter(path)

    def sent(msg, *_args, **_kwargs) -> None:
        if getattr(conn, "udp_server", False) and not conn.clients:
            return  # pymavlink dropped it: a udpin link with no peer yet
        writer.record(msg.get_msgbuf())

    def received(msg, *_args, **_kwargs) -> None:
        if msg.get_type() != "BAD_DATA":
            writer.record(msg.get_msgbuf())

    conn.mav.set_send_callback(sent)
    conn.mav.set_callback(received)
    close_link = conn.close

    def close_both() -> None:
        close_link()
        writer.close()

    conn.close = close_both
    conn.tlog = writer
    return writer
