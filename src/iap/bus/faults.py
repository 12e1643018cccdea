"""Fault injection between a node and its bus, for any python-can bus.

:class:`FaultyBus` wraps a node's bus (``virtual``, :class:`~iap.bus.medium.SimBus`,
even ``socketcan`` in a bench test) and injects, in the wrapped node's view:

- frame loss on reception: independent (probability p) or in bursts (Gilbert-Elliott:
  a good and a bad state, loss in the bad state; mean burst length 1 / p_exit frames);
- payload corruption that the CAN CRC does not catch (a flipped bit delivered to the
  application, e.g. from a faulty gateway or memory) -- the codec's plausibility
  checks or the MAC must catch it;
- CRC-detected corruption: the receiver sees an error frame (``is_error_frame``) before
  the retransmitted frame, as on a real bus;
- a silent node: from a given time nothing it sends reaches the wire;
- bus-off, emulated for buses without fault confinement (``virtual``): during a window
  ``send`` raises ``CanOperationError``, nothing is received and the state is
  ``BusState.ERROR``; the physical bus-off of :class:`~iap.bus.medium.SimMedium` comes
  from transmit errors instead.

Every injected event is counted in :attr:`FaultyBus.counts`.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np


@dataclass(frozen=True)
class FaultSpec:
    """Faults seen by one node (times in the node's clock, seconds)."""

    rx_loss_probability: float = 0.0
    burst_enter_probability: float = 0.0  # good -> bad per received frame
    burst_exit_probability: float = 1.0  # bad -> good per received frame
    rx_corrupt_probability: float = 0.0  # corruption that passes the CRC
    rx_crc_error_probability: float = 0.0  # corruption caught by the CRC (error frame)
    silent_from_s: float | None = None
    bus_off_from_s: float | None = None
    bus_off_duration_s: float = 0.0


class FaultyBus(can.BusABC):
    """A python-can bus that injects the faults of a :class:`FaultSpec` into another."""

    def __init__(
        self,
        inner: can.BusABC,
        spec: FaultSpec,
        clock: Callable[[], float],
        seed: int = 0,
        **kwargs,
    ):
        self.inner, self.spec, self.clock = inner, spec, clock
        self.rng = np.random.default_rng(seed)
        self.counts: Counter = Counter()
        self._burst_bad = False
        self._pending_error_frame: can.Message | None = None
        self.channel_info = f"faults on {getattr(inner, 'channel_info', inner)}"
        self._can_protocol = inner.protocol
        super().__init__(channel=getattr(inner, "channel", None), **kwargs)

    def _bus_off(self) -> bool:
        s = self.spec
        if s.bus_off_from_s is None:
            return False
        t = self.clock()
        return s.bus_off_from_s <= t < s.bus_off_from_s + s.bus_off_duration_s

    def _silent(self) -> bool:
        return self.spec.silent_from_s is not None and self.clock() >= self.spec.silent_from_s

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._bus_off():
            self.counts["tx_refused_bus_off"] += 1
            raise can.CanOperationError("controller is bus-off (injected)")
        if self._silent():
            self.counts["tx_silenced"] += 1
            return
        self.inner.send(msg, timeout)

    def _lost(self) -> bool:
        s = self.spec
        if s.burst_enter_probability > 0.0:
            if self._burst_bad:
                if self.rng.random() < s.burst_exit_probability:
                    self._burst_bad = False
            elif self.rng.random() < s.burst_enter_probability:
                self._burst_bad = True
            if self._burst_bad:
                self.counts["rx_lost_burst"] += 1
                return True
        if s.rx_loss_probability > 0.0 and self.rng.random() < s.rx_loss_probability:
            self.counts["rx_lost"] += 1
            return True
        return False

    def _recv_internal(self, timeout: float | None):
        if self._pending_error_frame is not None:
            msg, self._pending_error_frame = self._pending_error_frame, None
            return msg, True
        msg = self.inner.recv(timeout=0)
        if msg is None:
            return None, False
        if self._bus_off():
            self.counts["rx_dropped_bus_off"] += 1
            return None, False
        if self._lost():
            return None, False
        s = self.spec
        if s.rx_crc_error_probability > 0.0 and self.rng.random() < s.rx_crc_error_probability:
            # the receiver flags the error; the sender retransmits, the copy arrives next
            self.counts["rx_crc_error"] += 1
            self._pending_error_frame = msg
            return can.Message(timestamp=msg.timestamp, is_error_frame=True, is_rx=True), True
        if s.rx_corrupt_probability > 0.0 and self.rng.random() < s.rx_corrupt_probability:
            data = bytearray(msg.data)
            if data:
                bit = int(self.rng.integers(0, 8 * len(data)))
                data[bit // 8] ^= 1 << (bit % 8)
                self.counts["rx_corrupted"] += 1
            msg = can.Message(
                timestamp=msg.timestamp,
                arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id,
                is_fd=msg.is_fd,
                bitrate_switch=msg.bitrate_switch,
                data=bytes(data),
                is_rx=True,
            )
        return msg, False

    @property
    def state(self) -> can.BusState:
        if self._bus_off():
            return can.BusState.ERROR
        return self.inner.state

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()
