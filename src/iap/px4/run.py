"""The closed-loop simulation mirrored to PX4 links: what ``iap px4-bridge`` runs.

The simulator stands in for the platform's state estimate. At every outer step
(``controller.rate_hz``) the loop's allocation gives each sub-UAV's attitude command
R_i and thrust T_i; :class:`iap.px4.bridge.Px4Bridge` sends them to the PX4s and reads
their ATTITUDE and HEARTBEAT back. In real time (default) the step at simulated time t
is sent at wall time t0 + t / speed; ``realtime=False`` runs as fast as it can (the
PX4s then see setpoints at a higher rate than ``rate_hz``). A ground-station link, if
given, can replace the target while the run goes (:mod:`iap.px4.gcs`).

Outputs in ``out_dir``: ``trajectory.csv`` (the simulator's log, same columns as
``iap run``; its pd/qd columns hold the scenario's target, not the ground station's),
``gcs_target.csv`` (the ground-station target at each step while it was in force) and
``px4_bridge.json`` (per-link statistics, final errors against the target in force).
With ``tlog_dir``, every link also writes a .tlog there (``link-<i>.tlog`` per PX4 link,
``gcs.tlog`` for the ground-station link; :mod:`iap.px4.tlog`).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from iap.px4.bridge import LinkSpec, Px4Bridge
from iap.px4.gcs import GcsTargetSource
from iap.px4.mavlink import Px4Error, Signing, check_url
from iap.px4.thrust_map import ThrustMap
from iap.scenario.schema import Scenario
from iap.sim.link import MirroredLink
from iap.sim.loop import Simulation
from iap.so3 import attitude_error_angle_rad, matrix_from_quat_wxyz


class RealtimePacer:
    """Sleeps so that simulated time t is reached at wall time t0 + t / speed."""

    def __init__(self, speed: float = 1.0):
        if not (math.isfinite(speed) and speed > 0.0):
            raise Px4Error("speed", "a positive real-time factor", speed)
        self.speed = speed
        self._wall0: float | None = None
        self.late_steps = 0  # steps that were already behind their wall time

    def wait(self, t_s: float) -> None:
        now = time.monotonic()
        if self._wall0 is None:
            self._wall0 = now - t_s / self.speed
        delay = self._wall0 + t_s / self.speed - now
        if delay > 0.0:
            time.sleep(delay)
        elif delay < -0.005:
            self.late_steps += 1


def check_inputs(
    scenario: Scenario,
    links: Sequence[LinkSpec],
    hover_throttle: float | None = None,
    speed: float = 1.0,
) -> list[ThrustMap]:
    """Validate what a run needs before any link opens; the sub-UAVs' thrust maps."""
    n = len(scenario.sub_uav)
    if len(links) != n:
        raise Px4Error("links", f"{n} links, one per sub-UAV of '{scenario.name}'", len(links))
    for i, spec in enumerate(links):
        check_url(spec.url, f"links[{i}]")
    RealtimePacer(speed)
    g = scenario.simulation.gravity_mps2
    return [ThrustMap.from_spec(s, g, hover_throttle) for s in scenario.sub_uav]


def run_bridge(
    scenario: Scenario,
    links: Sequence[LinkSpec],
    out_dir: Path | None = None,
    *,
    realtime: bool = True,
    speed: float = 1.0,
    hover_throttle: float | None = None,
    signing: Sequence[Signing | None] | None = None,
    gcs_url: str | None = None,
    gcs_options: dict | None = None,
    wait_heartbeat_s: float = 0.0,
    heartbeat_timeout_s: float = 3.0,
    linger_s: float = 0.2,
    tlog_dir: Path | None = None,
    progress: Callable[[float], None] | None = None,
    on_step: Callable[[float, Px4Bridge, GcsTargetSource | None], None] | None = None,
) -> dict:
    """Run the scenario, mirror every outer step to the links, return the report.

    ``on_step(t, bridge, gcs)`` runs after each step's setpoints went out (tests use it
    to act at a given simulated time). ``linger_s``: how long to keep reading the links
    after the last step, so replies still in flight are counted.
    """
    maps = check_inputs(scenario, links, hover_throttle, speed)
    sim = Simulation(scenario)
    pacer = RealtimePacer(speed) if realtime else None
    out_dir = Path(out_dir) if out_dir is not None else None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    bridge = gcs = None
    try:
        bridge = Px4Bridge(
            links,
            maps,
            signing=signing,
            heartbeat_timeout_s=heartbeat_timeout_s,
            tlog_dir=tlog_dir,
        )
        if gcs_url is not None:
            options = dict(gcs_options or {})
            if tlog_dir is not None:
                options["tlog"] = Path(tlog_dir) / "gcs.tlog"
            gcs = GcsTargetSource.for_simulation(sim, gcs_url, **options)
        heard_all = bridge.wait_for_heartbeats(wait_heartbeat_s) if wait_heartbeat_s > 0 else None

        def on_setpoints(t: float, R_cmd: np.ndarray, thrust_n: np.ndarray) -> None:
            """Every outer step's setpoints, paced, to the PX4s (iap.sim.link.SetpointMirror)."""
            if pacer is not None:
                pacer.wait(t)
            bridge.send(R_cmd, thrust_n)
            if on_step is not None:
                on_step(t, bridge, gcs)

        wall0 = time.monotonic()
        result = sim.run(
            csv_path=None if out_dir is None else out_dir / "trajectory.csv",
            progress=progress,
            link=MirroredLink(sim.link, on_setpoints),  # the allocation's setpoints to the PX4s too
            target=gcs,
        )
        deadline = time.monotonic() + linger_s
        while time.monotonic() < deadline:
            bridge.poll()
            time.sleep(0.01)
        bridge.poll()
        wall_s = time.monotonic() - wall0
        report = _report(sim, result, bridge, gcs, maps, signing, realtime, speed, wall_s)
        report["heard_all_heartbeats_before_start"] = heard_all
        report["late_steps"] = None if pacer is None else pacer.late_steps
        report["tlog_dir"] = None if tlog_dir is None else str(tlog_dir)
    finally:
        if bridge is not None:
            bridge.close()
        if gcs is not None:
            gcs.close()
    if out_dir is not None:
        (out_dir / "px4_bridge.json").write_text(json.dumps(report, indent=2) + "\n")
        if gcs is not None:
            gcs.write_history_csv(out_dir / "gcs_target.csv")
    return report


def _report(sim, result, bridge, gcs, maps, signing, realtime, speed, wall_s) -> dict:
    c, tr = result.counters, result.trajectory
    status = "error" if c.error else "diverged" if c.diverged_reason else "completed"
    final = None
    if len(tr["t_s"]):
        p = np.array([tr[f"p_{a}_m"][-1] for a in "xyz"])
        R = matrix_from_quat_wxyz([tr[f"q_{a}"][-1] for a in "wxyz"])
        if gcs is not None and gcs.active:
            p_d, R_d, source = gcs.p_mp_m, gcs.R_target, "gcs"
        else:
            ref = sim.reference.at(float(tr["t_s"][-1]))
            p_d, R_d, source = ref.p_m - ref.R @ sim.model.com_in_mp_m, ref.R, "scenario"
        final = {
            "target_source": source,
            "position_m": p.tolist(),
            "target_position_m": np.asarray(p_d).tolist(),
            "position_error_m": float(np.linalg.norm(p - p_d)),
            "attitude_error_deg": math.degrees(attitude_error_angle_rad(R, R_d)),
        }
    signing = list(signing) if signing is not None else [None] * len(maps)
    links = bridge.stats()
    for d, tm, sg in zip(links, maps, signing, strict=True):
        d["thrust_map"] = {"thrust_max_n": tm.thrust_max_n, "curvature": tm.curvature}
        d["signing_mode"] = "off" if sg is None else sg.mode
    return {
        "scenario": sim.scenario.name,
        "controller": sim.controller.kind,
        "n_sub_uavs": sim.model.n,
        "status": status,
        "message": c.error or c.diverged_reason or "",
        "simulated_s": result.simulated_s,
        "outer_steps": c.outer_steps,
        "wall_time_s": wall_s,
        "realtime": realtime,
        "speed": speed if realtime else None,
        "final": final,
        "links": links,
        "gcs": None if gcs is None else gcs.summary(),
    }
