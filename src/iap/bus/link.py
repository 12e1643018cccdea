"""The Swarmlink bus inside the simulation loop.

With a ``[bus]`` table, what the allocation commands no longer reaches the sub-UAVs
directly: at every loop instant (the inner period, 4 ms by default)

1. the bus model (:class:`~iap.bus.medium.SimMedium`) runs up to now;
2. each sub-UAV's slave node takes the frames delivered so far, applies the setpoint
   group whose COMMIT arrived, and sends its telemetry (attitude, rates, thrust, joint
   angle, health, computed from the plant state) when due;
3. the master node takes the telemetry, checks timeouts, and -- when a setpoint group
   is due -- sends the latest allocation: one SETPOINT per sub-UAV and a COMMIT;
4. each sub-UAV's attitude loop and thrust track what its slave applied: the group
   committed last before this instant, quantised exactly as the DBC scales it.

The frames sent at an instant are delivered a fraction of a millisecond later, so the
sub-UAVs apply a group at the next loop instant (one inner period after the ideal
link).

Reaction to a sub-UAV the master's detector holds DEAD (docs/swarmlink.md, "Failure
detection and reaction"): the same path as a detected motor fault,
:class:`iap.faults.reconfigure.Reconfiguration` -- excluded from the allocation and the
controller rebuilt when the rest keep rank(B) = 6 AND can hold hover
(:func:`~iap.faults.reconfigure.remaining_can_hover`), otherwise a controlled descent
(level, at ``descent_speed_mps``, NED +z, from where the platform is; final:
re-admission does not end it). A DEAD sub-UAV that the detector re-admits is put back
(:meth:`iap.faults.reconfigure.Reconfiguration.readmit`).
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.spatial.transform import Rotation

from iap.allocation.min_norm import MinNormAllocator
from iap.bus.codec import SwarmlinkCodec
from iap.bus.events import REJECTIONS, EventKind
from iap.bus.faults import FaultSpec, FaultyBus
from iap.bus.master import MasterNode
from iap.bus.medium import SimBus, SimMedium
from iap.bus.node import Measurement, NodeConfig
from iap.bus.secoc import BROADCAST_KEY, SecOC
from iap.bus.slave import SlaveNode
from iap.bus.timing import BusTiming
from iap.errors import ScenarioError
from iap.faults.reconfigure import (  # noqa: F401  (HOVER_*: imported from here by tests)
    HOVER_THRUST_MARGIN,
    HOVER_TORQUE_PROBE_NM,
    Reconfiguration,
    remaining_can_hover,
)

LOG = logging.getLogger("iap.bus")
MAX_EVENTS_IN_SUMMARY = 200


_K = EventKind
#: events that detect a fault (a "faults" entry's "detected_at_s" is the first of them)
DETECTIONS = frozenset(
    {
        _K.NODE_SUSPECT,
        _K.NODE_FAILED,
        _K.MASTER_LOST,
        _K.BUS_OFF,
        _K.SETPOINT_RESENT,
        _K.SETPOINT_MISSING,
        _K.RX_ERROR_FRAME,
        _K.TX_REFUSED,
        *REJECTIONS,
    }
)
#: the loop's reactions, named in a "faults" entry with their time
REACTIONS = (_K.SUB_UAV_EXCLUDED, _K.SUB_UAV_READMITTED, _K.CONTROLLED_DESCENT)


def percentiles(x) -> dict:
    """p50 / p99 / max / mean / count of a sample (None when empty)."""
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return {"p50": None, "p99": None, "max": None, "mean": None, "n": 0}
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "mean": float(a.mean()),
        "n": int(a.size),
    }


def node_config(cfg) -> NodeConfig:
    return NodeConfig(
        telemetry_rate_hz=cfg.telemetry_rate_hz,
        heartbeat_rate_hz=cfg.heartbeat_rate_hz,
        node_timeout_s=cfg.node_timeout_s,
        master_timeout_s=cfg.master_timeout_s,
        resend_margin_s=cfg.resend_margin_s,
        node_dead_s=cfg.node_dead_s,
        recover_periods=cfg.node_recover_periods,
        readmit_periods=cfg.node_readmit_periods,
    )


def bus_timing(cfg) -> BusTiming:
    return BusTiming(cfg.kind == "fd", float(cfg.nominal_bitrate_bps), float(cfg.data_bitrate_bps))


class BusLink:
    """Master and n slaves on one simulated bus, stepped by the simulation loop."""

    def __init__(
        self, cfg, model, step_s: float, seed: int = 0, allocator=None, reconfiguration=None
    ):
        """``allocator``: the loop's allocator, from which failed sub-UAVs are excluded
        (default: a minimum-norm one); ``reconfiguration``: the loop's reaction to a
        failed sub-UAV (default: one over ``allocator`` with no controller to rebuild)."""
        if 1.0 / cfg.setpoint_rate_hz < step_s - 1e-12:
            raise ScenarioError(
                "bus.setpoint_rate_hz",
                f"at most the loop's instant rate {1.0 / step_s:g} Hz",
                cfg.setpoint_rate_hz,
            )
        self.cfg, self.model, self.n = cfg, model, model.n
        self.step_s = step_s
        self.timing = bus_timing(cfg)
        f = cfg.faults
        self.medium = SimMedium(self.timing, f.bit_error_rate, seed, f.bus_off_restart_s)
        self.codec = SwarmlinkCodec(cfg.kind == "fd")
        self.node_config = node_config(cfg)
        self.allocator = allocator if allocator is not None else MinNormAllocator(model)
        self.events: list = []
        self._seed = seed
        self.master: MasterNode | None = None
        self.slaves: list[SlaveNode] = []
        self._next_group_s = 0.0
        self._release_s: dict[int, float] = {}
        self._applied_latency_s: list[float] = []
        self._last_applied = np.zeros(self.n, dtype=int)
        self._handled_failed: set[int] = set()
        self.excluded_sub_uavs: list[int] = []
        self.readmitted_sub_uavs: list[int] = []
        self.exclusion_impossible = False
        self.reconfiguration = reconfiguration or Reconfiguration(
            model, self.allocator, None, cfg.descent_speed_mps
        )
        self.t_s = 0.0
        self._thrust_cmd_n = self._R_cmd = None  # the allocation's latest (command())

    @property
    def descent(self) -> dict | None:
        """The controlled descent, once commanded (by this bus or a motor fault)."""
        return self.reconfiguration.descent

    # ---- construction on the first step (slaves start at the trim setpoints) -------------
    def _faulty(self, name: str, spec: FaultSpec, k: int) -> FaultyBus:
        return FaultyBus(
            SimBus(self.medium, name),
            spec,
            lambda: self.medium.time_s,
            seed=self._seed * 1000 + k + 1,
        )

    def _secoc(self, owners):
        a = self.cfg.auth
        if not a.enabled:
            return None
        return SecOC.for_node(bytes.fromhex(a.secret_hex), owners, a.algorithm, a.mac_bytes)

    def _build(self, t_s: float, meas: list[Measurement], thrust_now_n) -> None:
        f = self.cfg.faults
        base = {
            "rx_loss_probability": f.rx_loss_probability,
            "burst_enter_probability": f.burst_enter_probability,
            "burst_exit_probability": f.burst_exit_probability,
            "rx_corrupt_probability": f.rx_corrupt_probability,
        }
        m_spec = FaultSpec(**base, silent_from_s=f.master_silent_from_s)
        self.buses = [self._faulty("master", m_spec, 0)]
        self.master = MasterNode(
            self.buses[0],
            self.codec,
            range(self.n),
            self.node_config,
            self._secoc([BROADCAST_KEY, *map(str, range(self.n))]),
            self.events,
        )
        hover_share_n = self.model.hover_thrust_total_n / self.n
        for i in range(self.n):
            silent = f.silent_from_s if f.silent_sub_uav == i + 1 else None
            bus = self._faulty(f"sub{i + 1}", FaultSpec(**base, silent_from_s=silent), i + 1)
            self.buses.append(bus)
            self.slaves.append(
                SlaveNode(
                    bus,
                    self.codec,
                    i,
                    self.node_config,
                    self._secoc([BROADCAST_KEY, str(i)]),
                    self.events,
                    initial_q_wxyz=meas[i].q_wxyz,
                    initial_thrust_n=float(thrust_now_n[i]),
                    failsafe_thrust_n=self.cfg.failsafe_thrust_fraction * hover_share_n,
                    telemetry_phase_s=i / (self.n * self.cfg.telemetry_rate_hz),
                    thrust_max_n=float(self.model.thrust_max_n[i]),
                )
            )
        if f.bus_off_node is not None:
            name = "master" if f.bus_off_node == "master" else f"sub{f.bus_off_node}"
            self.medium.inject_tx_errors(name, f.bus_off_at_s, f.bus_off_at_s + f.bus_off_fault_s)
        self._next_group_s = t_s

    # ---- the loop's interface (iap.sim.link.SetpointLink) -----------------------------------
    def command(self, t_s: float, thrust_n, R_cmd) -> None:
        """The allocation's latest setpoints (thrust (n,) N, R (n, 3, 3)): what the master
        sends when a setpoint group is next due."""
        self._thrust_cmd_n, self._R_cmd = thrust_n, R_cmd

    def deliver(self, t_s: float, plant, state):
        """:meth:`step` with the latest setpoints and the telemetry of ``state``
        (:meth:`measure`): what each sub-UAV applies, (thrust (n,) N, R (n, 3, 3))."""
        meas = self.measure(plant, state, self._thrust_cmd_n)
        return self.step(t_s, self._thrust_cmd_n, self._R_cmd, meas)

    @staticmethod
    def measure(plant, state, thrust_cmd_n) -> list[Measurement]:
        """Each sub-UAV's telemetry from the plant state."""
        n = plant.n
        _, _, _, w_sub, T = plant.unpack(state.x)
        q_xyzw = Rotation.from_matrix(state.R[1:]).as_quat()
        joint_deg = np.degrees(plant.joint_angles_rad(state))
        m = plant.model
        sat = (thrust_cmd_n > m.thrust_max_n) | (thrust_cmd_n < m.thrust_min_n)
        return [
            Measurement(
                np.array([q_xyzw[i, 3], q_xyzw[i, 0], q_xyzw[i, 1], q_xyzw[i, 2]]),
                w_sub[i].copy(),
                float(T[i]),
                float(joint_deg[i]),
                bool(sat[i]),
            )
            for i in range(n)
        ]

    def step(self, t_s: float, thrust_cmd_n, R_cmd, meas: list[Measurement]):
        """Run the bus to t_s; return what each sub-UAV applies: (thrust (n,), R (n,3,3))."""
        if self.master is None:
            self._build(t_s, meas, [m.thrust_n for m in meas])
        self.t_s = t_s
        self.medium.advance_to(t_s)
        outs = [s.step(t_s, meas[i]) for i, s in enumerate(self.slaves)]
        for i, s in enumerate(self.slaves):
            if s.applied_group != self._last_applied[i] and s.applied_group in self._release_s:
                self._applied_latency_s.append(t_s - self._release_s[s.applied_group])
            self._last_applied[i] = s.applied_group
        setpoints = None
        if t_s >= self._next_group_s - 1e-9:
            self._next_group_s += 1.0 / self.cfg.setpoint_rate_hz
            q_xyzw = Rotation.from_matrix(R_cmd).as_quat()
            setpoints = {
                i: (np.array([q_xyzw[i, 3], *q_xyzw[i, :3]]), float(thrust_cmd_n[i]))
                for i in range(self.n)
            }
        self.master.step(t_s, setpoints)
        if setpoints is not None:
            mod = self.codec.commit_group_modulus
            self._release_s[self.master.group % mod] = t_s
        self._react_to_failures(t_s)
        thrust = np.array([o[1] for o in outs])
        q = np.array([o[0] for o in outs])
        R = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
        return thrust, R

    def _react_to_failures(self, t_s: float) -> None:
        rc = self.reconfiguration
        for a in list(self._handled_failed):
            if a not in self.master.failed:  # re-admitted by the detector
                self._handled_failed.discard(a)
                if rc.readmit(a):
                    self.readmitted_sub_uavs.append(a + 1)
                    self.master.event(t_s, EventKind.SUB_UAV_READMITTED, address=a)
        for a in self.master.failed:
            if a in self._handled_failed:
                continue
            self._handled_failed.add(a)
            if rc.descent is not None:
                continue  # already descending: final
            if self.cfg.exclude_failed:
                r = rc.sub_uav_failed(t_s, a, "dead on the bus")
            else:
                r = rc.descend(t_s, a, "exclude_failed = false")
            if r["reaction"] == "excluded":
                self.excluded_sub_uavs.append(a + 1)
                self.master.event(t_s, EventKind.SUB_UAV_EXCLUDED, address=a, reason=r["detail"])
                continue
            self.exclusion_impossible = True
            self.master.event(t_s, EventKind.CONTROLLED_DESCENT, address=a, reason=r["detail"])

    def finish(self, duration_s: float | None = None) -> dict:
        """End of the run: close the node buses and return :meth:`summary`."""
        out = self.summary(duration_s)
        for b in getattr(self, "buses", []):
            b.shutdown()
        return out

    # ---- results ---------------------------------------------------------------------------
    def fault_records(self) -> list[dict]:
        """What was injected, when it was detected and what the reaction was, one entry
        per injected fault (summary.json "faults")."""
        f = self.cfg.faults
        out = []

        if f.silent_sub_uav is not None:
            out.append(
                self._record(
                    f"silent from {f.silent_from_s:g} s", f.silent_sub_uav, f.silent_from_s
                )
            )
        if f.bus_off_node is not None:
            node = f.bus_off_node if f.bus_off_node == "master" else int(f.bus_off_node)
            out.append(
                self._record(
                    f"transceiver fault (bus-off) at {f.bus_off_at_s:g} s for "
                    f"{f.bus_off_fault_s:g} s",
                    node,
                    f.bus_off_at_s,
                )
            )
        if f.burst_enter_probability > 0:
            out.append(
                self._record(
                    f"burst loss at every receiver (enter {f.burst_enter_probability:g}, exit "
                    f"{f.burst_exit_probability:g} per frame)",
                    "all",
                    0.0,
                )
            )
        if f.rx_loss_probability > 0:
            out.append(
                self._record(f"random loss {f.rx_loss_probability:g} at every receiver", "all", 0.0)
            )
        if f.rx_corrupt_probability > 0:
            out.append(
                self._record(
                    f"corruption past the CRC {f.rx_corrupt_probability:g} at every receiver",
                    "all",
                    0.0,
                )
            )
        if f.bit_error_rate > 0:
            out.append(self._record(f"bit errors (rate {f.bit_error_rate:g})", "all", 0.0))
        if f.master_silent_from_s is not None:
            out.append(
                self._record(
                    f"master silent from {f.master_silent_from_s:g} s",
                    "master",
                    f.master_silent_from_s,
                )
            )
        return out

    def _record(self, injected: str, node, t_from: float) -> dict:
        """One "faults" entry; ``node``: a sub-UAV number, "master" or "all"."""
        names = (
            {"master", *(f"sub{i + 1}" for i in range(self.n))}
            if node == "all"
            else {"master" if node == "master" else f"sub{node}"}
        )
        addr = None if not isinstance(node, int) else node - 1

        def about(e):  # an event of (or, at the master, about) this fault's node
            if e.t_s < t_from - 1e-9:
                return False
            if e.node in names and (e.node != "master" or addr is None):
                return True
            return addr is not None and e.node == "master" and e.address == addr

        ev = [e for e in self.events if about(e)]
        det = [e for e in ev if e.kind in DETECTIONS]
        kinds = [e.kind for e in ev]
        dead = [e for e in ev if e.kind == _K.NODE_FAILED]
        parts = []
        if dead:
            parts.append(f"dead at {dead[0].t_s:.3f} s")
        for e in ev:
            if e.kind in REACTIONS:
                parts.append(f"{e.kind.value.replace('_', ' ')} at {e.t_s:.3f} s")
        if self.descent is not None and node == "all" and _K.CONTROLLED_DESCENT not in kinds:
            parts.append(f"controlled descent at {self.descent['t_s']:.3f} s")
        tally = [
            (kinds.count(_K.NODE_SUSPECT), "suspect"),
            (kinds.count(_K.NODE_RECOVERED), "recovered"),
            (kinds.count(_K.FAILSAFE_ENTERED), "failsafe"),
            (kinds.count(_K.RESUME_SENT), "resume"),
            (kinds.count(_K.SETPOINT_RESENT), "re-send"),
            (sum(k in REJECTIONS for k in kinds), "dropped frame"),
            (kinds.count(_K.BUS_OFF), "bus-off"),
        ]
        counted = ", ".join(f"{k} {w}" for k, w in tally if k)
        if not dead and not parts:
            parts.append("transient, tolerated" + (f": {counted}" if counted else ""))
        elif counted:
            parts.append(counted)
        if _K.EMERGENCY_RECEIVED in kinds:
            parts.append("emergency received")
        return {
            "injected": injected,
            "node": node,
            "detected_at_s": det[0].t_s if det else None,
            "reaction": "; ".join(parts),
        }

    def commit_latencies_s(self) -> np.ndarray:
        commit_id = self.codec.frame_id("COMMIT")
        return np.array(
            [
                r.t_delivered_s - r.t_queued_s
                for r in self.medium.records
                if r.arbitration_id == commit_id and r.t_delivered_s is not None
            ]
        )

    def summary(self, duration_s: float | None = None) -> dict:
        med = self.medium
        t_end = self.t_s if duration_s is None else duration_s
        delivered = sum(r.t_delivered_s is not None for r in med.records)
        dropped = sum(r.dropped is not None for r in med.records)
        nodes = [self.master, *self.slaves] if self.master else []
        counts = {nd.name: dict(sorted(nd.counts.items())) for nd in nodes}
        injected = {b.inner.name: dict(b.counts) for b in getattr(self, "buses", []) if b.counts}
        return {
            "kind": self.cfg.kind,
            "nominal_bitrate_bps": self.cfg.nominal_bitrate_bps,
            "data_bitrate_bps": self.cfg.data_bitrate_bps if self.cfg.kind == "fd" else None,
            "auth": self.cfg.auth.enabled,
            "setpoint_rate_hz": self.cfg.setpoint_rate_hz,
            "telemetry_rate_hz": self.cfg.telemetry_rate_hz,
            "load": med.busy_s / t_end if t_end > 0 else None,
            "frames_queued": len(med.records),
            "frames_delivered": delivered,
            "frames_dropped_bus_off": dropped,
            "error_frames": med.error_frames,
            "bus_off_events": [{"t_s": t, "node": nd} for t, nd in med.bus_off_events],
            "setpoint_latency_s": percentiles(self.commit_latencies_s()),
            "applied_latency_s": percentiles(self._applied_latency_s),
            "failed_sub_uavs": [a + 1 for a in (self.master.failed if self.master else [])],
            "excluded_sub_uavs": list(self.excluded_sub_uavs),
            "readmitted_sub_uavs": list(self.readmitted_sub_uavs),
            "exclusion_impossible": self.exclusion_impossible,
            "descent": self.reconfiguration.descent_summary(),
            "faults": self.fault_records(),
            "counts": counts,
            "faults_injected": injected,
            "events_total": len(self.events),
            "events": [e.as_dict() for e in self.events[:MAX_EVENTS_IN_SUMMARY]],
        }
