"""A Swarmlink slave (a sub-UAV's flight controller): committed setpoints and failsafe.

The slave keeps the setpoints it receives and applies its own when the COMMIT of that
group arrives; it sends its telemetry and heartbeat at their rates.

Detection and reaction (docs/swarmlink.md, "Failure detection and reaction"; tested
in tests/test_bus_faults.py):

- lost master: no valid master frame for ``master_timeout_s`` -> FAILSAFE: holds the
  last applied setpoint, and after ``FAILSAFE_HOLD_S`` more without the master, level
  attitude at the last yaw, thrust ``failsafe_thrust_n``; back to ACTIVE on RESUME;
- EMERGENCY LAND: FAILSAFE (landing), final: an automatic RESUME is ignored, only an
  operator RESUME (arg ``RESUME_OPERATOR``) brings it back to ACTIVE;
- implausible SETPOINT (thrust beyond ``thrust_max_n``, or a step from both the
  applied and the previously received setpoint beyond ``SETPOINT_MAX_THRUST_STEP_N`` /
  ``SETPOINT_MAX_TILT_STEP_DEG``) or COMMIT (group ahead of the last accepted one by
  more than ``COMMIT_MAX_GROUP_JUMP`` within ``master_timeout_s`` of it): dropped and
  counted -- catches bit errors past the CRC on classic CAN, which has no room for a MAC;
- COMMIT without its setpoint -> holds the previous one (counted);
- frames failing decoding or authentication are dropped and counted (see
  :mod:`iap.bus.node`); error frames are counted.
"""

from __future__ import annotations

import math

import can
import numpy as np

from iap.bus.codec import (
    HEALTH_ARMED,
    HEALTH_FAILSAFE,
    HEALTH_REJECTS,
    HEALTH_SATURATED,
    Decoded,
    SwarmlinkCodec,
)
from iap.bus.dbc import BROADCAST, MASTER, Action, Command, NodeMode
from iap.bus.events import EventKind
from iap.bus.node import (
    DEFAULT_CONFIG,
    RESUME_OPERATOR,
    Measurement,
    Node,
    NodeConfig,
    seq_gap,
)
from iap.bus.secoc import SecOC

# Plausibility of a SETPOINT against the applied one and the last one received (one
# group apart: 20 ms at 50 Hz); beyond both, it is taken as corrupted and dropped.
SETPOINT_MAX_THRUST_STEP_N = 4.0  # N per group (flown: at most 3.2 N, paper-sim)
SETPOINT_MAX_TILT_STEP_DEG = 12.0  # deg per group, between the attitudes (flown: <= 9.8)
# Plausibility of a COMMIT: its group at most this far ahead of the last accepted one
# while that is less than master_timeout_s old (after that any group is accepted).
COMMIT_MAX_GROUP_JUMP = 8
# Master lost: hold the last applied setpoint this long (s) after master_timeout_s (the
# platform was in equilibrium with it; bursts and bus-offs are mostly shorter), then
# level attitude at the failsafe thrust.
FAILSAFE_HOLD_S = 0.5


class SlaveNode(Node):
    """A sub-UAV's flight controller: applies committed setpoints, reports telemetry."""

    PEER = MASTER

    def __init__(
        self,
        bus: can.BusABC,
        codec: SwarmlinkCodec,
        address: int,
        config: NodeConfig = DEFAULT_CONFIG,
        secoc: SecOC | None = None,
        events: list | None = None,
        initial_q_wxyz=(1.0, 0.0, 0.0, 0.0),
        initial_thrust_n: float = 0.0,
        failsafe_thrust_n: float = 0.0,
        mode: NodeMode = NodeMode.ACTIVE,
        telemetry_phase_s: float = 0.0,
        thrust_max_n: float = math.inf,
    ):
        super().__init__(f"sub{address + 1}", bus, codec, secoc, events)
        self.address, self.config = address, config
        self.mode = NodeMode(mode)
        self.q_wxyz = np.asarray(initial_q_wxyz, dtype=float)
        self.thrust_n = float(initial_thrust_n)
        self.failsafe_thrust_n = float(failsafe_thrust_n)
        self.applied_group = 0
        self.applied_at_s: float | None = None
        self.thrust_max_n = float(thrust_max_n)
        self.landing = False  # EMERGENCY LAND received: final unless an operator RESUME
        self._hold_last = False
        self._lost_master = False  # FAILSAFE entered on master loss (not on a command)
        self._last_rx_sp: tuple[np.ndarray, float] | None = None
        self._pending: dict[int, tuple[np.ndarray, float]] = {}
        self._last_commit: int | None = None
        self._last_commit_s = -math.inf
        self._phase_s = telemetry_phase_s
        self._last_master_s: float | None = None
        self._next_tel_s = self._next_hb_s = 0.0
        self._tel_seq = self._hb_seq = 0

    # ---- outputs ---------------------------------------------------------------------------
    def output(self) -> tuple[np.ndarray, float]:
        """The setpoint this sub-UAV's attitude loop tracks now: (q_wxyz, thrust_n)."""
        m = self.mode
        if m == NodeMode.ACTIVE:
            return self.q_wxyz, self.thrust_n
        if m == NodeMode.FAILSAFE:
            if self._hold_last:
                return self.q_wxyz, self.thrust_n
            return _level_keep_yaw(self.q_wxyz), self.failsafe_thrust_n
        return self.q_wxyz, 0.0  # STANDBY, EMERGENCY, BOOT: motors at idle

    def health(self, meas: Measurement | None) -> int:
        """Health bits of the telemetry (HEALTH_* in :mod:`iap.bus.codec`)."""
        h = 0
        if self.mode in (NodeMode.ACTIVE, NodeMode.FAILSAFE):
            h |= HEALTH_ARMED
        if self.mode == NodeMode.FAILSAFE:
            h |= HEALTH_FAILSAFE
        if meas is not None and meas.thrust_saturated:
            h |= HEALTH_SATURATED
        if self.rejects():
            h |= HEALTH_REJECTS
        return h

    # ---- step -----------------------------------------------------------------------------
    def step(self, t_s: float, meas: Measurement | None = None) -> tuple[np.ndarray, float]:
        """Receive, check the master's timeout, send telemetry and heartbeat when due;
        returns :meth:`output`."""
        if self._last_master_s is None:
            self._last_master_s = t_s
            self._next_tel_s = t_s + self._phase_s
            self._next_hb_s = t_s + self._phase_s
        if self.watch_controller(t_s):
            self._next_hb_s = t_s  # announce ourselves at once
        self.receive_all(t_s)
        self._watch_master(t_s)
        if meas is not None and t_s >= self._next_tel_s:
            self._next_tel_s = max(self._next_tel_s + 1.0 / self.config.telemetry_rate_hz, t_s)
            self._tel_seq += 1
            self._send_telemetry(t_s, meas)
        if t_s >= self._next_hb_s:
            self._next_hb_s = max(self._next_hb_s + 1.0 / self.config.heartbeat_rate_hz, t_s)
            self._hb_seq += 1
            frame = self.codec.encode(
                "HEARTBEAT_NODE",
                {
                    "mode": self.mode,
                    "health": self.health(meas),
                    "applied_group": self.applied_group % self.codec.applied_group_modulus,
                    "seq": self._hb_seq % self.codec.seq_modulus("HEARTBEAT_NODE"),
                },
                self.address,
            )
            self.send_frame(t_s, frame, "HEARTBEAT_NODE", self.address)
        return self.output()

    def _watch_master(self, t_s: float) -> None:
        silent_s = t_s - self._last_master_s
        if self.mode == NodeMode.ACTIVE and silent_s > self.config.master_timeout_s:
            self.mode = NodeMode.FAILSAFE
            self._hold_last = self._lost_master = True  # hold first: most losses are short
            self.event(t_s, EventKind.MASTER_LOST, silent_s=silent_s)
            self.event(t_s, EventKind.FAILSAFE_ENTERED)
        if (
            self._lost_master
            and self._hold_last
            and silent_s > self.config.master_timeout_s + FAILSAFE_HOLD_S
        ):
            self._hold_last = False  # the master stays away: level, failsafe thrust
            self.event(t_s, EventKind.FAILSAFE_LEVEL, silent_s=silent_s)

    def _send_telemetry(self, t_s: float, meas: Measurement) -> None:
        frames = self.codec.telemetry(
            self.address,
            meas.q_wxyz,
            meas.rate_radps,
            meas.thrust_n,
            meas.joint_angle_deg,
            self.health(meas),
            self.mode,
            self.applied_group,
            self._tel_seq,
        )
        for f, name in zip(frames, self.codec.telemetry_names, strict=True):
            self.send_frame(t_s, f, name, self.address)

    # ---- reception -------------------------------------------------------------------------
    def addressed(self, address: int, name: str) -> bool:
        return name in BROADCAST or address == self.address

    def receive(self, t_s: float, dec: Decoded) -> None:
        self._last_master_s = t_s  # any valid master frame
        self.HANDLERS[dec.name](self, t_s, dec.signals)

    def _for_me(self, s: dict) -> bool:
        return bool(int(s["node_mask"]) & (1 << self.address))

    def _on_setpoint(self, t_s: float, s: dict) -> None:
        """Keep the setpoint until the COMMIT of its group (if plausible)."""
        q = self.codec.quat_from_signals(s)
        if q is None:
            self.event(t_s, EventKind.RX_REJECTED_INVALID, message="SETPOINT", reason="quaternion")
            return
        sp = (q, float(s["thrust"]))
        why = self._implausible(sp)
        self._last_rx_sp = sp
        if why:
            self.event(t_s, EventKind.RX_REJECTED_IMPLAUSIBLE, message="SETPOINT", reason=why)
            return
        self._pending[int(s["group_seq"])] = sp

    def _implausible(self, sp: tuple[np.ndarray, float]) -> str:
        """Why a SETPOINT cannot be what the master sent ('' when plausible)."""
        q, T = sp
        if T > self.thrust_max_n + 1e-6:
            return f"thrust {T:.2f} N above {self.thrust_max_n:g} N"

        def far(ref):
            qr, Tr = ref
            ang = 2.0 * math.degrees(math.acos(min(1.0, abs(float(np.dot(q, qr))))))
            return abs(T - Tr) > SETPOINT_MAX_THRUST_STEP_N or ang > SETPOINT_MAX_TILT_STEP_DEG

        if self.mode != NodeMode.ACTIVE or self._last_rx_sp is None:
            return ""
        if far((self.q_wxyz, self.thrust_n)) and far(self._last_rx_sp):
            return f"thrust {T:.2f} N: a step from both the applied and the last received"
        return ""

    def _on_commit(self, t_s: float, s: dict) -> None:
        """Apply this sub-UAV's setpoint of the committed group (if plausible)."""
        g = int(s["group_seq"])
        mod = self.codec.commit_group_modulus
        recent = t_s - self._last_commit_s <= self.config.master_timeout_s
        if self._last_commit is not None and recent:
            if (g - self._last_commit) % mod > COMMIT_MAX_GROUP_JUMP:
                self.event(
                    t_s,
                    EventKind.RX_REJECTED_IMPLAUSIBLE,
                    message="COMMIT",
                    group=g,
                    reason=f"group {g} after {self._last_commit}",
                )
                return
        self._last_commit_s = t_s
        gap = seq_gap(self._last_commit, g, mod)
        if gap and gap < mod // 2:
            self.counts["commits_lost_by_seq"] += gap
        self._last_commit = g
        if not self._for_me(s) or self.mode != NodeMode.ACTIVE:
            return
        key = g % self.codec.setpoint_group_modulus
        if key in self._pending:
            self.q_wxyz, self.thrust_n = self._pending[key]
            self.applied_group, self.applied_at_s = g, t_s
            self.counts["groups_applied"] += 1
        else:
            self.event(t_s, EventKind.SETPOINT_MISSING, group=g, held_group=self.applied_group)
        # keep setpoints of later groups (a re-sent group and the next one can be on
        # the wire together: clearing them all would make every group late by one)
        sp_mod = self.codec.setpoint_group_modulus
        self._pending = {
            k: v for k, v in self._pending.items() if 0 < (k - key) % sp_mod < sp_mod // 2
        }

    def _on_emergency(self, t_s: float, s: dict) -> None:
        """KILL: motors to idle; LAND: failsafe descent (final); HOLD: keep the setpoint."""
        if not self._for_me(s):
            return
        action = int(s["action"])
        self.event(t_s, EventKind.EMERGENCY_RECEIVED, action=action)
        if action == Action.KILL:
            self.mode = NodeMode.EMERGENCY
        elif action in (Action.LAND, Action.HOLD):
            self.mode = NodeMode.FAILSAFE
            self._hold_last = action == Action.HOLD
            self._lost_master = False
            self.landing = self.landing or action == Action.LAND

    def _on_command(self, t_s: float, s: dict) -> None:
        """ARM, DISARM or RESUME addressed to this sub-UAV."""
        before = self.mode
        run = self.COMMANDS.get(int(s["command"]))
        if run is not None:
            run(self, t_s, int(s["arg"]))
        if self.mode != before:
            self.event(t_s, EventKind.MODE_CHANGED, mode_from=before, mode_to=self.mode)

    def _on_heartbeat(self, t_s: float, s: dict) -> None:
        """The master is alive (already noted in :meth:`receive`)."""

    HANDLERS = {
        "SETPOINT": _on_setpoint,
        "COMMIT": _on_commit,
        "EMERGENCY": _on_emergency,
        "COMMAND": _on_command,
        "HEARTBEAT_MASTER": _on_heartbeat,
    }

    # ---- commands (COMMAND ``command`` -> method, ``arg``) ----------------------------------
    def _arm(self, t_s: float, arg: int) -> None:
        if self.mode == NodeMode.STANDBY:
            self.mode = NodeMode.ACTIVE

    def _disarm(self, t_s: float, arg: int) -> None:
        self.mode = NodeMode.STANDBY

    def _resume(self, t_s: float, arg: int) -> None:
        if self.mode != NodeMode.FAILSAFE:
            return
        if self.landing and arg != RESUME_OPERATOR:
            self.event(t_s, EventKind.RESUME_IGNORED, reason="landing: only an operator RESUME")
            return
        self.mode, self.landing = NodeMode.ACTIVE, False
        self._lost_master = False

    COMMANDS = {Command.ARM: _arm, Command.DISARM: _disarm, Command.RESUME: _resume}


def _level_keep_yaw(q_wxyz: np.ndarray) -> np.ndarray:
    """Level attitude (roll = pitch = 0) with the yaw of q (NED, rotation about +z down)."""
    w, x, y, z = q_wxyz
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)])
