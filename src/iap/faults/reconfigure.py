"""One reaction to a failed sub-UAV, whoever found it (motor detector or bus detector).

When sub-UAV j is declared failed (docs/faults.md, "Reconfiguration"):

1. rank: the rest must keep rank(B) = 6 (:meth:`iap.allocation.Allocator.can_exclude`);
2. hover: the rest must hold the platform level with margin
   (:func:`remaining_can_hover`: HOVER_THRUST_MARGIN x the weight and, on top of it,
   +-HOVER_TORQUE_PROBE_NM about every body axis; a stuck motor's thrust counts as a
   fixed force);
3. if both hold: j is excluded from the allocation (with its stuck force as a fixed
   force, if any) and the outer controller is rebuilt for the active sub-UAVs when it
   can be (``reconfigure(active_mask, fixed_thrust_n)``: gmpc's producible set,
   torque bound and terminal sets; the geometric and PID laws need nothing else);
4. otherwise a controlled descent: the loop's reference becomes a level descent at
   ``descent_speed_mps`` (NED +z) from where the platform is (:meth:`reference`),
   flown with every sub-UAV that still pushes; it is final.

A sub-UAV that the bus detector re-admits is put back (:meth:`readmit`); a motor
fault is never re-admitted.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from iap.model.active_set import reduced_model
from iap.model.capability import solve_max_alpha
from iap.reference import Reference
from iap.so3 import exp_so3, log_so3

# Exclusion needs the remaining sub-UAVs to hold hover with margin: produce this many
# times the weight (level) ...
HOVER_THRUST_MARGIN = 1.1
# ... and, on top of it, this torque (N m) about each body axis, both signs.
HOVER_TORQUE_PROBE_NM = 1.0
# Controlled descent: the reference blends from the platform's motion to the level
# descent over this time (s).
DESCENT_BLEND_S = 1.0


def remaining_can_hover(
    model, excluded, fixed_thrust_n=None, cone_margin_rad: float = 0.0
) -> tuple[bool, str]:
    """Can the sub-UAVs not in ``excluded`` hold the platform level (see the module doc)?
    ``fixed_thrust_n``: index -> thrust of an excluded sub-UAV stuck at it (pushing
    along the MP's -z); ``cone_margin_rad``: the rest kept this far inside their cones."""
    out = np.zeros(model.n, dtype=bool)
    out[list(excluded)] = True
    fixed = fixed_thrust_n or {}
    if out.all() and not fixed:
        return False, "no sub-UAV left"
    rest = reduced_model(model, excluded, fixed, cone_margin_rad)
    u_h = np.array([0.0, 0.0, -HOVER_THRUST_MARGIN * model.hover_thrust_total_n, 0, 0, 0])
    for k in range(3):
        for sign in (1.0, -1.0):
            u = u_h.copy()
            u[3 + k] = sign * HOVER_TORQUE_PROBE_NM
            alpha, _ = solve_max_alpha(rest, u_h, u)
            if not math.isfinite(alpha):
                return False, (
                    f"the rest cannot produce {HOVER_THRUST_MARGIN:g} x the weight "
                    f"({HOVER_THRUST_MARGIN * model.hover_thrust_total_n:.1f} N)"
                )
            if alpha < 1.0:
                return False, (
                    f"the rest cannot add {HOVER_TORQUE_PROBE_NM:g} N m about body axis "
                    f"{'xyz'[k]} at {HOVER_THRUST_MARGIN:g} x hover"
                )
    return True, ""


class Reconfiguration:
    """Owns the reaction: the allocator's exclusions, the controller's rebuild and the
    controlled descent. ``controller``: the outer controller (rebuilt if it has a
    ``reconfigure`` method and ``rebuild_controller``)."""

    def __init__(
        self,
        model,
        allocator,
        controller,
        descent_speed_mps: float,
        rebuild_controller=True,
        cone_margin_rad: float = 0.0,
    ):
        """``cone_margin_rad``: after an exclusion, the rest are allocated and planned
        this far inside their joint cones (they work near them; the attitude loops'
        tracking error would otherwise touch the limits)."""
        self.model, self.allocator, self.controller = model, allocator, controller
        self.cone_margin_rad = float(cone_margin_rad)
        self.descent_speed_mps = float(descent_speed_mps)
        self.rebuild_controller = rebuild_controller
        self.descent: dict | None = None  # the controlled descent, once commanded
        self.reactions: list[dict] = []
        self.never_readmit: set[int] = set()  # failed motors: never put back

    def sub_uav_failed(
        self,
        t_s: float,
        index: int,
        cause: str,
        stuck_thrust_n: float | None = None,
        final: bool = False,
    ) -> dict:
        """React to sub-UAV ``index`` (from 0) failing (``final``: never re-admitted, a
        motor fault); returns the reaction record:
        {"t_s", "sub_uav", "cause", "reaction": "excluded" | "controlled_descent" |
        "none (already descending)", "detail", "rebuild": controller facts or None}."""
        rec = {"t_s": t_s, "sub_uav": index + 1, "cause": cause, "rebuild": None}
        if final:
            self.never_readmit.add(index)
        if self.descent is not None:
            rec |= {"reaction": "none (already descending)", "detail": ""}
            self.reactions.append(rec)
            return rec
        fixed = {} if stuck_thrust_n is None else {index: float(stuck_thrust_n)}
        for i, f in self.allocator.fixed_force_body_n.items():
            fixed[i] = float(-f[2])
        alloc = self.allocator
        if not alloc.can_exclude(index):
            why = "the rest cannot keep rank(B) = 6"
        else:
            ok, why = remaining_can_hover(
                self.model, [*alloc.excluded, index], fixed, self.cone_margin_rad
            )
            force = None if stuck_thrust_n is None else np.array([0.0, 0.0, -stuck_thrust_n])
            if ok and alloc.exclude(index, force):
                alloc.set_cone_margin(self.cone_margin_rad)
                rec |= {"reaction": "excluded", "detail": f"sub-UAV {index + 1} excluded"}
                rec["rebuild"] = self._rebuild(fixed)
                if rec["rebuild"] is not None and rec["rebuild"].get("error"):
                    rec["detail"] += f"; controller not rebuilt: {rec['rebuild']['error']}"
                elif rec["rebuild"] is not None:  # its wall time: solver stats, not here
                    rec["detail"] += ", controller rebuilt" + (
                        " (precomputed)" if rec["rebuild"].get("cached") else ""
                    )
                self.reactions.append(rec)
                return rec
        return self.descend(t_s, index, why, cause)

    def descend(self, t_s: float, index: int, why: str, cause: str = "") -> dict:
        """Command the controlled descent (final) because sub-UAV ``index`` failed."""
        self.descent = {"t_s": t_s, "cause": f"sub-UAV {index + 1}: {why}"}
        rec = {
            "t_s": t_s,
            "sub_uav": index + 1,
            "cause": cause,
            "rebuild": None,
            "reaction": "controlled_descent",
            "detail": f"{why}; descent at {self.descent_speed_mps:g} m/s",
        }
        self.reactions.append(rec)
        return rec

    def _rebuild(self, fixed) -> dict | None:
        fn = getattr(self.controller, "reconfigure", None)
        if fn is None or not self.rebuild_controller:
            return None
        active = np.ones(self.model.n, dtype=bool)
        active[self.allocator.excluded] = False
        try:
            margin = self.cone_margin_rad if self.allocator.excluded else 0.0
            info = dict(fn(active, fixed, cone_margin_rad=margin))
        except Exception as err:  # the exclusion stands; the old plan keeps flying
            return {"error": f"{type(err).__name__}: {err}"}
        # deterministic facts only (summary.json is compared by campaign replays); the
        # wall time of a rebuild is in the controller's stats
        info.pop("elapsed_s", None)
        return info

    def readmit(self, index: int) -> bool:
        """Put an excluded sub-UAV back (the bus's re-admission rule); the controller is
        rebuilt for the new active set. Never a sub-UAV whose motor failed."""
        if index in self.never_readmit or index not in self.allocator.excluded:
            return False
        if not self.allocator.include(index):
            return False
        fixed = {i: float(-f[2]) for i, f in self.allocator.fixed_force_body_n.items()}
        if not self.allocator.excluded:
            self.allocator.set_cone_margin(0.0)
        self._rebuild(fixed)
        return True

    def platform_at(self, p_com_m, v_com_mps, R0) -> None:
        """Where the platform is at this outer step (COM position m and velocity m/s,
        world NED; attitude world from body): a controlled descent commanded since the
        last step starts from here, keeping its yaw."""
        d = self.descent
        if d is not None and "p0" not in d:
            yaw = math.atan2(R0[1, 0], R0[0, 0])
            d["p0"] = np.array(p_com_m, dtype=float)
            d["v0"] = np.array(v_com_mps, dtype=float)
            d["R0"] = np.array(R0, dtype=float)
            d["rot"] = log_so3(R0.T @ Rotation.from_euler("z", yaw).as_matrix())

    def reference(self, t_s: float, ref: Reference) -> Reference:
        """The loop's reference (an :class:`iap.reference.TargetOverride`): ``ref``, or
        once a controlled descent is commanded a level descent at ``descent_speed_mps``
        (NED +z) from where the platform was (:meth:`platform_at`), keeping its yaw.
        Over the first DESCENT_BLEND_S the reference velocity goes linearly from the
        platform's to the descent's and the attitude from the platform's to level
        (geodesic), so the commands do not jump."""
        d = self.descent
        if d is None:
            return ref
        T = DESCENT_BLEND_S
        tau = max(0.0, t_s - d["t_s"])
        v_d = np.array([0.0, 0.0, self.descent_speed_mps])
        dv = v_d - d["v0"]
        if tau < T:
            s = tau / T
            p = d["p0"] + d["v0"] * tau + dv * tau**2 / (2.0 * T)
            return Reference(
                p_m=p,
                R=d["R0"] @ exp_so3(s * d["rot"]),
                v_mps=d["v0"] + dv * s,
                a_mps2=dv / T,
                w_radps=d["rot"] / T,
            )
        p_T = d["p0"] + d["v0"] * T + dv * T / 2.0
        return Reference(p_m=p_T + v_d * (tau - T), R=d["R0"] @ exp_so3(d["rot"]), v_mps=v_d)

    def descent_summary(self) -> dict | None:
        if self.descent is None:
            return None
        return {
            "commanded_at_s": self.descent["t_s"],
            "speed_mps": self.descent_speed_mps,
            "cause": self.descent["cause"],
        }
