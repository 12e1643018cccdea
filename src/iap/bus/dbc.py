"""The Swarmlink message set, read once from the shipped DBC files and checked.

The DBC files are the one source of the protocol; everything the code needs about a
message is read from them here:

- base ID of each function (``BO_ <id>``; the address bits 4..0 are 0 there);
- which node sends it (``BO_ ... <sender>``, one of the ``BU_`` nodes MASTER, SUBUAV);
- whether the master broadcasts it (message attribute ``SwarmlinkBroadcast`` = 1:
  address field 0, every sub-UAV receives it);
- the meaning of enumerated signals (``VAL_``), checked against :class:`NodeMode`,
  :class:`MasterMode`, :class:`Action` and :class:`Command`.

Both files (classic CAN and CAN FD) must agree on what they share: a message of the
same name has the same base ID, sender and broadcast flag, and every enumerated
signal the same value table. Disagreement raises :class:`DbcError` on import.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from functools import cache
from importlib import resources

import cantools

from iap.errors import IapError

ADDRESS_BITS = 5  # bits 4..0 of the 11-bit ID: the sub-UAV's address
ADDRESS_MASK = (1 << ADDRESS_BITS) - 1
MAX_NODES = 1 << ADDRESS_BITS  # 32 sub-UAVs
STANDARD_ID_BITS = 11
MASTER, SUB_UAV = "MASTER", "SUBUAV"  # the DBC's BU_ nodes
BROADCAST_ATTRIBUTE = "SwarmlinkBroadcast"
DBC_FILES = {False: "swarmlink.dbc", True: "swarmlink_fd.dbc"}  # keyed by fd


class DbcError(IapError):
    """The shipped DBC files are inconsistent (names the file, message and field)."""


class NodeMode(IntEnum):
    """A sub-UAV's mode (signal ``mode`` of the messages a sub-UAV sends)."""

    BOOT = 0
    STANDBY = 1
    ACTIVE = 2
    FAILSAFE = 3
    EMERGENCY = 4


class MasterMode(IntEnum):
    """The master's mode (signal ``mode`` of HEARTBEAT_MASTER)."""

    BOOT = 0
    RUN = 1
    HOLD = 2
    EMERGENCY = 3


class Action(IntEnum):
    """EMERGENCY ``action``."""

    NONE = 0
    KILL = 1
    LAND = 2
    HOLD = 3


class Command(IntEnum):
    """COMMAND ``command``."""

    NONE = 0
    ARM = 1
    DISARM = 2
    RESUME = 3


#: The enum of each enumerated signal, by (sender, signal name).
VALUE_TABLES: dict[tuple[str, str], type[IntEnum]] = {
    (SUB_UAV, "mode"): NodeMode,
    (MASTER, "mode"): MasterMode,
    (MASTER, "action"): Action,
    (MASTER, "command"): Command,
}


@dataclass(frozen=True)
class MessageSet:
    """What the code needs to know about each message, from both DBC files."""

    base_id: dict[str, int]  # name -> 11-bit ID at address 0
    sender: dict[str, str]  # name -> MASTER or SUBUAV
    broadcast: frozenset[str]  # sent by the master to every sub-UAV, address field 0

    def sent_by(self, node: str) -> frozenset[str]:
        return frozenset(n for n, s in self.sender.items() if s == node)


def dbc_path(fd: bool):
    """The shipped DBC file (a Traversable; ``str()`` of it is a path for installed packages)."""
    return resources.files("iap.bus").joinpath(DBC_FILES[fd])


def database(fd: bool):
    """The cantools database of one bus kind (both files checked on first use)."""
    return _shipped()[int(fd)]


def _facts(db, where: str) -> dict[str, tuple[int, str, bool]]:
    """name -> (base ID, sender, broadcast) of one file, each message checked."""
    nodes = {n.name for n in db.nodes}
    if nodes != {MASTER, SUB_UAV}:
        raise DbcError(f"{where}: BU_ nodes: expected {MASTER} and {SUB_UAV}, got {sorted(nodes)}")
    out, functions = {}, {}
    for m in db.messages:
        at = f"{where}: message {m.name}"
        if m.frame_id & ADDRESS_MASK or m.frame_id >> STANDARD_ID_BITS or m.is_extended_frame:
            raise DbcError(
                f"{at}: expected an 11-bit base ID with address bits 4..0 = 0, got 0x{m.frame_id:X}"
            )
        function = m.frame_id >> ADDRESS_BITS
        if function in functions:
            raise DbcError(
                f"{at}: function 0x{m.frame_id:03X} already used by {functions[function]}"
            )
        functions[function] = m.name
        if len(m.senders) != 1 or m.senders[0] not in nodes:
            raise DbcError(f"{at}: expected one sender of {sorted(nodes)}, got {m.senders}")
        attr = m.dbc.attributes.get(BROADCAST_ATTRIBUTE) if m.dbc else None
        broadcast = bool(attr.value) if attr is not None else False
        if broadcast and m.senders[0] != MASTER:
            raise DbcError(
                f"{at}: {BROADCAST_ATTRIBUTE} = 1: expected sender {MASTER}, got {m.senders[0]}"
            )
        _check_value_tables(m, at)
        out[m.name] = (m.frame_id, m.senders[0], broadcast)
    return out


def _check_value_tables(m, at: str) -> None:
    for sig in m.signals:
        enum = VALUE_TABLES.get((m.senders[0], sig.name))
        if enum is None and not sig.choices:
            continue
        expected = {} if enum is None else {e.value: e.name for e in enum}
        got = {int(k): str(v) for k, v in (sig.choices or {}).items()}
        if got != expected:
            raise DbcError(f"{at}: signal {sig.name} VAL_: expected {expected}, got {got}")


def load_pair(classic_text: str, fd_text: str):
    """(classic database, FD database, MessageSet) of two DBC texts; DbcError when
    either is malformed or they disagree."""
    dbs, facts = [], {}
    for fd, text in ((False, classic_text), (True, fd_text)):
        db = cantools.database.load_string(text, database_format="dbc")
        dbs.append(db)
        for name, fact in _facts(db, DBC_FILES[fd]).items():
            if facts.setdefault(name, fact) != fact:
                raise DbcError(
                    f"message {name}: (base ID, sender, broadcast) {facts[name]} in "
                    f"{DBC_FILES[False]}, {fact} in {DBC_FILES[True]}: expected the same"
                )
    messages = MessageSet(
        {n: f[0] for n, f in facts.items()},
        {n: f[1] for n, f in facts.items()},
        frozenset(n for n, f in facts.items() if f[2]),
    )
    return dbs[0], dbs[1], messages


@cache
def _shipped():
    return load_pair(dbc_path(False).read_text(), dbc_path(True).read_text())


MESSAGES: MessageSet = _shipped()[2]
#: Base ID of each function (both files); per-node functions add the address.
BASE_ID = MESSAGES.base_id
#: Functions sent by the master to every sub-UAV (address field 0).
BROADCAST = MESSAGES.broadcast
#: Functions the master sends (the others are sent by sub-UAVs).
FROM_MASTER = MESSAGES.sent_by(MASTER)
