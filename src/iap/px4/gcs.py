"""Targets from outside: a ground station sets the platform's target over MAVLink.

The platform appears on the ground-station link as one MAVLink system (``system_id``,
component 1) that sends HEARTBEAT once a second and answers like a vehicle
(:mod:`iap.px4.vehicle_protocol`: COMMAND_ACK for every command, PING replies,
AUTOPILOT_VERSION on request, OFFBOARD mode on request). It accepts, when addressed to
it (or to system 0 = broadcast):

- SET_POSITION_TARGET_LOCAL_NED (#84): the MP centre's target position, world NED, in
  ``MAV_FRAME_LOCAL_NED`` (absolute) or ``MAV_FRAME_LOCAL_OFFSET_NED`` (an offset from
  the current target); axes whose ``X/Y/Z_IGNORE`` bit is set keep their value. Unless
  ``YAW_IGNORE`` is set, ``yaw`` sets the target's heading (3-2-1 yaw) and keeps its
  tilt. Velocity, acceleration and yaw-rate fields are not used.
- SET_ATTITUDE_TARGET (#82) with ``target_system`` = the platform: ``q`` (w, x, y, z,
  world NED from body FRD) sets the whole target attitude; rates and thrust are not
  used; ``ATTITUDE_IGNORE`` makes it a no-op. Attitudes tilted beyond
  ``limits.tilt_max_deg`` are rejected.
- MANUAL_CONTROL (#69): sticks that move the target (the interface nodes of the paper),
  mapped by :class:`StickMap`, integrated over simulated time each outer step.
Every accepted message is answered with POSITION_TARGET_LOCAL_NED and ATTITUDE_TARGET
(the target now in force); a rejected one with a STATUSTEXT saying why. The first
accepted target also puts the HEARTBEAT's mode to OFFBOARD (the platform now follows
the ground station), as an accepted MAV_CMD_DO_SET_MODE does.

Until the first accepted message the scenario's own reference passes through
unchanged; from then on the ground-station target replaces it. Targets are of the MP
centre, like the scenario's ``[target]``; the reference handed to the controller is of
the system's centre of mass, p0 = p_MP + R_d w_c (docs/conventions.md).
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from iap.px4.frames import (
    euler_321_from_matrix,
    heading_matrix,
    matrix_from_euler_321,
    matrix_from_mavlink_q,
    mavlink_q_from_matrix,
    with_yaw,
)
from iap.px4.mavlink import Px4Error, Signing, bound_port, drain, mavlink2, open_link
from iap.px4.vehicle_protocol import VehicleProtocol
from iap.reference import Reference
from iap.so3 import tilt_rad

INT16_INVALID = 32767  # MANUAL_CONTROL: "INT16_MAX indicates that this axis is invalid"
TARGET_MESSAGES = ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET", "MANUAL_CONTROL")
_POS_IGNORE = (
    mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE,
    mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE,
    mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE,
)
POSITION_ONLY_MASK = (  # POSITION_TARGET_LOCAL_NED: position and yaw only
    mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
ATTITUDE_ONLY_MASK = (  # ATTITUDE_TARGET: the quaternion only
    mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
)


@dataclass(frozen=True)
class StickMap:
    """MANUAL_CONTROL -> commands that move the target.

    Each axis is read as a = raw / 1000 clipped to [-1, 1] (INT16_MAX = invalid = 0),
    then shaped by the deadband d: a' = sign(a) max(0, |a| - d) / (1 - d), so full
    stick is still 1. Axes (signs as PX4 and QGroundControl use them):
    - x (forward +) and y (right +): horizontal velocity in the target's heading frame;
    - z, throttle, in [0, 1000] with 500 = centre (as QGroundControl sends it): climb
      for z > 500, i.e. NED velocity -(2 z / 1000 - 1) speed_max;
    - r: yaw rate, r > 0 turns the nose right (positive NED yaw; the MAVLink text calls
      r > 0 counter-clockwise, PX4 and QGroundControl use it as yaw right);
    - s (pitch-only axis, valid when bit 0 of enabled_extensions is set): pitch rate,
      s > 0 nose up; t (roll-only axis, bit 1): roll rate, t > 0 right side down.
    The velocity is (a'_x, a'_y, -a'_z) speed_max_mps, its norm capped at speed_max_mps;
    rates are a' times the yaw or tilt rate limit, integrated on the target's 3-2-1
    Euler angles; a roll/pitch step that would tilt the target beyond tilt_max_rad is
    not taken. Sticks count as centred once no MANUAL_CONTROL came for ``timeout_s``
    (wall clock), as a failsafe against a lost link.
    """

    speed_max_mps: float  # full stick (scenario limits.speed_max_mps)
    tilt_max_rad: float  # scenario limits.tilt_max_deg
    yaw_rate_max_radps: float = math.radians(30.0)  # assumed, not in the paper
    tilt_rate_max_radps: float = math.radians(15.0)  # assumed, not in the paper
    deadband: float = 0.05  # fraction of full stick
    timeout_s: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.deadband < 1.0:
            raise Px4Error("stick_deadband", "a fraction in [0, 1)", self.deadband)
        for name, v in (
            ("speed_max_mps", self.speed_max_mps),
            ("tilt_max_rad", self.tilt_max_rad),
            ("yaw_rate_max_deg", self.yaw_rate_max_radps),
            ("tilt_rate_max_deg", self.tilt_rate_max_radps),
            ("stick_timeout", self.timeout_s),
        ):
            if not (math.isfinite(v) and v > 0.0):
                raise Px4Error(name, "a positive number", v)

    def axis(self, raw: int) -> float:
        """A stick axis in [-1, 1] after the deadband (INT16_MAX reads as centred)."""
        if raw == INT16_INVALID:
            return 0.0
        return self._shape(float(np.clip(raw / 1000.0, -1.0, 1.0)))

    def throttle(self, raw: int) -> float:
        """The throttle axis z in [0, 1000], centre 500, as a climb command in [-1, 1]."""
        if raw == INT16_INVALID:
            return 0.0
        return self._shape(float(np.clip(raw / 1000.0, 0.0, 1.0)) * 2.0 - 1.0)

    def _shape(self, a: float) -> float:
        d = self.deadband
        return math.copysign(max(0.0, abs(a) - d) / (1.0 - d), a)

    def commands(self, sticks: np.ndarray, yaw_rad: float) -> tuple[np.ndarray, np.ndarray]:
        """(velocity world NED in m/s, Euler rates (roll, pitch, yaw) in rad/s).

        ``sticks`` = (forward, right, climb, yaw, pitch, roll), each in [-1, 1].
        """
        fwd, right, climb, yaw, pitch, roll = sticks
        v_heading = self.speed_max_mps * np.array([fwd, right, -climb])
        speed = float(np.linalg.norm(v_heading))
        if speed > self.speed_max_mps:
            v_heading *= self.speed_max_mps / speed
        rates = np.array(
            [
                roll * self.tilt_rate_max_radps,
                pitch * self.tilt_rate_max_radps,
                yaw * self.yaw_rate_max_radps,
            ]
        )
        return heading_matrix(yaw_rad) @ v_heading, rates

    def sticks_of(self, msg) -> np.ndarray:
        """(forward, right, climb, yaw, pitch, roll) of a MANUAL_CONTROL message."""
        ext = int(getattr(msg, "enabled_extensions", 0) or 0)
        pitch = self.axis(msg.s) if ext & 1 else 0.0
        roll = self.axis(msg.t) if ext & 2 else 0.0
        return np.array(
            [
                self.axis(msg.x),
                self.axis(msg.y),
                self.throttle(msg.z),
                self.axis(msg.r),
                pitch,
                roll,
            ]
        )


class GcsTargetSource:
    """A :class:`iap.reference.TargetOverride` fed by a MAVLink GCS (the ``target`` of
    :meth:`iap.sim.loop.Simulation.run`, which wraps the scenario's reference with it:
    :class:`iap.reference.Overridden`, whose preview extrapolates this target with its
    velocity)."""

    def __init__(
        self,
        url: str,
        com_in_mp_m: np.ndarray,
        stick_map: StickMap,
        *,
        system_id: int = 1,
        component_id: int = mavlink2.MAV_COMP_ID_AUTOPILOT1,
        signing: Signing | None = None,
        heartbeat_period_s: float = 1.0,
        tlog: Path | str | None = None,
    ):
        self.system_id, self.component_id = system_id, component_id
        self.com_in_mp_m = np.asarray(com_in_mp_m, dtype=float)
        self.sticks_map = stick_map
        self.heartbeat_period_s = heartbeat_period_s
        self.conn = open_link(url, system_id, component_id, signing, 0, "gcs", tlog=tlog)
        self.vehicle = VehicleProtocol(
            self.conn, system_id, component_id, on_mode_change=self._heartbeat_at_once
        )
        self.p_mp_m: np.ndarray | None = None  # the target in force (None: scenario's)
        self.R_target: np.ndarray | None = None
        self.v_mps = np.zeros(3)
        self._sticks = np.zeros(6)
        self._sticks_wall_s = -math.inf
        self._t_last_s: float | None = None
        self._t0 = time.monotonic()
        self._next_heartbeat_s = self._t0
        self._heard_peer = False
        self.counts = {
            "position_targets": 0,
            "attitude_targets": 0,
            "manual_controls": 0,
            "heartbeats_received": 0,
        }
        self.rejected: dict[str, int] = {}
        self.history: list[tuple] = []  # (t_s, p_mp xyz, q wxyz, v xyz) while in force
        self._heartbeat_if_due(self._t0)

    @classmethod
    def for_simulation(cls, sim, url: str, **stick_options) -> GcsTargetSource:
        """Bound to a :class:`iap.sim.loop.Simulation`: its w_c and the scenario's limits.

        ``stick_options``: StickMap fields (yaw_rate_max_radps, deadband, ...) and the
        constructor's keywords (system_id, signing, ...).
        """
        stick_fields = set(StickMap.__dataclass_fields__) - {"speed_max_mps", "tilt_max_rad"}
        sticks = {k: stick_options.pop(k) for k in list(stick_options) if k in stick_fields}
        lim = sim.scenario.limits
        stick_map = StickMap(lim.speed_max_mps, math.radians(lim.tilt_max_deg), **sticks)
        return cls(url, sim.model.com_in_mp_m, stick_map, **stick_options)

    @property
    def port(self) -> int:
        return bound_port(self.conn)

    @property
    def active(self) -> bool:
        """True once a ground-station target has replaced the scenario's."""
        return self.p_mp_m is not None

    # ---- the TargetOverride the simulation loop calls (once per outer step) ----------------
    def reference(self, t_s: float, ref: Reference) -> Reference:
        """The reference for this outer step: the GCS target once one came, else ``ref``."""
        now = time.monotonic()
        msgs = drain(self.conn)
        for msg in msgs:
            self._handle(msg, ref, now)
        if msgs and not self._heard_peer:  # a udpin link can answer only from now on
            self._heard_peer = True
            self._next_heartbeat_s = now
        self._heartbeat_if_due(now)
        dt = 0.0 if self._t_last_s is None else max(0.0, t_s - self._t_last_s)
        self._t_last_s = t_s
        sticks = self._sticks if now - self._sticks_wall_s <= self.sticks_map.timeout_s else None
        self.v_mps = np.zeros(3)
        if self.active and sticks is not None and np.any(sticks):
            self._integrate_sticks(sticks, dt)
        if not self.active:
            return ref
        self.history.append((t_s, *self.p_mp_m, *mavlink_q_from_matrix(self.R_target), *self.v_mps))
        return Reference(
            p_m=self.p_mp_m + self.R_target @ self.com_in_mp_m,
            R=self.R_target.copy(),
            v_mps=self.v_mps.copy(),
        )

    def _integrate_sticks(self, sticks: np.ndarray, dt: float) -> None:
        roll, pitch, yaw = euler_321_from_matrix(self.R_target)
        v_world, rates = self.sticks_map.commands(sticks, yaw)
        self.v_mps = v_world
        self.p_mp_m = self.p_mp_m + v_world * dt
        roll_new, pitch_new = roll + rates[0] * dt, pitch + rates[1] * dt
        R_new = matrix_from_euler_321(roll_new, pitch_new, yaw + rates[2] * dt)
        if tilt_rad(R_new) > self.sticks_map.tilt_max_rad + 1e-9:  # hold the tilt, still yaw
            R_new = matrix_from_euler_321(roll, pitch, yaw + rates[2] * dt)
        self.R_target = R_new

    # ---- incoming messages -------------------------------------------------------------
    def _handle(self, msg, ref: Reference, now: float) -> None:
        kind = msg.get_type()
        if kind not in TARGET_MESSAGES:
            if kind == "BAD_DATA":
                self._reject("bad_frame_or_signature", None)
            elif kind == "HEARTBEAT":
                self.counts["heartbeats_received"] += 1
            elif not self.vehicle.handle(msg):  # commands, pings, requests
                self.vehicle.count_unsupported(kind)
            return
        target = msg.target if kind == "MANUAL_CONTROL" else msg.target_system
        if target not in (0, self.system_id):
            self._reject("not_for_this_system", None)
            return
        was_active = self.active
        if not was_active:  # start from the reference in force
            self.R_target = np.array(ref.R, dtype=float)
            self.p_mp_m = np.asarray(ref.p_m, dtype=float) - self.R_target @ self.com_in_mp_m
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            ok = self._position_target(msg)
        elif kind == "SET_ATTITUDE_TARGET":
            ok = self._attitude_target(msg)
        else:
            self._sticks = self.sticks_map.sticks_of(msg)
            self._sticks_wall_s = now
            self.counts["manual_controls"] += 1
            ok = True
        if ok:
            self.vehicle.enter_offboard()  # the platform now follows the ground station
            self._echo(now)
        elif not was_active:  # a rejected message does not take over
            self.p_mp_m = self.R_target = None

    def _position_target(self, msg) -> bool:
        values = np.array([msg.x, msg.y, msg.z, msg.yaw], dtype=float)
        mask = int(msg.type_mask)
        use_axis = [not mask & bit for bit in _POS_IGNORE]
        use_yaw = not mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
        if not (any(use_axis) or use_yaw):
            return self._reject("nothing_to_set", "all of x, y, z and yaw ignored")
        used = values[[*(i for i in range(3) if use_axis[i]), *([3] if use_yaw else [])]]
        if not np.all(np.isfinite(used)):
            return self._reject("non_finite", "non-finite position or yaw")
        frame = int(msg.coordinate_frame)
        if frame == mavlink2.MAV_FRAME_LOCAL_NED:
            base = np.zeros(3)
        elif frame == mavlink2.MAV_FRAME_LOCAL_OFFSET_NED:
            base = self.p_mp_m.copy()
        else:
            return self._reject("frame", f"coordinate_frame {frame} (use 1 or 7)")
        p = self.p_mp_m.copy()
        for i in range(3):
            if use_axis[i]:
                p[i] = base[i] + values[i]
        self.p_mp_m = p
        if use_yaw:
            self.R_target = with_yaw(self.R_target, float(values[3]))
        self.counts["position_targets"] += 1
        return True

    def _attitude_target(self, msg) -> bool:
        if msg.type_mask & mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            return self._reject("attitude_ignored", "ATTITUDE_IGNORE set")
        q = np.array(msg.q, dtype=float)
        if not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1.0) > 1e-3:
            return self._reject("quaternion", f"|q| = {np.linalg.norm(q):.4g}, expected 1")
        R = matrix_from_mavlink_q(q)
        tilt = tilt_rad(R)
        if tilt > self.sticks_map.tilt_max_rad:
            return self._reject(
                "tilt",
                f"tilt {math.degrees(tilt):.1f} deg > "
                f"{math.degrees(self.sticks_map.tilt_max_rad):.1f}",
            )
        self.R_target = R
        self.counts["attitude_targets"] += 1
        return True

    def _reject(self, reason: str, text: str | None) -> bool:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        if text:
            msg = f"iap: target rejected: {text}"[:50]
            self.conn.mav.statustext_send(mavlink2.MAV_SEVERITY_WARNING, msg.encode())
        return False

    # ---- outgoing ----------------------------------------------------------------------
    def _echo(self, now: float) -> None:
        ms = int((now - self._t0) * 1000.0) & 0xFFFFFFFF
        _, _, yaw = euler_321_from_matrix(self.R_target)
        x, y, z = (float(c) for c in self.p_mp_m)
        self.conn.mav.position_target_local_ned_send(
            ms,
            mavlink2.MAV_FRAME_LOCAL_NED,
            POSITION_ONLY_MASK,
            x,
            y,
            z,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            yaw,
            0.0,
        )
        self.conn.mav.attitude_target_send(
            ms, ATTITUDE_ONLY_MASK, mavlink_q_from_matrix(self.R_target), 0.0, 0.0, 0.0, 0.0
        )

    def _heartbeat_if_due(self, now: float) -> None:
        if now >= self._next_heartbeat_s:
            self.vehicle.send_heartbeat()  # PX4 custom mode: AUTO/MISSION or OFFBOARD
            self._next_heartbeat_s = now + self.heartbeat_period_s

    def _heartbeat_at_once(self) -> None:
        """A mode change shows in a HEARTBEAT sent right after this read of the link."""
        self._next_heartbeat_s = -math.inf

    # ---- results -----------------------------------------------------------------------
    def summary(self) -> dict:
        return {
            "active": self.active,
            **self.counts,
            "rejected": dict(self.rejected),
            "vehicle": self.vehicle.summary(),
            "final_target_position_m": None if self.p_mp_m is None else self.p_mp_m.tolist(),
            "final_target_q_wxyz": None
            if self.R_target is None
            else mavlink_q_from_matrix(self.R_target),
        }

    def write_history_csv(self, path: Path) -> None:
        """The ground-station target at each outer step while it was in force."""
        cols = [
            "t_s",
            "pd_x_m",
            "pd_y_m",
            "pd_z_m",
            "qd_w",
            "qd_x",
            "qd_y",
            "qd_z",
            "vd_x_mps",
            "vd_y_mps",
            "vd_z_mps",
        ]
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(cols)
            w.writerows([[f"{v:.9g}" for v in row] for row in self.history])

    def close(self) -> None:
        self.conn.close()
