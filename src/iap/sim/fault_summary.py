"""A run's motor faults for summary.json "faults": what was injected, detected, done.

One record per injected fault (docs/faults.md), and one per detection with nothing
injected (a false detection); times in s, thrusts in N.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from iap.faults.motion_residual import MotionResidual
    from iap.faults.motor_detector import MotorFaultDetector
    from iap.faults.reconfigure import Reconfiguration
    from iap.scenario.schema import MotorFault


def motor_faults_summary(
    injected: Sequence[MotorFault],
    detector: MotorFaultDetector | None,
    motion: MotionResidual | None,
    source: str,
    reactions: Sequence[Mapping[str, Any]],
    reconfiguration: Reconfiguration,
) -> dict[str, Any] | None:
    """The "faults" part of a run with motor faults or fault detection (None without).

    ``injected``: the scenario's faults (MotorFaultInjection.faults); ``detector``,
    ``motion``: the telemetry and motion detectors (None when off); ``source``:
    ``fault_detection.source``; ``reactions``: one dict per detection that was acted on
    ({"detection": ..., **the reconfiguration's record}); ``reconfiguration``: the
    shared reaction (its descent and every reconfiguration).
    """
    if detector is None and not injected:
        return None
    records = []
    by_sub = {r["detection"].index: r for r in reactions}
    for f in injected:
        r = by_sub.pop(f.sub_uav - 1, None)
        what = f"{f.kind} at {f.at_s:g} s" + (
            f" ({f.stuck_thrust_n:g} N)" if f.stuck_thrust_n is not None else ""
        )
        records.append(_motor_record(what, f.sub_uav, f.kind, f.at_s, r))
    for i, r in sorted(by_sub.items()):  # a detection with nothing injected: say so
        records.append(_motor_record("nothing (false detection)", i + 1, None, None, r))
    return {
        "records": records,
        "detector": None
        if detector is None
        else detector.summary()
        | {"source": source, "motion": None if motion is None else motion.summary()},
        "descent": reconfiguration.descent_summary(),
        "reactions": [
            {k: v for k, v in r.items() if k != "detection"} for r in reconfiguration.reactions
        ],
    }


def _motor_record(
    injected: str,
    sub_uav: int,
    kind: str | None,
    at_s: float | None,
    reaction: Mapping[str, Any] | None,
) -> dict[str, Any]:
    """One summary.json "faults" entry for a motor fault."""
    if reaction is None:
        return {
            "injected": injected,
            "node": sub_uav,
            "kind": kind,
            "at_s": at_s,
            "detected_at_s": None,
            "detected_as": None,
            "reaction": "not detected",
        }
    d = reaction["detection"]
    what = {
        "excluded": "excluded and rebuilt" if reaction.get("rebuild") else "excluded",
        "controlled_descent": "controlled descent",
    }.get(reaction["reaction"], reaction["reaction"])
    return {
        "injected": injected,
        "node": sub_uav,
        "kind": kind,
        "at_s": at_s,
        "detected_at_s": d.t_s,
        "detected_as": d.kind,
        "reaction": f"{what} at {d.t_s:.3f} s: {reaction['detail']}",
    }
