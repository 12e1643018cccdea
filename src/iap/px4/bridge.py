"""Each sub-UAV's setpoint to its PX4 over MAVLink 2; ATTITUDE and HEARTBEAT back.

One MAVLink connection per sub-UAV (its own port or serial line). Every call of
:meth:`Px4Bridge.send` writes, on every link, one SET_ATTITUDE_TARGET (#82):

- ``time_boot_ms``: ms since the bridge started (monotonic clock, wraps at 2^32);
- ``target_system`` / ``target_component``: the PX4's system id and 1 (autopilot);
- ``type_mask`` = 7: body roll, pitch and yaw rates ignored -- attitude and thrust only;
- ``q`` = (w, x, y, z) of the commanded R_i (world NED from body FRD, w >= 0) -- the
  allocation's attitude command (eq. 7), no frame conversion (iap.px4.frames);
- ``body_*_rate`` = 0 (ignored by the mask);
- ``thrust`` = the commanded T_i through the sub-UAV's :class:`ThrustMap`.

A HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID) goes out on every link
once per ``heartbeat_period_s``. Incoming messages are drained without blocking after
each send: HEARTBEAT and ATTITUDE from the link's PX4 (its system id and component)
update the link's stats; anything else from it is counted, anything from another
system or component is counted as foreign. A link is healthy while its PX4's last
HEARTBEAT is younger than ``heartbeat_timeout_s`` (wall clock); each healthy -> silent
transition counts as one heartbeat loss. The attitude tracking error is the angle
between the attitude an ATTITUDE message reports and the last command sent on that
link (so it includes the PX4's tracking lag and the link's latency).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from iap.px4.frames import matrix_from_euler_321, mavlink_q_from_matrix
from iap.px4.mavlink import Px4Error, Signing, drain, mavlink2, open_link, signing_counts
from iap.px4.thrust_map import ThrustMap
from iap.so3 import attitude_error_angle_rad

TYPE_MASK_ATTITUDE_AND_THRUST = (
    mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)
PX4_COMPONENT_ID = mavlink2.MAV_COMP_ID_AUTOPILOT1
BRIDGE_SOURCE_SYSTEM = 200  # the IAP's on-board computer as a MAVLink system (assumed)
BRIDGE_SOURCE_COMPONENT = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER
PX4_MAIN_MODE_OFFBOARD = 6  # PX4_CUSTOM_MAIN_MODE_OFFBOARD, bits 16-23 of custom_mode
_HAS_THRUST_BODY = "thrust_body" in mavlink2.MAVLink_set_attitude_target_message.fieldnames


@dataclass(frozen=True)
class LinkSpec:
    """Where one sub-UAV's PX4 is: link address and MAVLink ids."""

    url: str
    target_system: int
    target_component: int = PX4_COMPONENT_ID


@dataclass
class LinkStats:
    """What happened on one link (counts of messages; errors in deg)."""

    url: str
    target_system: int
    setpoints_sent: int = 0
    heartbeats_sent: int = 0
    thrust_clipped: int = 0  # setpoints whose thrust was outside the sub-UAV's range
    attitude_received: int = 0
    heartbeat_received: int = 0
    other_received: int = 0  # other messages from the PX4
    foreign_received: int = 0  # from another system or component
    bad_frames: int = 0  # BAD_DATA: bad CRC, or a signature rejected
    heartbeat_losses: int = 0
    attitude_error_mean_deg: float | None = None
    attitude_error_max_deg: float | None = None
    attitude_error_last_deg: float | None = None
    px4_armed: bool | None = None  # from the PX4's last HEARTBEAT
    px4_offboard: bool | None = None
    healthy: bool = False
    signing: dict = field(default_factory=dict)
    _err_sum_deg: float = 0.0
    _err_count: int = 0

    def record_error(self, err_deg: float) -> None:
        err_deg = float(err_deg)
        self._err_sum_deg += err_deg
        self._err_count += 1
        self.attitude_error_last_deg = err_deg
        self.attitude_error_max_deg = max(self.attitude_error_max_deg or 0.0, err_deg)
        self.attitude_error_mean_deg = self._err_sum_deg / self._err_count

    def as_dict(self) -> dict:
        d = asdict(self)
        del d["_err_sum_deg"], d["_err_count"]
        return d


class SubUavLink:
    """The MAVLink connection to one sub-UAV's PX4."""

    def __init__(
        self,
        spec: LinkSpec,
        thrust_map: ThrustMap,
        *,
        source_system: int = BRIDGE_SOURCE_SYSTEM,
        source_component: int = BRIDGE_SOURCE_COMPONENT,
        signing: Signing | None = None,
        link_id: int = 0,
        heartbeat_timeout_s: float = 3.0,
        field_name: str = "links",
        tlog: Path | str | None = None,
    ):
        for name, value in (
            ("target system", spec.target_system),
            ("target component", spec.target_component),
        ):
            if not 1 <= value <= 255:
                raise Px4Error(name, "an integer in 1..255", value)
        self.spec = spec
        self.thrust_map = thrust_map
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.conn = open_link(
            spec.url, source_system, source_component, signing, link_id, field_name, tlog=tlog
        )
        self.stats = LinkStats(url=spec.url, target_system=spec.target_system)
        self.last_R_cmd: np.ndarray | None = None
        self.last_heartbeat_s: float | None = None
        self.last_sent: dict | None = None  # fields of the last SET_ATTITUDE_TARGET

    def send_setpoint(self, R_world_body: np.ndarray, thrust_n: float, time_boot_ms: int) -> dict:
        """One SET_ATTITUDE_TARGET for attitude R (world from body) and thrust (N)."""
        thrust = float(self.thrust_map.normalised(thrust_n))
        if not (self.thrust_map.thrust_min_n <= thrust_n <= self.thrust_map.thrust_max_n):
            self.stats.thrust_clipped += 1
        fields = dict(
            time_boot_ms=int(time_boot_ms) & 0xFFFFFFFF,
            target_system=self.spec.target_system,
            target_component=self.spec.target_component,
            type_mask=TYPE_MASK_ATTITUDE_AND_THRUST,
            q=mavlink_q_from_matrix(R_world_body),
            body_roll_rate=0.0,
            body_pitch_rate=0.0,
            body_yaw_rate=0.0,
            thrust=thrust,
        )
        if _HAS_THRUST_BODY:  # newer dialects: the same thrust as a body FRD vector
            fields["thrust_body"] = list(ThrustMap.thrust_body(thrust))
        self.conn.mav.send(mavlink2.MAVLink_set_attitude_target_message(**fields))
        self.stats.setpoints_sent += 1
        self.last_R_cmd = np.array(R_world_body, dtype=float)
        self.last_sent = fields
        return fields

    def send_heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(
            mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
            mavlink2.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink2.MAV_STATE_ACTIVE,
        )
        self.stats.heartbeats_sent += 1

    def poll(self, now_s: float) -> None:
        """Read every waiting message and update health (``now_s``: monotonic clock)."""
        st = self.stats
        for msg in drain(self.conn):
            kind = msg.get_type()
            if kind == "BAD_DATA":
                st.bad_frames += 1
                continue
            if (msg.get_srcSystem(), msg.get_srcComponent()) != (
                self.spec.target_system,
                self.spec.target_component,
            ):
                st.foreign_received += 1
            elif kind == "HEARTBEAT":
                st.heartbeat_received += 1
                self.last_heartbeat_s = now_s
                st.px4_armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
                st.px4_offboard = (
                    bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
                    and ((msg.custom_mode >> 16) & 0xFF) == PX4_MAIN_MODE_OFFBOARD
                )
            elif kind == "ATTITUDE":
                st.attitude_received += 1
                if self.last_R_cmd is not None:
                    R_rep = matrix_from_euler_321(msg.roll, msg.pitch, msg.yaw)
                    st.record_error(np.degrees(attitude_error_angle_rad(R_rep, self.last_R_cmd)))
            else:
                st.other_received += 1
        alive = (
            self.last_heartbeat_s is not None
            and now_s - self.last_heartbeat_s <= self.heartbeat_timeout_s
        )
        if st.healthy and not alive:
            st.heartbeat_losses += 1
        st.healthy = alive
        st.signing = signing_counts(self.conn)

    def close(self) -> None:
        self.conn.close()


class Px4Bridge:
    """All sub-UAV links: mirrors (R_i, T_i) to the PX4s and reads them back."""

    def __init__(
        self,
        links: Sequence[LinkSpec],
        thrust_maps: Sequence[ThrustMap],
        *,
        signing: Sequence[Signing | None] | None = None,
        source_system: int = BRIDGE_SOURCE_SYSTEM,
        source_component: int = BRIDGE_SOURCE_COMPONENT,
        heartbeat_period_s: float = 1.0,
        heartbeat_timeout_s: float = 3.0,
        tlog_dir: Path | str | None = None,
    ):
        """``tlog_dir``: write each link's packets to ``tlog_dir/link-<i>.tlog``."""
        if len(thrust_maps) != len(links):
            raise Px4Error("thrust maps", f"one per link ({len(links)})", len(thrust_maps))
        signing = list(signing) if signing is not None else [None] * len(links)
        if len(signing) != len(links):
            raise Px4Error("signing_key", f"1 or {len(links)} keys (one per link)", len(signing))
        if heartbeat_timeout_s <= 0 or heartbeat_period_s <= 0:
            raise Px4Error(
                "heartbeat period/timeout",
                "positive seconds",
                (heartbeat_period_s, heartbeat_timeout_s),
            )
        self.heartbeat_period_s = heartbeat_period_s
        self._t0 = time.monotonic()
        self._next_heartbeat_s = self._t0
        self.links: list[SubUavLink] = []
        try:
            for i, (spec, tm, sg) in enumerate(zip(links, thrust_maps, signing, strict=True)):
                self.links.append(
                    SubUavLink(
                        spec,
                        tm,
                        source_system=source_system,
                        source_component=source_component,
                        signing=sg,
                        link_id=i,
                        heartbeat_timeout_s=heartbeat_timeout_s,
                        field_name=f"links[{i}]",
                        tlog=None if tlog_dir is None else Path(tlog_dir) / f"link-{i}.tlog",
                    )
                )
        except Exception:
            self.close()
            raise
        self._heartbeat_if_due(self._t0)  # also gives a udpout socket its local port

    @property
    def n(self) -> int:
        return len(self.links)

    def time_boot_ms(self, now_s: float | None = None) -> int:
        now_s = time.monotonic() if now_s is None else now_s
        return int((now_s - self._t0) * 1000.0)

    def send(self, R_cmd: np.ndarray, thrust_n: np.ndarray) -> None:
        """One SET_ATTITUDE_TARGET per link ((n, 3, 3) attitudes, (n,) thrusts in N)."""
        R_cmd = np.asarray(R_cmd, dtype=float)
        thrust_n = np.asarray(thrust_n, dtype=float)
        if R_cmd.shape != (self.n, 3, 3) or thrust_n.shape != (self.n,):
            raise Px4Error(
                "setpoints",
                f"R (n, 3, 3) and T (n,) with n = {self.n} links",
                f"{R_cmd.shape} and {thrust_n.shape}",
            )
        now = time.monotonic()
        ms = self.time_boot_ms(now)
        for link, R, T in zip(self.links, R_cmd, thrust_n, strict=True):
            link.send_setpoint(R, float(T), ms)
        self._heartbeat_if_due(now)
        self.poll(now)

    def on_setpoints(self, t_s: float, R_cmd: np.ndarray, thrust_n: np.ndarray) -> None:
        """A :data:`iap.sim.link.SetpointMirror`: mirror each outer step's setpoints
        (``MirroredLink(sim.link, bridge.on_setpoints)``)."""
        self.send(R_cmd, thrust_n)

    def poll(self, now_s: float | None = None) -> None:
        now_s = time.monotonic() if now_s is None else now_s
        self._heartbeat_if_due(now_s)
        for link in self.links:
            link.poll(now_s)

    def wait_for_heartbeats(self, timeout_s: float) -> bool:
        """Poll until every link has heard its PX4's HEARTBEAT, or the timeout passes."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.poll()
            if all(link.stats.healthy for link in self.links):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)

    def stats(self) -> list[dict]:
        return [link.stats.as_dict() for link in self.links]

    def close(self) -> None:
        for link in self.links:
            link.close()

    def __enter__(self) -> Px4Bridge:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _heartbeat_if_due(self, now_s: float) -> None:
        if now_s >= self._next_heartbeat_s:
            for link in self.links:
                link.send_heartbeat()
            self._next_heartbeat_s = now_s + self.heartbeat_period_s
