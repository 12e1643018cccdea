"""What master and slave nodes share: configuration, framing, reception, events.

A node sits on any python-can bus and is stepped by its owner with the current time
(``step(now_s)``): simulated time in the simulator and tests, a monotonic clock on a
real bus; every timeout is measured in that clock (s).

Reception (:meth:`Node.poll`): error frames, unknown IDs, frames failing
authentication or decoding are counted and recorded as events, never raised. The
frames this node receives are those the DBC says its peer sends (``BO_ ... sender``);
each is dispatched by message name to the subclass's ``HANDLERS`` table, which must
cover every such message of the node's bus kind.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np

from iap.bus.codec import FD_PADDING_BYTE, CodecError, Decoded, Frame, SwarmlinkCodec, fd_length
from iap.bus.dbc import ADDRESS_MASK, MESSAGES, DbcError
from iap.bus.events import BusEvent, EventKind
from iap.bus.secoc import AuthError, SecOC, key_owner

LOG = logging.getLogger("iap.bus")
#: COMMAND RESUME ``arg``: 0 automatic (the master, after a transient failsafe), 1 an
#: operator's command -- the only one that ends a LAND.
RESUME_AUTOMATIC = 0
RESUME_OPERATOR = 1


@dataclass(frozen=True)
class NodeConfig:
    """Rates (Hz) and timeouts (s) shared by master and slaves (the scenario's [bus] table)."""

    telemetry_rate_hz: float = 50.0
    heartbeat_rate_hz: float = 10.0
    node_timeout_s: float = 0.1  # master: sub-UAV silent this long -> SUSPECT (k1 periods)
    master_timeout_s: float = 0.1  # slave: master silent for this long -> FAILSAFE
    resend_margin_s: float = 0.006  # master: lag older than this after a COMMIT -> re-send
    node_dead_s: float = 1.5  # master: silent this long -> DEAD (k2 periods)
    recover_periods: int = 5  # master: SUSPECT -> HEALTHY after this many good periods (m)
    readmit_periods: int = 25  # master: DEAD -> re-admitted after this many good periods (N)

    @property
    def telemetry_period_s(self) -> float:
        return 1.0 / self.telemetry_rate_hz

    @property
    def suspect_periods(self) -> int:
        """k1: consecutive missed telemetry periods -> SUSPECT."""
        return max(1, math.ceil(self.node_timeout_s * self.telemetry_rate_hz - 1e-9))

    @property
    def dead_periods(self) -> int:
        """k2: consecutive missed telemetry periods -> DEAD."""
        return max(
            self.suspect_periods + 1, math.ceil(self.node_dead_s * self.telemetry_rate_hz - 1e-9)
        )


DEFAULT_CONFIG = NodeConfig()


@dataclass(frozen=True)
class Measurement:
    """What a sub-UAV reports about itself (telemetry)."""

    q_wxyz: np.ndarray  # world (NED) from body (FRD)
    rate_radps: np.ndarray  # body, FRD
    thrust_n: float
    joint_angle_deg: float
    thrust_saturated: bool = False


def seq_gap(last: int | None, seq: int, modulus: int) -> int:
    """Frames missed between sequence numbers ``last`` and ``seq`` (0 for the first)."""
    return 0 if last is None else (seq - last - 1) % modulus


class Node:
    """Framing, authentication, counting and events common to master and slaves.

    Subclasses set ``PEER`` (the DBC node whose messages they receive) and ``HANDLERS``
    (message name -> method), and implement :meth:`addressed` and :meth:`receive`.
    """

    PEER: str
    HANDLERS: dict[str, Callable] = {}

    def __init__(
        self,
        name: str,
        bus: can.BusABC,
        codec: SwarmlinkCodec,
        secoc: SecOC | None,
        events: list | None,
    ):
        if secoc is not None and not codec.fd:
            raise ValueError("authentication: expected a CAN FD codec (no room in classic frames)")
        self.name, self.bus, self.codec, self.secoc = name, bus, codec, secoc
        self.counts: Counter = Counter()
        self.events: list[BusEvent] = [] if events is None else events
        self._bus_state = can.BusState.ACTIVE
        self.receives = MESSAGES.sent_by(self.PEER) & {m.name for m in codec.db.messages}
        missing = self.receives - self.HANDLERS.keys()
        if missing:
            raise DbcError(
                f"{type(self).__name__}: the DBC has it receive {sorted(missing)}: "
                "expected a handler for each in HANDLERS"
            )

    def event(self, t_s: float, kind: EventKind, **facts) -> BusEvent:
        """Record (count, keep, log) one event; ``facts``: its typed fields."""
        e = BusEvent(t_s, self.name, kind, **facts)
        self.counts[kind.value] += 1
        self.events.append(e)
        if LOG.isEnabledFor(logging.INFO):
            LOG.info("t=%.4f %s %s %s", t_s, self.name, kind.value, e.detail)
        return e

    def send_frame(self, t_s: float, frame: Frame, name: str, address: int) -> bool:
        """Send one frame (MAC'd or FD-padded); False when the controller refused it."""
        data = frame.data
        if self.secoc is not None:
            data = self.secoc.protect(frame.arbitration_id, data, key_owner(name, address))
        elif frame.is_fd and len(data) != fd_length(len(data)):
            data = data + bytes([FD_PADDING_BYTE]) * (fd_length(len(data)) - len(data))
        msg = can.Message(
            timestamp=t_s,
            arbitration_id=frame.arbitration_id,
            is_extended_id=False,
            is_fd=frame.is_fd,
            bitrate_switch=frame.is_fd,
            data=data,
        )
        try:
            self.bus.send(msg, timeout=0)
        except can.CanError as err:
            self.counts["tx_failed"] += 1
            self._on_tx_failed(t_s, err)
            return False
        self.counts["tx_frames"] += 1
        return True

    def _on_tx_failed(self, t_s: float, err: Exception) -> None:
        pass

    def addressed(self, address: int, name: str) -> bool:
        """Acceptance filter on the address field of a message this node receives."""
        raise NotImplementedError

    def receive(self, t_s: float, dec: Decoded) -> None:
        """Handle one accepted frame (dispatch through ``HANDLERS``)."""
        raise NotImplementedError

    def poll(self, t_s: float):
        """Decoded, authenticated frames addressed to this node."""
        while (msg := self.bus.recv(timeout=0)) is not None:
            if msg.is_error_frame:
                self.event(t_s, EventKind.RX_ERROR_FRAME)
                continue
            name = self.codec.name_of(msg.arbitration_id)
            address = msg.arbitration_id & ADDRESS_MASK
            if name is None:
                self.event(
                    t_s,
                    EventKind.RX_REJECTED_INVALID,
                    reason=f"unknown ID 0x{msg.arbitration_id:03X}",
                )
                continue
            if name not in self.receives or not self.addressed(address, name):
                continue  # acceptance filter: not for this node
            data = bytes(msg.data)
            if self.secoc is not None:
                try:
                    data = self.secoc.verify(
                        msg.arbitration_id,
                        data,
                        self.codec.payload_length(name),
                        key_owner(name, address),
                    )
                except AuthError as err:
                    replay = err.reason == "replay"
                    self.event(
                        t_s,
                        EventKind.RX_REJECTED_REPLAY if replay else EventKind.RX_REJECTED_MAC,
                        message=name,
                        frame_address=address,
                        reason=str(err),
                    )
                    continue
            try:
                dec = self.codec.decode(msg.arbitration_id, data)
            except CodecError as err:
                self.event(t_s, EventKind.RX_REJECTED_INVALID, reason=str(err))
                continue
            self.counts["rx_frames"] += 1
            yield dec

    def receive_all(self, t_s: float) -> None:
        for dec in self.poll(t_s):
            self.receive(t_s, dec)

    def rejects(self) -> int:
        """Frames dropped so far (invalid, implausible, failed authentication)."""
        return sum(v for k, v in self.counts.items() if k.startswith("rx_rejected"))

    def watch_controller(self, t_s: float) -> bool:
        """Track the controller state; True when it just came back from bus-off."""
        try:
            st = self.bus.state
        except NotImplementedError:
            return False
        back = False
        if st == can.BusState.ERROR and self._bus_state != can.BusState.ERROR:
            self.event(t_s, EventKind.BUS_OFF)
        elif st != can.BusState.ERROR and self._bus_state == can.BusState.ERROR:
            self.event(t_s, EventKind.BUS_OFF_RECOVERED)
            back = True
        self._bus_state = st
        return back
