"""A discrete-event CAN bus: arbitration, delivery times, error frames, fault confinement.

One :class:`SimMedium` is the wire; every node reaches it through its own
:class:`SimBus`, a python-can bus (``can.BusABC``), so the same node code runs here, on
``virtual`` and on ``socketcan``. The medium keeps simulated time: ``advance_to(t)``
transmits what the nodes queued, in the order CAN's arbitration gives:

- whenever the bus goes idle, every node's most urgent pending frame competes and the
  lowest ID wins (bitwise arbitration; each node's controller offers its lowest-ID
  pending frame, as a controller with enough transmit buffers does);
- a frame occupies the bus for its exact bit count (:mod:`iap.bus.timing`) and reaches
  the other nodes at the end of its EOF;
- with a bit error rate, an attempt fails with probability 1 - (1 - BER)^bits: it is cut
  at a random bit, an error frame follows and the frame is retransmitted
  automatically; errors can also be injected on one node's transmissions (a faulty
  transceiver);
- fault confinement (ISO 11898-1 section 12): a transmit error adds 8 to the sender's
  TEC, a success subtracts 1; receivers' REC +1 / -1. TEC or REC >= 128 is
  error-passive (the node waits 8 extra bit times after its own frame, "suspend
  transmission"); TEC >= 256 is bus-off: the node's pending frames are discarded, it
  neither sends nor receives, and it rejoins error-active (TEC = REC = 0) after a
  restart delay (as SocketCAN's ``restart-ms``) plus 128 x 11 recessive bits.
"""

from __future__ import annotations

import heapq
import itertools
import logging
from collections import deque
from dataclasses import dataclass, field

import can
import numpy as np

from iap.bus.timing import BusTiming

LOG = logging.getLogger("iap.bus")
_SUSPEND_BITS = 8


@dataclass
class FrameRecord:
    """What happened to one queued frame."""

    sender: str
    arbitration_id: int
    length: int
    t_queued_s: float
    t_start_s: float | None = None  # start of the successful attempt
    t_delivered_s: float | None = None  # end of EOF at the receivers; None if never
    attempts: int = 0
    bits: int = 0
    dropped: str | None = None  # why it never went out (bus-off)


@dataclass
class Controller:
    """One node's CAN controller: transmit queue, receive queue, error counters."""

    name: str
    tec: int = 0
    rec: int = 0
    bus_off_until_s: float = -1.0  # bus-off while time < this
    tx_error_windows: list[tuple[float, float]] = field(default_factory=list)
    suspend_until_s: float = 0.0
    bus_off_count: int = 0
    pending: list = field(default_factory=list)  # heap of (id, order, record, message)
    rx: deque = field(default_factory=deque)  # delivered can.Message, in time order

    def is_bus_off(self, t_s: float) -> bool:
        return t_s < self.bus_off_until_s

    def state(self, t_s: float) -> can.BusState:
        if self.is_bus_off(t_s):
            return can.BusState.ERROR
        if self.tec >= 128 or self.rec >= 128:
            return can.BusState.PASSIVE
        return can.BusState.ACTIVE


class SimMedium:
    """The shared wire, in simulated time (seconds from the medium's start)."""

    def __init__(
        self,
        timing: BusTiming,
        bit_error_rate: float = 0.0,
        seed: int = 0,
        bus_off_restart_s: float = 0.01,
    ):
        self.timing = timing
        self.bit_error_rate = float(bit_error_rate)
        self.bus_off_restart_s = float(bus_off_restart_s)
        self.rng = np.random.default_rng(seed)
        self.time_s = 0.0
        self.bus_free_at_s = 0.0
        self.controllers: dict[str, Controller] = {}
        self.records: list[FrameRecord] = []
        self.busy_s = 0.0  # time the wire carried frames or error frames
        self.error_frames = 0
        self.bus_off_events: list[tuple[float, str]] = []
        self._order = itertools.count()

    # ---- nodes -----------------------------------------------------------------------
    def attach(self, name: str) -> Controller:
        if name in self.controllers:
            raise ValueError(f"node name {name!r}: expected a new name, got a duplicate")
        ctrl = Controller(name)
        self.controllers[name] = ctrl
        return ctrl

    def inject_tx_errors(self, name: str, start_s: float, end_s: float) -> None:
        """Every transmission attempt of ``name`` in [start, end) fails (bad transceiver)."""
        self.controllers[name].tx_error_windows.append((float(start_s), float(end_s)))

    def submit(self, name: str, msg: can.Message) -> FrameRecord:
        """Queue a frame at the current time; raises CanOperationError when bus-off."""
        ctrl = self.controllers[name]
        if ctrl.is_bus_off(self.time_s):
            raise can.CanOperationError(f"{name}: controller is bus-off")
        rec = FrameRecord(name, msg.arbitration_id, len(msg.data), self.time_s)
        self.records.append(rec)
        heapq.heappush(ctrl.pending, (msg.arbitration_id, next(self._order), rec, msg))
        return rec

    # ---- time --------------------------------------------------------------------------
    def advance_to(self, t_s: float) -> None:
        """Run the bus up to time t_s (frames that start before t_s are transmitted)."""
        while True:
            heads = []
            for ctrl in self.controllers.values():
                if ctrl.pending:
                    _, _, rec, _ = ctrl.pending[0]
                    ready = max(rec.t_queued_s, ctrl.suspend_until_s, ctrl.bus_off_until_s)
                    heads.append((ready, ctrl))
            if not heads:
                break
            start = max(self.bus_free_at_s, min(r for r, _ in heads))
            if start > t_s:
                break
            contenders = [c for r, c in heads if r <= start]
            winner = min(contenders, key=lambda c: c.pending[0][0])
            self._attempt(winner, start)
        self.time_s = max(self.time_s, t_s)

    def _attempt(self, ctrl: Controller, start: float) -> None:
        _, _, rec, msg = ctrl.pending[0]
        timing = self.timing
        bits = timing.frame_bits(msg.arbitration_id, msg.data)
        rec.attempts += 1
        injected = any(a <= start < b for a, b in ctrl.tx_error_windows)
        p_err = 1.0 - (1.0 - self.bit_error_rate) ** bits.total if self.bit_error_rate else 0.0
        others = [c for c in self.controllers.values() if c is not ctrl]
        if injected or (p_err and self.rng.random() < p_err):
            k = int(self.rng.integers(1, bits.total - 3))  # error detected before the IFS
            dur = timing.time_to_bit_s(bits, k) + timing.error_frame_s()
            self.busy_s += dur
            self.error_frames += 1
            self.bus_free_at_s = start + dur
            ctrl.tec += 8
            for c in others:
                if not c.is_bus_off(start):
                    c.rec = min(c.rec + 1, 255)
            if ctrl.tec >= 256:
                self._bus_off(ctrl, start + dur)
            elif ctrl.tec >= 128:
                ctrl.suspend_until_s = self.bus_free_at_s + _SUSPEND_BITS * timing.nominal_bit_s
            return
        heapq.heappop(ctrl.pending)
        dur = timing.duration_s(bits)
        t_deliver = start + timing.delivery_offset_s(bits)
        self.busy_s += dur
        self.bus_free_at_s = start + dur
        rec.t_start_s, rec.t_delivered_s, rec.bits = start, t_deliver, bits.total
        ctrl.tec = max(ctrl.tec - 1, 0)
        if ctrl.tec >= 128 or ctrl.rec >= 128:
            ctrl.suspend_until_s = self.bus_free_at_s + _SUSPEND_BITS * timing.nominal_bit_s
        for c in others:
            if c.is_bus_off(t_deliver):
                continue
            c.rec = max(c.rec - 1, 0)
            c.rx.append(
                can.Message(
                    timestamp=t_deliver,
                    arbitration_id=msg.arbitration_id,
                    is_extended_id=False,
                    is_fd=msg.is_fd,
                    bitrate_switch=msg.is_fd,
                    data=msg.data,
                    is_rx=True,
                    channel=ctrl.name,
                )
            )

    def _bus_off(self, ctrl: Controller, t_s: float) -> None:
        ctrl.bus_off_until_s = t_s + self.bus_off_restart_s + self.timing.bus_off_recovery_s()
        ctrl.bus_off_count += 1
        self.bus_off_events.append((t_s, ctrl.name))
        LOG.warning("%s: bus-off at t = %.4f s (TEC %d)", ctrl.name, t_s, ctrl.tec)
        for _, _, rec, _ in ctrl.pending:
            rec.dropped = "bus-off"
        ctrl.pending.clear()
        ctrl.rx.clear()
        ctrl.tec = ctrl.rec = 0  # counters restart with the recovery
        ctrl.suspend_until_s = 0.0

    # ---- statistics ---------------------------------------------------------------------
    def load(self, t0_s: float = 0.0, t1_s: float | None = None) -> float:
        """Fraction of [t0, t1] the wire was busy (frames and error frames)."""
        t1 = self.time_s if t1_s is None else t1_s
        return self.busy_s / (t1 - t0_s) if t1 > t0_s else 0.0


class SimBus(can.BusABC):
    """A python-can bus whose wire is a :class:`SimMedium` (one instance per node)."""

    def __init__(self, medium: SimMedium, name: str, **kwargs):
        self.medium = medium
        self.name = name
        self.ctrl = medium.attach(name)
        self.channel_info = f"Swarmlink simulated bus, node {name}"
        self._can_protocol = can.CanProtocol.CAN_FD if medium.timing.fd else can.CanProtocol.CAN_20
        super().__init__(channel=name, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.medium.submit(self.name, msg)

    def _recv_internal(self, timeout: float | None):
        rx = self.ctrl.rx
        if rx and rx[0].timestamp <= self.medium.time_s:
            return rx.popleft(), False
        return None, False

    @property
    def state(self) -> can.BusState:
        return self.ctrl.state(self.medium.time_s)

    def shutdown(self) -> None:
        super().shutdown()
