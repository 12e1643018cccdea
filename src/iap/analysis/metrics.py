"""summary.json: the run's result as numbers (keys are a contract, see the README)."""

from __future__ import annotations

import math

import numpy as np

from iap.analysis.attitude import attitude_error_deg
from iap.model.wrench_set import WrenchBounds
from iap.scenario.schema import scenario_warnings
from iap.so3 import matrix_from_quat_wxyz

SETTLE_POSITION_M = 0.1  # settling band on position error
SETTLE_ATTITUDE_DEG = 2.0  # settling band on attitude error
# "converged" also needs the platform at rest at the end: its speed relative to the
# target's below REST_SPEED_MPS and (constant targets) its angular rate below
# REST_RATE_DEG_S, so a platform falling through the band is never converged.
REST_SPEED_MPS = 0.1
REST_RATE_DEG_S = 5.0
# "lost_control": the MP tilts beyond LOST_CONTROL_TILT_FACTOR x limits.tilt_max_deg
# (at most LOST_CONTROL_TILT_CAP_DEG; a start tilted further only counts if the tilt
# grows beyond the start's), or it falls (NED z velocity > LOST_CONTROL_FALL_SPEED_MPS)
# while the target is not below it.
LOST_CONTROL_TILT_FACTOR = 2.0
LOST_CONTROL_TILT_CAP_DEG = 90.0
LOST_CONTROL_FALL_SPEED_MPS = 2.0
# "landed": a controlled descent was commanded (a bus fault the rest of the sub-UAVs
# cannot fly through, docs/swarmlink.md) and it stayed controlled from then to the end:
# tilt within LOST_CONTROL_TILT_FACTOR x limits.tilt_max_deg and the descent (NED z
# velocity) within the stated descent speed + LANDED_SPEED_MARGIN_MPS. The simulator has
# no ground, so this is "landing under control", not a touchdown.
LANDED_SPEED_MARGIN_MPS = 0.5
#: Every status a run can end with (summary.json "status").
STATUSES = (
    "converged",
    "not_converged",
    "landed",
    "lost_control",
    "diverged",
    "error",
    "interrupted",
)


def trajectory_attitude_error_deg(traj: dict[str, np.ndarray]) -> np.ndarray:
    """Geodesic angle between q and qd for every row (deg)."""
    q = np.stack([traj[c] for c in ("q_w", "q_x", "q_y", "q_z")], axis=1)
    qd = np.stack([traj[c] for c in ("qd_w", "qd_x", "qd_y", "qd_z")], axis=1)
    return attitude_error_deg(q, qd)


def position_error_m(traj: dict[str, np.ndarray]) -> np.ndarray:
    p = np.stack([traj[f"p_{a}_m"] for a in "xyz"], axis=1)
    pd = np.stack([traj[f"pd_{a}_m"] for a in "xyz"], axis=1)
    return np.linalg.norm(p - pd, axis=1)


def settling_time_s(t: np.ndarray, pos_err: np.ndarray, att_err: np.ndarray) -> float | None:
    """First time after which both errors stay inside their bands to the end."""
    inside = (pos_err <= SETTLE_POSITION_M) & (att_err <= SETTLE_ATTITUDE_DEG)
    if len(inside) == 0 or not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return float(t[0] if len(outside) == 0 else t[outside[-1] + 1])


def tracking_errors(sc, t: np.ndarray, pos_err: np.ndarray, att_err: np.ndarray) -> dict:
    """RMS and peak errors against a moving target, after its ramp-in (None if constant)."""
    keys = ("tracking_rms_position_m", "tracking_rms_attitude_deg", "tracking_max_position_m")
    traj = sc.target.trajectory
    window = t >= (traj.ramp_s if traj is not None else 0.0)
    if traj is None or not window.any():
        return dict.fromkeys(keys)
    p, a = pos_err[window], att_err[window]
    return dict(
        zip(
            keys,
            (float(np.sqrt(np.mean(p**2))), float(np.sqrt(np.mean(a**2))), float(p.max())),
            strict=True,
        )
    )


def tilt_deg(traj: dict[str, np.ndarray]) -> np.ndarray:
    """Angle between the MP's z axis and the world's (deg) for every row."""
    qw, qx, qy, qz = (traj[c] for c in ("q_w", "q_x", "q_y", "q_z"))
    r33 = 1.0 - 2.0 * (qx**2 + qy**2)  # R[2, 2] of a unit quaternion
    return np.degrees(np.arccos(np.clip(r33, -1.0, 1.0)))


def lost_control(sc, traj: dict[str, np.ndarray]) -> str | None:
    """Why the run lost control (first occurrence), or None; see LOST_CONTROL_*."""
    t = traj["t_s"]
    if len(t) == 0:
        return None
    bound = min(LOST_CONTROL_TILT_FACTOR * sc.limits.tilt_max_deg, LOST_CONTROL_TILT_CAP_DEG)
    tilt = tilt_deg(traj)
    over = np.flatnonzero(tilt > max(bound, tilt[0] + 1e-6))
    fall = traj["v_z_mps"] > LOST_CONTROL_FALL_SPEED_MPS
    falling = np.flatnonzero(fall & (traj["pd_z_m"] <= traj["p_z_m"]))
    first_tilt = over[0] if len(over) else None
    first_fall = falling[0] if len(falling) else None
    if first_tilt is not None and (first_fall is None or first_tilt <= first_fall):
        j = first_tilt
        return (
            f"lost control at t = {t[j]:.3f} s: the MP tilted {tilt[j]:.1f} deg, beyond "
            f"{bound:g} deg ({LOST_CONTROL_TILT_FACTOR:g} x limits.tilt_max_deg, at most "
            f"{LOST_CONTROL_TILT_CAP_DEG:g})"
        )
    if first_fall is not None:
        j = first_fall
        return (
            f"lost control at t = {t[j]:.3f} s: falling at {traj['v_z_mps'][j]:.2f} m/s "
            f"(beyond {LOST_CONTROL_FALL_SPEED_MPS:g} m/s) with the target not below"
        )
    return None


def final_motion(sc, traj: dict[str, np.ndarray]) -> tuple[float, float | None]:
    """(speed relative to the target's, angular rate in deg/s or None for a moving
    target) on the last row."""
    t = traj["t_s"]
    v = np.array([traj[f"v_{a}_mps"][-1] for a in "xyz"])
    if sc.target.trajectory is not None and len(t) > 1:
        vd = np.array([np.gradient(traj[f"pd_{a}_m"], t)[-1] for a in "xyz"])
        return float(np.linalg.norm(v - vd)), None
    w = np.array([traj[f"w_{a}_radps"][-1] for a in "xyz"])
    return float(np.linalg.norm(v)), float(np.degrees(np.linalg.norm(w)))


def input_violation_series(tr: dict[str, np.ndarray], bounds: WrenchBounds) -> np.ndarray:
    """Per row: the largest excess of the applied wrench (u_app_*) over any bound of U
    (0 inside; :meth:`WrenchBounds.violation`)."""
    cols = [f"u_app_{s}" for s in ("fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm")]
    out = np.zeros(len(tr["t_s"]))
    for j in range(len(out)):
        q = [tr["q_w"][j], tr["q_x"][j], tr["q_y"][j], tr["q_z"][j]]
        u_app = np.array([tr[c][j] for c in cols])
        out[j] = bounds.violation(u_app, matrix_from_quat_wxyz(q))
    return out


def max_input_violation_between(
    tr: dict[str, np.ndarray], bounds: WrenchBounds, t_from_s: float, t_to_s: float = math.inf
) -> float:
    """max_input_violation over the rows with t_from_s <= t_s <= t_to_s (0 if none)."""
    t = tr["t_s"]
    window = (t >= t_from_s) & (t <= t_to_s)
    if not window.any():
        return 0.0
    sub = {k: v[window] for k, v in tr.items()}
    return float(np.max(input_violation_series(sub, bounds)))


def violation_episode(
    tr: dict[str, np.ndarray], bounds: WrenchBounds, t_from_s: float, tol: float = 0.01
) -> dict:
    """From t_from_s on, the first stretch of rows with the applied wrench beyond U by
    more than ``tol``: its start, end, length and largest excess (None if none)."""
    t = tr["t_s"]
    v = input_violation_series(tr, bounds)
    idx = np.flatnonzero((t >= t_from_s) & (v > tol))
    if len(idx) == 0:
        return {"start_s": None, "end_s": None, "duration_s": 0.0, "max": 0.0}
    j0 = j1 = idx[0]
    while j1 + 1 < len(t) and v[j1 + 1] > tol:
        j1 += 1
    end = float(t[j1 + 1]) if j1 + 1 < len(t) else float(t[j1])
    return {
        "start_s": float(t[j0]),
        "end_s": end,
        "duration_s": end - float(t[j0]),
        "max": float(v[j0 : j1 + 1].max()),
    }


def _finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def summarize(result, model, bounds: WrenchBounds) -> dict:
    """Build the summary.json dict of a :class:`iap.sim.loop.SimResult`."""
    tr, sc, c = result.trajectory, result.scenario, result.counters
    n = model.n
    t = tr["t_s"]
    empty = len(t) == 0
    pos_err = position_error_m(tr)
    att_err = trajectory_attitude_error_deg(tr)
    settle = None if empty else settling_time_s(t, pos_err, att_err)
    speed = np.linalg.norm(np.stack([tr[f"v_{a}_mps"] for a in "xyz"], axis=1), axis=1)
    clearance = None
    if sc.obstacle and not empty:
        p = np.stack([tr[f"p_{a}_m"] for a in "xyz"], axis=1)
        clearance = min(
            float(np.min(np.linalg.norm(p - np.array(o.center_m), axis=1) - o.radius_m))
            for o in sc.obstacle
        )
    violation = 0.0 if empty else float(np.max(input_violation_series(tr, bounds)))
    joints = np.stack([tr[f"joint{i}_deg"] for i in range(1, n + 1)], axis=1)
    thrusts = np.stack([tr[f"thrust{i}_n"] for i in range(1, n + 1)], axis=1)
    status, message = _status(result, tr, settle, pos_err, att_err)
    bus = getattr(result, "bus", None)
    if bus is not None:
        message += faults_text(bus.get("faults", []))
    motor = getattr(result, "faults", None)
    motor_records = [] if motor is None else motor["records"]
    message += faults_text(motor_records, "motor faults")

    def stat(fn, arr):
        return None if empty else _finite_or_none(float(fn(arr)))

    summary = {
        "scenario": sc.name,
        "controller": result.controller_kind,
        "n_sub_uavs": n,
        "duration_s": float(sc.duration_s),
        "simulated_s": float(result.simulated_s),
        "status": status,
        "converged": status == "converged",
        "settling_time_s": settle,
        "final_position_error_m": None if empty else _finite_or_none(pos_err[-1]),
        "final_attitude_error_deg": None if empty else _finite_or_none(att_err[-1]),
        "max_speed_mps": stat(np.max, speed),
        "min_obstacle_clearance_m": clearance,
        "max_input_violation": _finite_or_none(violation),
        "max_command_excess_before_clipping": stat(np.max, tr["u_unclipped_excess_max"]),
        "max_joint_angle_deg": stat(np.max, joints),
        "joint_limit_contact_s": float(c.joint_limit_contact_s),
        "max_thrust_n": stat(np.max, thrusts),
        "min_thrust_n": stat(np.min, thrusts),
        "allocation_outside_cone_steps": c.alloc_outside_cone_steps,
        "allocation_outside_thrust_steps": c.alloc_outside_thrust_steps,
        "allocation": sc.allocation.kind,
        "allocation_residual_steps": c.alloc_residual_steps,
        "allocation_residual_max": float(c.alloc_residual_max),
        "outer_steps": c.outer_steps,
        "max_orthonormality_error": c.max_orthonormality_error,
        "wall_time_s": float(result.wall_time_s),
        "realtime_factor": float(result.simulated_s / result.wall_time_s)
        if result.wall_time_s > 0
        else None,
        "message": message,
        "warnings": scenario_warnings(sc),
    }
    summary.update(tracking_errors(sc, t, pos_err, att_err))
    if result.controller_stats is not None:
        summary["solver"] = result.controller_stats
    bus = getattr(result, "bus", None)
    summary["faults"] = ([] if bus is None else bus.get("faults", [])) + motor_records
    if motor is not None and motor.get("detector") is not None:
        fd = summary["fault_detection"] = motor["detector"] | {"reactions": motor["reactions"]}
        first = min((r["t_s"] for r in motor["reactions"]), default=None)
        # the applied wrench against U from one second after the first reaction on
        fd["max_input_violation_from_reaction_plus_1s"] = (
            None if first is None or empty else max_input_violation_between(tr, bounds, first + 1.0)
        )
    if bus is not None:
        summary["bus"] = bus
    return summary


def faults_text(faults: list[dict], what: str = "bus faults") -> str:
    """The faults of a run in one clause ('' when none); ``what`` names them."""
    items = []
    for f in faults:
        node = f["node"] if not isinstance(f["node"], int) else f"sub-UAV {f['node']}"
        det = "" if f["detected_at_s"] is None else f", detected at {f['detected_at_s']:.3f} s"
        items.append(f"{f['injected']} ({node}{det}): {f['reaction']}")
    return f"; {what}: " + " | ".join(items) if items else ""


def landed(sc, tr, descent: dict | None) -> tuple[bool, str]:
    """Did the commanded controlled descent stay controlled to the end (see LANDED_*)?"""
    if descent is None or len(tr["t_s"]) == 0:
        return False, ""
    t = tr["t_s"]
    after = t >= descent["commanded_at_s"]
    if not after.any():
        return False, ""
    bound = LOST_CONTROL_TILT_FACTOR * sc.limits.tilt_max_deg
    speed_bound = descent["speed_mps"] + LANDED_SPEED_MARGIN_MPS
    tilt = float(tilt_deg(tr)[after].max())
    vz = float(tr["v_z_mps"][after].max())
    ok = tilt <= bound and vz <= speed_bound
    return ok, (
        f"controlled descent from t = {descent['commanded_at_s']:.3f} s "
        f"({descent['cause']}): max tilt {tilt:.1f} deg (bound {bound:g}), max descent "
        f"speed {vz:.2f} m/s (bound {speed_bound:g})"
    )


def _status(result, tr, settle, pos_err, att_err) -> tuple[str, str]:
    """(status, a message that names what happened)."""
    sc, c = result.scenario, result.counters
    t = tr["t_s"]
    interrupted = getattr(c, "interrupted_at_s", None)
    if interrupted is not None:
        return "interrupted", (
            f"interrupted (Ctrl-C) at t = {interrupted:.3f} s of {sc.duration_s:g} s"
        )
    if c.error:
        return "error", f"error at t = {result.simulated_s:.3f} s: {c.error}"
    lost = lost_control(sc, tr)
    if c.diverged_reason:
        return "diverged", f"diverged: {c.diverged_reason}" + (f"; {lost}" if lost else "")
    if lost is not None:
        return "lost_control", lost
    bus = getattr(result, "bus", None)
    descent = None if bus is None else bus.get("descent")
    motor = getattr(result, "faults", None)
    if descent is None and motor is not None:
        descent = motor.get("descent")
    if descent is not None:
        ok, text = landed(sc, tr, descent)
        return ("landed", f"landed: {text}") if ok else ("lost_control", f"lost control: {text}")
    if len(t) == 0:
        return "not_converged", "not converged: no step was simulated"
    if settle is None:
        return "not_converged", (
            f"not converged: final error {pos_err[-1]:.3g} m / {att_err[-1]:.3g} deg, "
            f"outside the {SETTLE_POSITION_M:g} m / {SETTLE_ATTITUDE_DEG:g} deg band at the end"
        )
    speed, rate = final_motion(sc, tr)
    if speed > REST_SPEED_MPS or (rate is not None and rate > REST_RATE_DEG_S):
        rate_text = "" if rate is None else f", angular rate {rate:.3g} deg/s"
        return "not_converged", (
            f"not converged: inside the band from t = {settle:.2f} s but not at rest at "
            f"the end (speed {speed:.3g} m/s{rate_text}; at rest: below {REST_SPEED_MPS:g} "
            f"m/s and {REST_RATE_DEG_S:g} deg/s)"
        )
    rest = "at rest" if rate is not None else "moving with the target"
    return "converged", f"converged: settled at {settle:.2f} s and {rest} at the end"
