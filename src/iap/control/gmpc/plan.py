"""What the MPC plans with: U intersected with what the sub-UAVs can produce, the
limits less their margins, and its terminal sets.

Plan set: U of eq. (6) (its round bounds as inscribed polytopes) intersected with
W_in = T x F_in, the inner polytope of the producible wrench set
(:mod:`iap.model.producible_set`; torque first: T is U's torque polytope, kept whole).
The MPC enforces F_in at every stage through the attitude its rotational channel just
planned (exact for that attitude); the translational terminal set, which must hold
at any attitude of Omega_r around the references, uses the share of U's force
bounds that is producible there with the terminal law's own torques
(:func:`terminal_force_scale`, :func:`producible_force_scale`).

Margins: U's force bounds shrink by the margin the command's lead on the applied
force needs (:func:`lead_margin_n`); U's force and torque bounds are divided by the
declared thrust_gain_max (the sub-UAVs may apply up to that much more than commanded:
their spec; 1 by default, a campaign with ``mismatch`` declares its sampled range);
speed_margin_mps keeps the plan 0.03 m/s under v_max by default (the observer's lag
under model mismatch and gusts, measured: settings.py) and force_margin is an extra
hand-set margin (0 by default).
Obstacles grow by obstacle_margin_m plus |w_c| (the MPC plans the system's centre of
mass; the MP centre is |w_c| from it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from iap.control.gmpc.polytope import ball_polytope, disc_polygon
from iap.control.gmpc.problem import (
    N_FORCE_SIDES,
    N_SPEED_FACETS,
    N_TORQUE_FACETS,
    rotational_ocp,
)
from iap.control.gmpc.settings import geometric_gains, gmpc_settings, outer_rate_hz
from iap.control.gmpc.terminal import (
    TerminalSet,
    rotational_terminal_set,
    translational_terminal_set,
)
from iap.errors import IapError, ScenarioError
from iap.model.producible_set import (
    ProducibleSet,
    compute_producible_set,
    fibonacci_sphere,
    force_box_bound_n,
)
from iap.model.types import FloatArray
from iap.reference import Reference, ReferenceSource
from iap.so3 import tilt_rad

if TYPE_CHECKING:
    from iap.model.platform import PlatformModel
    from iap.scenario.schema import Scenario

TERMINAL_TORQUE_FACETS = 20  # circumscribed polytope of the terminal law's torque ball


@dataclass(frozen=True)
class PlanLimits:
    speed_mps: float
    force_h_n: float
    force_z_n: float
    torque_nm: float
    obstacles: tuple[tuple[FloatArray, float], ...]  # (centre, keep-out radius rho)
    producible: ProducibleSet | None = None  # W_in; None: U alone (producible_set off)
    producible_note: str = ""  # why there is no W_in, if there is none
    force_lead_n: float = math.inf  # |F_cmd - F_applied|_inf bound (with the lag model)
    lead_margin_n: float = 0.0  # U's force bounds shrink by this (the lead's arc effect)
    tilt_rate_radps: float = math.inf  # |w_x|, |w_y| bound (body; tilt_rate_bound_radps)

    @classmethod
    def from_scenario(cls, scenario: Scenario, model: PlatformModel) -> PlanLimits:
        cfg, lim = gmpc_settings(scenario), scenario.limits
        grow = cfg.obstacle_margin_m + float(np.linalg.norm(model.com_in_mp_m))
        lead = cfg.force_lead_max_n if cfg.actuator_lag else math.inf
        margin = lead_margin_n(model, lead, lim.force_vertical_max_n)  # 0 without a lead
        keep = (1 - cfg.force_margin) / cfg.thrust_gain_max  # applied = gain x command
        Fh = lim.force_horizontal_max_n * keep - margin
        Fz = lim.force_vertical_max_n * keep - margin
        tau_m = lim.torque_norm_max_nm / cfg.thrust_gain_max
        producible, note = None, "" if cfg.producible_set else "producible_set = false"
        if cfg.producible_set:
            mg = model.hover_thrust_total_n
            tn, tb = ball_polytope(N_TORQUE_FACETS, tau_m)
            try:
                producible = compute_producible_set(
                    model, tn, tb, force_box_bound_n(mg, Fh, Fz), cfg.producible_force_facets
                )
            except IapError as err:  # no hover with U's torques: plan with U alone, say why
                note = str(err)
        return cls(
            speed_mps=max(lim.speed_max_mps - cfg.speed_margin_mps, 1e-3),
            force_h_n=Fh,
            force_z_n=Fz,
            torque_nm=tau_m,
            obstacles=tuple((np.array(o.center_m), o.radius_m + grow) for o in scenario.obstacle),
            producible=producible,
            producible_note=note,
            force_lead_n=lead,
            lead_margin_n=margin,
            tilt_rate_radps=tilt_rate_bound_radps(scenario),
        )

    def describe(self) -> str:
        w = (
            f"U alone ({self.producible_note})"
            if self.producible is None
            else self.producible.describe()
        )
        return (
            f"plan: speed {self.speed_mps:.3f} m/s, force F_h {self.force_h_n:.3f} N, "
            f"F_z {self.force_z_n:.3f} N (lead margin {self.lead_margin_n:.3f} N, command "
            f"lead on the applied force <= {self.force_lead_n:g} N per axis), torque "
            f"{self.torque_nm:.3f} N m, roll and pitch rates {self.tilt_rate_radps:.3f} rad/s; "
            f"{w}"
        )

    def inscribed(self) -> tuple[float, float, float]:
        """Radii of the balls inside the polytopes (speed, horizontal force, torque)."""
        return (
            float(ball_polytope(N_SPEED_FACETS, self.speed_mps)[1][0]),
            float(disc_polygon(N_FORCE_SIDES, self.force_h_n)[1][0]),
            float(ball_polytope(N_TORQUE_FACETS, self.torque_nm)[1][0]),
        )


def tilt_rate_bound_radps(scenario: Scenario) -> float:
    """The plan's bound on the MP's roll and pitch rates (rad/s, body axes).

    A sub-UAV that the allocation holds at its narrowed joint cone has a command fixed
    in the MP frame, so its world attitude command turns with the MP. Its attitude
    loop (``[sub_uav_control]``, a PD law on SO(3) with k_R = w_n^2, k_w = 2 zeta w_n
    and no rate feed-forward) follows a command turning at a constant rate W with the
    steady error W k_w / k_R = 2 zeta W / w_n, and the outer loop's zero-order hold
    adds up to W T (T = 1 / rate_hz): its thrust axis trails its command, outwards
    when the MP turns away from it, by at most W (2 zeta / w_n + T). Keeping that
    inside the cone margin m (``allocation.cone_margin_deg``) gives
        W_max = m / (2 zeta / w_n + T)
    (paper-flight: 3 deg / (72 + 20) ms = 0.57 rad/s). A yaw rate turns the command
    about the MP's z axis and leaves its joint angle, so only roll and pitch are
    bounded. ``[controller.gmpc] tilt_rate_max_radps`` overrides it; no margin, no
    bound (inf).
    """
    cfg = gmpc_settings(scenario)
    if cfg.tilt_rate_max_radps is not None:
        return float(cfg.tilt_rate_max_radps)
    margin_rad = math.radians(scenario.allocation.cone_margin_deg)
    if margin_rad <= 0.0:
        return math.inf
    sub = scenario.sub_uav_control
    trail_s = 2.0 * sub.damping_ratio / sub.natural_frequency_radps + 1.0 / outer_rate_hz(scenario)
    return margin_rad / trail_s


def lead_margin_n(model: PlatformModel, lead_n: float, force_vertical_max_n: float) -> float:
    """Margin on U's force bounds for the sub-UAVs' arc while the applied force catches
    up with a command at most ``lead_n`` (per axis) ahead of it.

    The linear lag model moves the applied force along the chord from F_a to F_cmd;
    the sub-UAVs turn their thrust axes instead, so their forces move on arcs and
    overshoot the chord outwards by at most |f_i| (1 - cos(theta_i / 2)), theta_i the
    angle they turn. Taking theta_i as the angle the total force turns, at most
    sqrt(3) lead / F_min with F_min = m_t g - F_m,z the smallest total force in U
    (small-angle bound; per-sub-UAV internal forces make it an estimate, checked in
    closed loop), the margin is sum_i T_max,i (1 - cos(theta / 2)).
    """
    if not math.isfinite(lead_n):
        return 0.0
    f_min = max(model.hover_thrust_total_n - force_vertical_max_n, 1e-3)
    theta = min(math.pi, math.sqrt(3.0) * lead_n / f_min)
    return float(np.sum(model.thrust_max_n) * (1.0 - math.cos(theta / 2.0)))


def producible_force_scale(
    W: ProducibleSet,
    hover_force_n: float,
    force_h_n: float,
    force_z_n: float,
    attitudes: Sequence[FloatArray],
    margin_rad: float,
    n_grid: int = 181,
) -> float:
    """Largest s <= 1 such that the force cylinder {|F_h| <= s F_h, |F_z + m g| <= s F_z}
    (in the frame of U's force bounds) lies in F_in at every attitude within
    ``margin_rad`` of one of ``attitudes`` (world from body; for body-frame U pass [I]
    and 0); 0 if hover itself leaves F_in.

    Facet j (body normal a_j, bound b_j) holds for the cylinder at attitude R iff its
    support along d = R a_j is at most b_j: -m g d_z + s (F_z |d_z| + F_h |d_h|) <= b_j.
    The cylinder is symmetric about the vertical, so only the angle beta of d from
    the vertical matters, and within ``margin_rad`` of R it sweeps [beta_j - margin,
    beta_j + margin]; that interval is gridded (``n_grid`` points; the condition is
    smooth in beta).
    """
    scale = 1.0
    for R in attitudes:
        for a, b in zip(W.force_normals @ np.asarray(R).T, W.force_bounds, strict=True):
            alpha = math.acos(float(np.clip(a[2], -1.0, 1.0)))
            beta = np.linspace(
                max(0.0, alpha - margin_rad), min(math.pi, alpha + margin_rad), n_grid
            )
            slack = b + hover_force_n * np.cos(beta)
            if np.any(slack < 0.0):
                return 0.0
            reach = force_z_n * np.abs(np.cos(beta)) + force_h_n * np.sin(beta)
            with np.errstate(divide="ignore"):
                scale = min(scale, float(np.min(np.where(reach > 0, slack / reach, np.inf))))
    return scale


def terminal_sets(
    scenario: Scenario, model: PlatformModel, plan: PlanLimits, target: ReferenceSource
) -> tuple[TerminalSet, TerminalSet]:
    """(Omega_r, Omega_t) for the scenario, inside the plan's polytopes (Props. 1-2),
    for the references ``target`` gives over the run (:func:`reference_samples`).

    The rotational set comes first: on it the attitude is within acos(1 - eps_r) of
    the reference and the torque small, and the translational set's force bounds are
    the share of U's that is producible there (:func:`terminal_force_scale`).
    """
    cfg, lim, g = gmpc_settings(scenario), scenario.limits, geometric_gains(scenario)
    refs = reference_samples(target, scenario.duration_s)
    acc = np.array([r.a_mps2 for r in refs])
    v_in, fh_in, tau_in = plan.inscribed()
    step = max(1, len(refs) // 20)
    ref_rate = max(float(np.linalg.norm(r.w_radps)) for r in refs)
    ref_tilt_rate = max(float(np.hypot(r.w_radps[0], r.w_radps[1])) for r in refs)
    if ref_tilt_rate >= plan.tilt_rate_radps:
        raise ScenarioError(
            "controller.gmpc.tilt_rate_max_radps",
            f"a roll and pitch rate bound above the reference's {ref_tilt_rate:.3f} rad/s "
            "(null derives it from allocation.cone_margin_deg and [sub_uav_control])",
            round(plan.tilt_rate_radps, 6),
        )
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
        x_next=rotational_ocp(disturbance=False, lag=False).fn("x_next"),
        tilt_rate_max_radps=plan.tilt_rate_radps,
        ref_rate_max_radps=(ref_rate, ref_tilt_rate),
    )
    scale = terminal_force_scale(scenario, model, plan, [r.R for r in refs[::step]], rot)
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
        scale * fh_in,
        scale * plan.force_z_n,
        lim.force_frame,
        terminal_tilt_rad(rot, refs, math.radians(lim.tilt_max_deg)),
        v_in,
        ref_speed_max_mps=max(float(np.linalg.norm(r.v_mps)) for r in refs),
        ref_accel_h_max=float(np.max(np.hypot(acc[:, 0], acc[:, 1]))),
        ref_accel_z_max=float(np.max(np.abs(acc[:, 2]))),
        obstacle_distances_m=obstacle_d,
    )
    return rot, trans


def terminal_tilt_rad(rot: TerminalSet, refs: Sequence[Reference], tilt_max_rad: float) -> float:
    """The largest tilt on Omega_r around the references (rad): the references' largest
    tilt plus acos(1 - eps_r) (on Omega_r tr(I - R_e) <= 2 eps_r), at most tilt_max.
    The translational set holds while the attitude does (both terminal laws together),
    so U in the body frame is read at this tilt, not at tilt_max. Without a rotational
    set (level 0) only tilt_max bounds the attitude."""
    if rot.level <= 0.0:
        return tilt_max_rad
    margin = math.acos(max(-1.0, 1.0 - rot.level))
    return min(max(tilt_rad(r.R) for r in refs) + margin, tilt_max_rad)


def reference_samples(target: ReferenceSource, duration_s: float, n: int = 400) -> list[Reference]:
    """References at n instants over [0, duration_s] (s), one for a constant target
    (what the terminal sets must hold for)."""
    if target.is_constant:
        return [target.at(0.0)]
    return target.preview(0.0, list(np.linspace(0.0, duration_s, n)))


def terminal_force_scale(
    scenario: Scenario,
    model: PlatformModel,
    plan: PlanLimits,
    ref_attitudes: Sequence[FloatArray],
    rot: TerminalSet,
) -> float:
    """The share of U's force bounds the translational terminal set may use.

    On Omega_r the terminal law (10) needs little torque: at most r_T = tau_in +
    (its largest excess over the torque polytope, <= 0), certified with the set. So
    the force set that matters there is the producible one for torques in the ball of
    radius r_T (a circumscribed polytope of it), which is larger than F_in (made for
    all of U's torques); the share is the cylinder inside it at every attitude of
    Omega_r around the references (:func:`producible_force_scale`).
    """
    if plan.producible is None:
        return 1.0
    r_T = max(plan.inscribed()[2] + min(rot.max_input_excess, 0.0), 1e-3)
    normals = fibonacci_sphere(TERMINAL_TORQUE_FACETS)
    W_term = compute_producible_set(
        model,
        normals,
        np.full(TERMINAL_TORQUE_FACETS, r_T),  # tangent planes: the polytope holds the ball
        force_box_bound_n(model.hover_thrust_total_n, plan.force_h_n, plan.force_z_n),
        gmpc_settings(scenario).producible_force_facets,
    )
    attitudes: Sequence[FloatArray]
    if scenario.limits.force_frame == "body":
        attitudes, margin = [np.eye(3)], 0.0
    else:
        attitudes = ref_attitudes
        margin = math.acos(max(-1.0, 1.0 - max(rot.level, 0.0)))  # tr(I - R_e) <= 2 eps_r
    return producible_force_scale(
        W_term,
        model.hover_thrust_total_n,
        plan.force_h_n,
        plan.force_z_n,
        attitudes,
        margin,
    )


def plan_report(
    scenario: Scenario, model: PlatformModel, plan: PlanLimits, target: ReferenceSource
) -> list[str]:
    """What `iap check` says about the plan set: how much of U is producible (also at
    ``target``'s attitude at t = 0), what the MPC plans with, and the identified lag."""
    from iap.control.actuator_lag import identify_actuator_lag

    lim = scenario.limits
    lines = [plan.describe()]
    W = plan.producible
    if W is not None:
        lines[0] += f" (computed in {W.elapsed_s:.2f} s)"
        mg = model.hover_thrust_total_n
        tilt = math.radians(lim.tilt_max_deg) if lim.force_frame == "world" else 0.0
        every = producible_force_scale(W, mg, plan.force_h_n, plan.force_z_n, [np.eye(3)], tilt)
        R_d = target.at(0.0).R
        at_target = producible_force_scale(
            W, mg, plan.force_h_n, plan.force_z_n, [R_d if tilt else np.eye(3)], 0.0
        )
        inside = every >= 1.0
        lines.append(
            f"U inside W_in: {100 * every:.1f} % of U's force bounds are producible with "
            f"every torque of U at every attitude up to tilt_max ({100 * at_target:.1f} % at "
            f"the target attitude); "
            + (
                "U is producible: the MPC plans with U."
                if inside
                else "U is NOT producible there: the MPC plans with U intersected with "
                "W_in (its force facets at the planned attitude)."
            )
        )
    lines.append(identify_actuator_lag(scenario, model).describe())
    return lines
