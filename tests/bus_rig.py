"""A Swarmlink master and n slaves on a python-can ``virtual`` bus, stepped in simulated time."""

from __future__ import annotations

import itertools

import can
import numpy as np

from iap.bus.codec import SwarmlinkCodec
from iap.bus.events import BusEvent, EventKind
from iap.bus.faults import FaultSpec, FaultyBus
from iap.bus.master import MasterNode
from iap.bus.node import Measurement, NodeConfig
from iap.bus.secoc import SecOC
from iap.bus.slave import SlaveNode

TICK_S = 0.004  # the sub-UAVs' loop instant (250 Hz), as in the simulator
SECRET = bytes(range(16))
_channels = itertools.count()


def virtual_bus(channel: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)


class Rig:
    """Everything on one virtual channel; ``faults`` maps 'master' / 'sub1'.. to FaultSpec."""

    def __init__(
        self,
        n=3,
        fd=False,
        auth=False,
        faults=None,
        config=None,
        setpoint_period_s=0.02,
        seed=0,
        algorithm="aes-cmac",
    ):
        self.t = 0.0
        self.n, self.fd = n, fd
        config = config or NodeConfig()
        self.channel = f"swarmlink-test-{next(_channels)}"
        self.codec = SwarmlinkCodec(fd)
        self.setpoint_period_s = setpoint_period_s
        faults = faults or {}
        self.buses = []

        def bus(name, k):
            b = FaultyBus(
                virtual_bus(self.channel),
                faults.get(name, FaultSpec()),
                lambda: self.t,
                seed=seed * 100 + k,
            )
            self.buses.append(b)
            return b

        def secoc(owners):
            return SecOC.for_node(SECRET, owners, algorithm) if auth else None

        self.events = []
        self.master = MasterNode(
            bus("master", 0),
            self.codec,
            range(n),
            config,
            secoc(["master", *map(str, range(n))]),
            self.events,
        )
        self.slaves = [
            SlaveNode(
                bus(f"sub{i + 1}", i + 1),
                self.codec,
                i,
                config,
                secoc(["master", str(i)]),
                self.events,
                initial_thrust_n=10.0,
                failsafe_thrust_n=9.5,
                telemetry_phase_s=i * 0.004,
            )
            for i in range(n)
        ]
        self.sent: dict[int, dict] = {}  # group -> {address: (q, T)}
        self.release_s: dict[int, float] = {}
        self._next_group_s = 0.0
        self.outputs: list[tuple[float, list]] = []

    def setpoints(self, k: int) -> dict:
        """Distinct, plausible setpoints for group k."""
        out = {}
        for a in range(self.n):
            ang = 0.05 * np.sin(0.3 * k + a)
            q = np.array([np.cos(ang / 2), np.sin(ang / 2), 0.0, 0.0])
            out[a] = (q, 10.0 + 0.01 * (k % 500) + a)
        return out

    def measurement(self) -> Measurement:
        return Measurement(np.array([1.0, 0, 0, 0]), np.zeros(3), 10.0, 5.0)

    def step(self):
        outs = [s.step(self.t, self.measurement()) for s in self.slaves]
        sp = None
        if self.t >= self._next_group_s - 1e-9:
            self._next_group_s += self.setpoint_period_s
            sp = self.setpoints(self.master.group + 1)
        self.master.step(self.t, sp)
        if sp is not None:
            self.sent[self.master.group] = sp
            self.release_s[self.master.group] = self.t
        self.outputs.append((self.t, outs))
        self.t = round(self.t + TICK_S, 9)

    def run_until(self, t_end_s: float, each=None):
        while self.t <= t_end_s + 1e-9:
            self.step()
            if each is not None:
                each(self)

    def first_event(self, kind: EventKind, node=None) -> BusEvent | None:
        for e in self.events:
            if e.kind == kind and (node is None or e.node == node):
                return e
        return None

    def events_of(self, kind: EventKind, node=None) -> list[BusEvent]:
        return [e for e in self.events if e.kind == kind and (node is None or e.node == node)]

    def close(self):
        for b in self.buses:
            b.shutdown()
