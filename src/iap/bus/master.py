"""The Swarmlink master (the platform's computer): setpoint groups and the failure detector.

Each group of setpoints is one SETPOINT per sub-UAV, then one COMMIT; every sub-UAV
applies its setpoint of the group when the COMMIT arrives, so all switch together.

Detection and reaction (docs/swarmlink.md, "Failure detection and reaction"; tested
in tests/test_bus_faults.py and tests/test_fault_handling.py):

- failure detector per sub-UAV, counted over telemetry periods (a period is missed
  when no frame of that sub-UAV arrived in it): HEALTHY -> SUSPECT after
  ``suspect_periods`` consecutive misses (``node_timeout_s``), SUSPECT -> HEALTHY after
  ``recover_periods`` good periods, SUSPECT -> DEAD after ``dead_periods`` consecutive
  misses (``node_dead_s``, longer than any transient tolerated: bursts, bit errors, a
  bus-off with its restarts). DEAD -> HEALTHY (re-admitted) after ``readmit_periods``
  consecutive good periods with the sub-UAV reporting ACTIVE or FAILSAFE. Loss alone
  never sends KILL (``failed_action`` is NONE by default): KILL only on an explicit
  :meth:`MasterNode.emergency` call;
- LAND sent (:meth:`MasterNode.land`): final -- no automatic RESUME to those sub-UAVs;
  only :meth:`MasterNode.operator_resume` (COMMAND RESUME, arg OPERATOR) ends it;
- lost setpoint/commit: a sub-UAV reports (telemetry/heartbeat) an applied group older
  than the one committed more than ``resend_margin_s`` ago -> its setpoint and a COMMIT
  for it alone are re-sent (once per group);
- sub-UAV in FAILSAFE while healthy -> COMMAND RESUME (at most every 0.1 s);
- own bus-off (controller state ERROR, or a refused send) -> mode HOLD, the current
  group is re-sent when the controller is back;
- frames failing decoding or authentication are dropped and counted (see
  :mod:`iap.bus.node`); sequence gaps are counted as lost frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import can
import numpy as np

from iap.bus.codec import Decoded, SwarmlinkCodec
from iap.bus.dbc import SUB_UAV, Action, Command, MasterMode, NodeMode
from iap.bus.events import EventKind
from iap.bus.node import (
    DEFAULT_CONFIG,
    RESUME_AUTOMATIC,
    RESUME_OPERATOR,
    Node,
    NodeConfig,
    seq_gap,
)
from iap.bus.secoc import SecOC

RESUME_EVERY_S = 0.1  # automatic RESUME to one sub-UAV at most this often (s)


class DetectorState(StrEnum):
    """The master's failure-detector state of one sub-UAV."""

    HEALTHY = "healthy"
    SUSPECT = "suspect"
    DEAD = "dead"


@dataclass
class SlaveView:
    """The master's view of one sub-UAV (times in s, in the nodes' clock)."""

    address: int
    last_rx_s: float = 0.0
    failed: bool = False  # detector state DEAD
    state: DetectorState = DetectorState.HEALTHY
    misses: int = 0  # consecutive telemetry periods without a frame
    goods: int = 0  # consecutive telemetry periods with one (in SUSPECT or DEAD)
    heard: bool = False  # a frame arrived in the current period
    landing: bool = False  # sent LAND: no automatic RESUME
    mode: int | None = None  # a NodeMode value as reported
    health: int = 0
    applied_group: int | None = None
    q_wxyz: np.ndarray | None = None
    rate_radps: np.ndarray | None = None
    thrust_n: float | None = None
    joint_angle_deg: float | None = None
    seq: dict = field(default_factory=dict)  # message name -> last sequence number
    resent_group: int = -1
    resume_sent_s: float = -math.inf


class MasterNode(Node):
    """The platform's computer: sends setpoint groups, watches the sub-UAVs."""

    PEER = SUB_UAV

    def __init__(
        self,
        bus: can.BusABC,
        codec: SwarmlinkCodec,
        addresses,
        config: NodeConfig = DEFAULT_CONFIG,
        secoc: SecOC | None = None,
        events: list | None = None,
        failed_action: Action = Action.NONE,
    ):
        super().__init__("master", bus, codec, secoc, events)
        self.config = config
        self.views = {a: SlaveView(a) for a in addresses}
        self.failed_action = failed_action
        self.group = 0
        self.mode = MasterMode.RUN
        self._current: dict[int, tuple[np.ndarray, float]] = {}
        self._t_commit_s = -math.inf
        self._unsent = False
        self._hb_seq = self._em_seq = self._cmd_seq = 0
        self._next_hb_s: float | None = None
        self._next_period_s = 0.0
        self._started = False

    # ---- API ---------------------------------------------------------------------------
    @property
    def failed(self) -> list[int]:
        """Sub-UAVs the detector holds DEAD now."""
        return [a for a, v in self.views.items() if v.failed]

    @property
    def suspect(self) -> list[int]:
        return [a for a, v in self.views.items() if v.state == DetectorState.SUSPECT]

    def step(self, t_s: float, setpoints: dict | None = None) -> None:
        """Receive, check timeouts, send a new group (``{address: (q_wxyz, thrust_n)}``)."""
        if not self._started:
            self._started = True
            for v in self.views.values():
                v.last_rx_s = t_s
            self._next_hb_s = t_s
            self._next_period_s = t_s + self.config.telemetry_period_s
        if self.watch_controller(t_s) and self._current:
            self._unsent = True  # the group held during bus-off goes out now
        bus_off = self._bus_state == can.BusState.ERROR
        if bus_off:
            self.mode = MasterMode.HOLD
        self.receive_all(t_s)
        while t_s >= self._next_period_s - 1e-9:
            self._next_period_s += self.config.telemetry_period_s
            if not bus_off:  # a controller that is bus-off also hears nothing
                for v in self.views.values():
                    self._detect(t_s, v)
            for v in self.views.values():
                v.heard = False
        if setpoints is not None:
            self._current = dict(setpoints)
            self.group += 1
            if bus_off:
                self._unsent = True
            else:
                self._send_group(t_s, self._current.keys())
        elif self._unsent and self._current and not bus_off:
            self.event(t_s, EventKind.GROUP_RESENT, group=self.group)
            self._send_group(t_s, self._current.keys())
        if bus_off:
            return
        if t_s >= self._next_hb_s:
            self._next_hb_s = max(self._next_hb_s + 1.0 / self.config.heartbeat_rate_hz, t_s)
            self._hb_seq += 1
            self.send_frame(
                t_s,
                self.codec.encode(
                    "HEARTBEAT_MASTER",
                    {
                        "mode": self.mode,
                        "seq": self._hb_seq % self.codec.seq_modulus("HEARTBEAT_MASTER"),
                    },
                ),
                "HEARTBEAT_MASTER",
                0,
            )

    def mark_failed(
        self, t_s: float, address: int, reason: str, silent_s: float | None = None
    ) -> None:
        """The detector's DEAD (or a caller's verdict): no KILL unless ``failed_action``."""
        v = self.views[address]
        if v.failed:
            return
        v.failed, v.state, v.goods = True, DetectorState.DEAD, 0
        self.event(t_s, EventKind.NODE_FAILED, address=address, reason=reason, silent_s=silent_s)
        if self.failed_action != Action.NONE:
            self.emergency(t_s, self.failed_action, [address])

    def land(self, t_s: float, addresses) -> bool:
        """EMERGENCY LAND: final for those sub-UAVs (no automatic RESUME)."""
        addresses = list(addresses)
        for a in addresses:
            self.views[a].landing = True
        return self.emergency(t_s, Action.LAND, addresses)

    def operator_resume(self, t_s: float, addresses=None) -> None:
        """An operator's RESUME: the only way out of a LAND."""
        for a in self.views if addresses is None else addresses:
            self.views[a].landing = False
            self.event(t_s, EventKind.RESUME_SENT, address=a, operator=True)
            self.command(t_s, a, Command.RESUME, RESUME_OPERATOR)

    def emergency(self, t_s: float, action: Action, addresses) -> bool:
        """EMERGENCY ``action`` to the sub-UAVs at ``addresses`` (one broadcast frame)."""
        self._em_seq += 1
        mask = sum(1 << a for a in addresses)
        frame = self.codec.encode(
            "EMERGENCY",
            {
                "action": action,
                "node_mask": mask,
                "seq": self._em_seq % self.codec.seq_modulus("EMERGENCY"),
            },
        )
        self.event(t_s, EventKind.EMERGENCY_SENT, action=Action(action), mask=mask)
        return self.send_frame(t_s, frame, "EMERGENCY", 0)

    def command(self, t_s: float, address: int, command: Command, arg: int = 0) -> bool:
        """COMMAND ``command`` (``arg``: see RESUME_*) to the sub-UAV at ``address``."""
        self._cmd_seq += 1
        frame = self.codec.encode(
            "COMMAND",
            {
                "command": command,
                "arg": arg,
                "seq": self._cmd_seq % self.codec.seq_modulus("COMMAND"),
            },
            address,
        )
        self.counts[f"command_{command.name.lower()}"] += 1
        return self.send_frame(t_s, frame, "COMMAND", address)

    # ---- sending -----------------------------------------------------------------------
    def _on_tx_failed(self, t_s: float, err: Exception) -> None:
        if self.mode != MasterMode.HOLD:
            self.event(t_s, EventKind.TX_REFUSED, reason=str(err))
        self.mode = MasterMode.HOLD
        self._unsent = True

    def _send_group(self, t_s: float, addresses) -> None:
        # every sub-UAV, DEAD ones too: an excluded one gets the allocation's zero thrust
        # (so it matches the model if it still listens), one that cannot be excluded
        # keeps flying the allocation (it may only have lost its transmitter)
        live = list(addresses)
        ok = True
        for a in live:
            q, T = self._current[a]
            ok &= self.send_frame(t_s, self.codec.setpoint(a, q, T, self.group), "SETPOINT", a)
        mask = sum(1 << a for a in live)
        ok &= self.send_frame(t_s, self.codec.commit(self.group, mask), "COMMIT", 0)
        if ok:
            self._t_commit_s = t_s
            self._unsent = False
            if self.mode == MasterMode.HOLD:
                self.event(t_s, EventKind.TX_RECOVERED)
                self.mode = MasterMode.RUN

    def _resend(self, t_s: float, v: SlaveView) -> None:
        q, T = self._current[v.address]
        v.resent_group = self.group
        self.event(t_s, EventKind.SETPOINT_RESENT, address=v.address, group=self.group)
        self.send_frame(
            t_s, self.codec.setpoint(v.address, q, T, self.group), "SETPOINT", v.address
        )
        self.send_frame(t_s, self.codec.commit(self.group, 1 << v.address), "COMMIT", 0)

    # ---- reception ---------------------------------------------------------------------
    def addressed(self, address: int, name: str) -> bool:
        return address in self.views

    def receive(self, t_s: float, dec: Decoded) -> None:
        v = self.views[dec.address]
        v.last_rx_s = t_s
        v.heard = True
        s = dec.signals
        gap = seq_gap(v.seq.get(dec.name), int(s["seq"]), self.codec.seq_modulus(dec.name))
        if gap:
            self.counts["rx_lost_by_seq"] += gap
        v.seq[dec.name] = int(s["seq"])
        self.HANDLERS[dec.name](self, t_s, v, dec)

    def _on_attitude(self, t_s: float, v: SlaveView, dec: Decoded) -> bool:
        """Attitude and thrust; False (and dropped) when the quaternion is implausible."""
        q = self.codec.quat_from_signals(dec.signals)
        if q is None:
            self.event(
                t_s,
                EventKind.RX_REJECTED_INVALID,
                message=dec.name,
                frame_address=dec.address,
                reason="quaternion",
            )
            return False
        v.q_wxyz, v.thrust_n = q, float(dec.signals["thrust"])
        return True

    def _on_aux(self, t_s: float, v: SlaveView, dec: Decoded) -> None:
        """Rates and joint angle, then the status."""
        s = dec.signals
        v.rate_radps = np.array([s["rate_x"], s["rate_y"], s["rate_z"]])
        v.joint_angle_deg = float(s["joint_angle"])
        self._on_status(t_s, v, dec)

    def _on_telemetry(self, t_s: float, v: SlaveView, dec: Decoded) -> None:
        """CAN FD: everything in one frame."""
        if self._on_attitude(t_s, v, dec):
            self._on_aux(t_s, v, dec)

    def _on_status(self, t_s: float, v: SlaveView, dec: Decoded) -> None:
        """Mode, health and applied group, and the reaction to them."""
        s = dec.signals
        v.mode, v.health = int(s["mode"]), int(s["health"])
        v.applied_group = int(s["applied_group"])
        self._react(t_s, v)

    HANDLERS = {
        "TELEMETRY_ATT": _on_attitude,
        "TELEMETRY_AUX": _on_aux,
        "TELEMETRY": _on_telemetry,
        "HEARTBEAT_NODE": _on_status,
    }

    # ---- detection and reaction ----------------------------------------------------------
    def _detect(self, t_s: float, v: SlaveView) -> None:
        """One telemetry period of the failure detector for ``v`` (see the module doc)."""
        c = self.config
        if v.heard:
            v.misses = 0
            v.goods += 1
            if v.state == DetectorState.SUSPECT and v.goods >= c.recover_periods:
                v.state, v.goods = DetectorState.HEALTHY, 0
                self.event(t_s, EventKind.NODE_RECOVERED, address=v.address)
            elif (
                v.state == DetectorState.DEAD
                and v.goods >= c.readmit_periods
                and v.mode in (NodeMode.ACTIVE, NodeMode.FAILSAFE)
            ):
                v.state, v.failed, v.goods = DetectorState.HEALTHY, False, 0
                self.event(
                    t_s, EventKind.NODE_READMITTED, address=v.address, periods=c.readmit_periods
                )
            return
        v.goods = 0
        v.misses += 1
        silent_s = t_s - v.last_rx_s
        if v.state == DetectorState.HEALTHY and v.misses >= c.suspect_periods:
            v.state = DetectorState.SUSPECT
            self.event(t_s, EventKind.NODE_SUSPECT, address=v.address, silent_s=silent_s)
        elif v.state == DetectorState.SUSPECT and v.misses >= c.dead_periods:
            self.mark_failed(t_s, v.address, f"silent for {silent_s:.4f} s", silent_s)

    def _react(self, t_s: float, v: SlaveView) -> None:
        if v.failed:
            return
        if v.mode == NodeMode.FAILSAFE and v.landing:
            return  # LAND is final: no automatic RESUME
        if v.mode == NodeMode.FAILSAFE and self.mode == MasterMode.RUN:
            if t_s - v.resume_sent_s >= RESUME_EVERY_S:
                v.resume_sent_s = t_s
                self.event(t_s, EventKind.RESUME_SENT, address=v.address)
                self.command(t_s, v.address, Command.RESUME, RESUME_AUTOMATIC)
            return
        lagging = v.applied_group != self.group % self.codec.applied_group_modulus
        if (
            lagging
            and v.mode == NodeMode.ACTIVE
            and v.address in self._current
            and v.resent_group != self.group
            and t_s - self._t_commit_s > self.config.resend_margin_s
        ):
            self._resend(t_s, v)
