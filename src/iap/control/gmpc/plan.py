"""What the MPC plans with: the limits less their margins, and its terminal sets.

The plan keeps margins inside the scenario's limits because the sub-UAVs lag the
command (their attitude loops and motors), so the applied force and the real speed
overshoot the plan a little: speed_max - speed_margin_mps, U's force bounds times
(1 - force_margin). Obstacles grow by obstacle_margin_m plus |w_c| (the MPC plans
the system's centre of mass; the MP centre is |w_c| from it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from iap.control.gmpc.polytope import ball_polytope, disc_polygon
from iap.control.gmpc.problem import (
    N_FORCE_SIDES,
    N_SPEED_FACETS,
    N_TORQUE_FACETS,
    rotational_ocp,
)
from iap.control.gmpc.terminal import (
    TerminalSet,
    rotational_terminal_set,
    translational_terminal_set,
)
from iap.sim.reference import ReferenceTrajectory
from iap.so3 import tilt_rad


@dataclass(frozen=True)
class PlanLimits:
    speed_mps: float
    force_h_n: float
    force_z_n: float
    torque_nm: float
    obstacles: tuple[tuple[np.ndarray, float], ...]  # (centre, keep-out radius rho)

    @classmethod
    def from_scenario(cls, scenario, model) -> PlanLimits:
        cfg, lim = scenario.controller.gmpc, scenario.limits
        grow = cfg.obstacle_margin_m + float(np.linalg.norm(model.com_in_mp_m))
        return cls(
            speed_mps=max(lim.speed_max_mps - cfg.speed_margin_mps, 1e-3),
            force_h_n=lim.force_horizontal_max_n * (1 - cfg.force_margin),
            force_z_n=lim.force_vertical_max_n * (1 - cfg.force_margin),
            torque_nm=lim.torque_norm_max_nm,
            obstacles=tuple((np.array(o.center_m), o.radius_m + grow) for o in scenario.obstacle),
        )

    def inscribed(self) -> tuple[float, float, float]:
        """Radii of the balls inside the polytopes (speed, horizontal force, torque)."""
        return (
            float(ball_polytope(N_SPEED_FACETS, self.speed_mps)[1][0]),
            float(disc_polygon(N_FORCE_SIDES, self.force_h_n)[1][0]),
            float(ball_polytope(N_TORQUE_FACETS, self.torque_nm)[1][0]),
        )


def terminal_sets(scenario, model, plan: PlanLimits) -> tuple[TerminalSet, TerminalSet]:
    """(Omega_r, Omega_t) for the scenario, inside the plan's polytopes (Props. 1-2)."""
    cfg, lim, g = scenario.controller.gmpc, scenario.limits, scenario.controller.geometric
    reference = ReferenceTrajectory(scenario, model.com_in_mp_m)
    refs = reference.samples(scenario.duration_s)
    acc = np.array([r.a_mps2 for r in refs])
    v_in, fh_in, tau_in = plan.inscribed()
    obstacle_d = tuple(
        min(float(np.linalg.norm(r.p_m - c)) for r in refs) - rho for c, rho in plan.obstacles
    )
    trans = translational_terminal_set(
        model.mass_total_kg,
        model.gravity_mps2,
        g.k3_per_s,
        g.k4_per_s,
        cfg.weights,
        cfg.step_s,
        fh_in,
        plan.force_z_n,
        lim.force_frame,
        math.radians(lim.tilt_max_deg),
        v_in,
        ref_speed_max_mps=max(float(np.linalg.norm(r.v_mps)) for r in refs),
        ref_accel_h_max=float(np.max(np.hypot(acc[:, 0], acc[:, 1]))),
        ref_accel_z_max=float(np.max(np.abs(acc[:, 2]))),
        obstacle_distances_m=obstacle_d,
    )
    step = max(1, len(refs) // 20)
    rot = rotational_terminal_set(
        model.inertia_total_kgm2,
        g.k1_per_s,
        g.k2_per_s,
        cfg.weights,
        cfg.step_s,
        tau_in,
        math.radians(lim.tilt_max_deg),
        max(tilt_rad(r.R) for r in refs),
        ref_rates=[(r.w_radps, r.dw_radps2) for r in refs[::step]],
        x_next=rotational_ocp().fn("x_next"),
    )
    return rot, trans
