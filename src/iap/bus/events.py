"""What the Swarmlink nodes record: typed events, and their one-line rendering.

Every detection and reaction of a node (docs/swarmlink.md, "Failure detection and
reaction") is one :class:`BusEvent`: its kind, the time (s, in the nodes' clock), the
node that recorded it, and the facts as typed fields (address, group, silent time,
...). Tests assert on the fields; :attr:`BusEvent.detail` renders them as text for
logs and summary.json (``as_dict``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

from iap.bus.dbc import Action, NodeMode


class EventKind(StrEnum):
    """Kinds of bus event; the value is the name used in counts and summary.json."""

    # both nodes: reception, own controller
    RX_ERROR_FRAME = "rx_error_frame"
    RX_REJECTED_INVALID = "rx_rejected_invalid"  # undecodable, unknown ID, bad quaternion
    RX_REJECTED_MAC = "rx_rejected_mac"
    RX_REJECTED_REPLAY = "rx_rejected_replay"
    RX_REJECTED_IMPLAUSIBLE = "rx_rejected_implausible"
    BUS_OFF = "bus_off"
    BUS_OFF_RECOVERED = "bus_off_recovered"
    # master
    TX_REFUSED = "tx_refused"
    TX_RECOVERED = "tx_recovered"
    GROUP_RESENT = "group_resent"
    SETPOINT_RESENT = "setpoint_resent"
    NODE_SUSPECT = "node_suspect"
    NODE_RECOVERED = "node_recovered"
    NODE_FAILED = "node_failed"
    NODE_READMITTED = "node_readmitted"
    RESUME_SENT = "resume_sent"
    EMERGENCY_SENT = "emergency_sent"
    # master, the loop's reaction (iap.bus.link)
    SUB_UAV_EXCLUDED = "sub_uav_excluded"
    SUB_UAV_READMITTED = "sub_uav_readmitted"
    CONTROLLED_DESCENT = "controlled_descent"
    # slave
    MASTER_LOST = "master_lost"
    FAILSAFE_ENTERED = "failsafe_entered"
    FAILSAFE_LEVEL = "failsafe_level"
    SETPOINT_MISSING = "setpoint_missing"
    EMERGENCY_RECEIVED = "emergency_received"
    RESUME_IGNORED = "resume_ignored"
    MODE_CHANGED = "mode_changed"


#: frames dropped on reception (not error frames: those the controller handled)
REJECTIONS = frozenset(k for k in EventKind if k.value.startswith("rx_rejected"))


@dataclass(frozen=True)
class BusEvent:
    """One event. ``address``: the sub-UAV (0-based) a master's event is about;
    ``message`` / ``frame_address``: the frame a rejection is about (when the reason does
    not name it); ``silent_s``: how long the peer had been silent (s)."""

    t_s: float
    node: str  # "master" or "sub<k>"
    kind: EventKind
    address: int | None = None
    group: int | None = None  # setpoint group (sequence number)
    held_group: int | None = None  # setpoint_missing: the group still applied
    silent_s: float | None = None
    periods: int | None = None  # node_readmitted: good telemetry periods heard
    operator: bool = False  # resume_sent: an operator's RESUME
    action: int | None = None  # an Action value (received: as decoded, maybe unknown)
    mask: int | None = None  # emergency_sent: node mask
    mode_from: NodeMode | None = None
    mode_to: NodeMode | None = None
    message: str | None = None
    frame_address: int | None = None
    reason: str = ""  # free text: a decoder's, verifier's or controller's words

    @property
    def detail(self) -> str:
        """The facts as one line of text (logs, summary.json)."""
        render = _RENDER.get(self.kind)
        return render(self) if render is not None else self.reason

    def as_dict(self) -> dict:
        """summary.json form: time, node, kind and the rendered detail."""
        return {"t_s": self.t_s, "node": self.node, "kind": self.kind.value, "detail": self.detail}


def _frame(e: BusEvent) -> str:
    if e.message is None:
        return e.reason
    where = e.message if e.frame_address is None else f"{e.message}[{e.frame_address}]"
    return f"{where}: {e.reason}"


_K = EventKind
#: kind -> rendering of its fields (kinds without an entry render ``reason``, or nothing)
_RENDER: dict[EventKind, Callable[[BusEvent], str]] = {
    _K.RX_REJECTED_INVALID: _frame,
    _K.RX_REJECTED_MAC: _frame,
    _K.RX_REJECTED_REPLAY: _frame,
    _K.RX_REJECTED_IMPLAUSIBLE: _frame,
    _K.GROUP_RESENT: lambda e: f"group {e.group}",
    _K.SETPOINT_RESENT: lambda e: f"address {e.address}, group {e.group}",
    _K.NODE_SUSPECT: lambda e: f"address {e.address}: silent for {e.silent_s:.4f} s",
    _K.NODE_RECOVERED: lambda e: f"address {e.address}",
    _K.NODE_FAILED: lambda e: f"address {e.address}: {e.reason}",
    _K.NODE_READMITTED: lambda e: f"address {e.address}: heard for {e.periods} periods",
    _K.RESUME_SENT: lambda e: f"address {e.address}" + (" (operator)" if e.operator else ""),
    _K.EMERGENCY_SENT: lambda e: f"{Action(e.action).name} to mask 0x{e.mask:08X}",
    _K.SUB_UAV_READMITTED: lambda e: f"sub-UAV {e.address + 1}",
    _K.CONTROLLED_DESCENT: lambda e: f"sub-UAV {e.address + 1}: {e.reason}",
    _K.MASTER_LOST: lambda e: f"silent for {e.silent_s:.4f} s",
    _K.FAILSAFE_LEVEL: lambda e: f"master silent for {e.silent_s:.4f} s",
    _K.SETPOINT_MISSING: lambda e: f"group {e.group}: holding group {e.held_group}",
    _K.EMERGENCY_RECEIVED: lambda e: f"action {e.action}",
    _K.MODE_CHANGED: lambda e: f"{e.mode_from.name} -> {e.mode_to.name}",
}
