"""The geometric MPC `gmpc` (issue 3): closed-loop results, LQR agreement, terminal
sets, feasibility from random initial errors, fallbacks, tracking, the build cache.

Every solver here is the real one: acados code-generated (gcc), cached per shape.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from iap.analysis.runner import run_to_dir
from iap.control.base import PlatformState
from iap.control.geometric import attitude_terminal_law
from iap.control.gmpc.backend import ChannelBackend, SolveStatus, StageLoops, StepStatus
from iap.control.gmpc.plan import PlanLimits, terminal_sets
from iap.control.gmpc.problem import rotational_ocp, translational_ocp
from iap.model.platform import PlatformModel
from iap.reference import reference_from_scenario
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.loop import Simulation
from iap.so3 import E3, exp_so3


def _platform_state(state) -> PlatformState:
    return PlatformState(
        state.t_s, state.x[0:3].copy(), state.x[3:6].copy(), state.R[0].copy(), state.x[6:9].copy()
    )


@pytest.fixture(scope="module")
def flight_summary(tmp_path_factory):
    out = tmp_path_factory.mktemp("gmpc-flight")
    return run_to_dir(load_scenario("paper-flight"), out, plots=False)


def _assert_limits_hold_at_the_plant(s, sc):
    """Issue 6: the applied wrench, the joints and the speed, not only the command."""
    assert s["status"] == "converged"
    assert s["max_input_violation"] <= 0.01  # the wrench the sub-UAVs really applied
    assert s["joint_limit_contact_s"] == 0.0
    assert s["allocation_outside_cone_steps"] == 0
    assert s["allocation_outside_thrust_steps"] == 0
    assert s["allocation"] == "constrained"
    assert s["max_speed_mps"] <= sc.limits.speed_max_mps + 0.01
    assert s["max_joint_angle_deg"] < sc.sub_uav[0].joint_cone_deg


def test_paper_flight_meets_the_issue_goals(flight_summary):
    s = flight_summary
    sc = load_scenario("paper-flight")
    assert s["controller"] == "gmpc"
    _assert_limits_hold_at_the_plant(s, sc)
    assert s["settling_time_s"] <= 8.0
    solver = s["solver"]
    assert solver["failures"]["status"] == 0 and solver["failures"]["nan"] == 0
    assert solver["fallback_terminal_law_steps"] == 0
    # the terminal constraint becomes satisfiable on the way in and then holds
    assert solver["terminal_exact_steps"] > 0.5 * solver["solves"]
    assert solver["terminal_first_exact_t_s"] < s["settling_time_s"]


def test_the_lag_free_model_flies_with_working_sets():
    """``actuator_lag = false`` (the paper's model): no lead rows, so neither channel's
    working set has an unscreened block. That once crashed the first step (an empty
    float index array); the flight now runs and solves every step."""
    sc = with_overrides(
        load_scenario("paper-flight"),
        duration_s=2.0,
        **{"controller.gmpc.actuator_lag": False},
    )
    result = Simulation(sc).run()
    assert result.counters.error is None
    stats = result.controller_stats
    assert stats["failures"] == {"status": 0, "nan": 0, "timeout": 0}
    (rot_sent, rot_full), (trans_sent, trans_full) = (
        stats["working_set"][k] for k in ("rows_rot", "rows_trans")
    )
    assert rot_sent < rot_full and trans_sent < trans_full  # both screened


def test_body_frame_u_flies_on_a_certified_terminal_set(tmp_path):
    """U in the body frame (``limits.force_frame = "body"``) on a target it can hold
    (level; paper-flight's 28.6 deg tilt needs 29 N of body-horizontal force against
    U's 20 N, PAPER-NOTES). Its translational terminal set is read at the tilt Omega_r
    allows around the reference, not at tilt_max, so it exists and is certified, and
    every QP solves: none at HPIPM's iteration limit, no step failed. Before, the set
    was empty, its row sqrt(V_t / 1e-9) <= 1, and HPIPM stopped at its limit on every
    translational QP (docs/gmpc.md, Known limits). It has working sets, as the world
    frame (the same cause had made them fail there)."""
    sc = with_overrides(
        load_scenario("paper-flight"),
        duration_s=12.0,
        **{"limits.force_frame": "body", "target.attitude_rotvec_rad": (0.0, 0.0, 0.0)},
    )
    s = run_to_dir(sc, tmp_path, plots=False)
    _assert_limits_hold_at_the_plant(s, sc)
    solver = s["solver"]
    assert "translational: eps = 0.05" in solver["terminal_sets"][1]
    assert "NOT certified" not in " ".join(solver["terminal_sets"])
    assert solver["failures"] == {"status": 0, "nan": 0, "timeout": 0}
    assert solver["qp_failovers"] == 0
    assert solver["fallback_shifted_steps"] == solver["fallback_terminal_law_steps"] == 0
    sent, full = solver["working_set"]["rows_trans"]
    assert sent < full


def test_a_channel_without_a_terminal_set_keeps_a_row_that_never_binds():
    """Level 0 (no set): eps 1 and an open bound, not a vanishing eps whose row's
    gradient HPIPM cannot converge with; a set's row is sqrt(V / eps) <= 1. The
    body-frame terminal tilt is Omega_r's around the references, at most tilt_max."""
    from iap.control.gmpc.controller import NO_SET_BOUND, NO_SET_LEVEL, _terminal_row
    from iap.control.gmpc.plan import terminal_tilt_rad
    from iap.control.gmpc.terminal import TerminalSet
    from iap.reference import Reference

    def terminal(level: float) -> TerminalSet:
        return TerminalSet("t", level, 1.0, "x", 0.0, -1.0, -1.0, 0)

    assert _terminal_row(terminal(0.0)) == (NO_SET_LEVEL, NO_SET_BOUND) == (1.0, 1e3)
    assert _terminal_row(terminal(0.05)) == (0.05, 1.0)
    tilted = Reference(np.zeros(3), exp_so3(np.array([0.2, 0.0, 0.0])))
    level = 1.0 - math.cos(0.1)  # Omega_r: tr(I - R_e) <= 2 eps_r, 0.1 rad
    assert terminal_tilt_rad(terminal(level), [tilted], 1.0) == pytest.approx(0.3)
    assert terminal_tilt_rad(terminal(level), [tilted], 0.25) == 0.25  # capped
    assert terminal_tilt_rad(terminal(0.0), [tilted], 0.6) == 0.6  # no Omega_r


def test_paper_sim_avoids_the_obstacle_and_cancels_its_constant_disturbance(tmp_path):
    sc = load_scenario("paper-sim")
    assert sc.disturbance.gust_rate_per_s > 0 and sc.obstacle
    assert any(sc.disturbance.force_constant_n)
    s = run_to_dir(sc, tmp_path, plots=False)
    _assert_limits_hold_at_the_plant(s, sc)
    assert s["min_obstacle_clearance_m"] >= 0.0
    assert s["solver"]["failures"]["status"] == 0
    # offset-free: the observer's estimate cancels the constant disturbance
    assert s["final_position_error_m"] <= 0.01
    assert s["final_attitude_error_deg"] <= 0.2


def _lqr_first_input(A, B, Q, R_stages, P_N, x0):
    """u_0 of the finite-horizon discrete LQR (Riccati recursion), cost 1/2 x'Qx + 1/2 u'Ru."""
    P = P_N
    K = None
    for R in reversed(R_stages):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ (A - B @ K)
    return -K @ x0


def test_first_input_matches_discrete_lqr_at_small_errors():
    """No active constraint, tiny error: the MPC is the finite-horizon LQR of its
    linearisation (built here independently, from the weights and the model)."""
    xi0 = np.array([2e-4, -1e-4, 1.5e-4])  # rad, attitude error R_d^T R0 = exp(xi0)
    w0 = np.array([-1e-4, 2e-4, 5e-5])  # rad/s
    dp0 = np.array([3e-4, -2e-4, 1e-4])  # m
    v0 = np.array([1e-4, 1e-4, -2e-4])  # m/s
    sc = with_overrides(
        load_scenario("paper-flight"),
        **{
            "target.position_m": (0.0, 0.0, -2.0),
            "target.attitude_rotvec_rad": (0.0, 0.0, 0.0),
            "initial.position_m": tuple(np.array([0.0, 0.0, -2.0]) + dp0),
            "initial.attitude_rotvec_rad": tuple(xi0),
            "initial.velocity_mps": tuple(v0),
            "initial.angular_velocity_radps": tuple(w0),
        },
    )
    sim = Simulation(sc)
    c = sim.controller
    state = sim.initial_state()
    out = c.compute(_platform_state(state), sim.reference)
    R0 = state.R[0]
    tau = out.u0_unclipped_body[3:]
    dF = R0 @ out.u0_unclipped_body[:3] + c.m * c.g * E3

    N, dt = c.N, c.dt
    w, g = sc.controller.gmpc.weights, sc.controller.geometric
    I3, Z3 = np.eye(3), np.zeros((3, 3))

    # rotational channel in (xi, w, tau_a), input tau: the applied torque follows the
    # command through the identified lag per body axis, read by RK4 at 0, dt/2 and dt
    # (the gyroscopic term is second order); e_R ~ xi, w_e ~ w + k1 xi,
    # tr(I - R_e) ~ |xi|^2, xi+ = xi + dt (w + w+) / 2
    M_inv = np.linalg.inv(c.M)
    tau_T = c.lag.torque_s
    e_half, e_full = np.diag(np.exp(-dt / (2 * tau_T))), np.diag(np.exp(-dt / tau_T))
    G_a = dt / 6 * M_inv @ (I3 + 4 * e_half + e_full)  # dw+ / dtau_a
    G_u = dt / 6 * M_inv @ (5 * I3 - 4 * e_half - e_full)  # dw+ / dtau
    A_r = np.block([[I3, dt * I3, dt / 2 * G_a], [Z3, I3, G_a], [Z3, Z3, e_full]])
    B_r = np.vstack([dt / 2 * G_u, G_u, I3 - e_full])
    k1 = g.k1_per_s
    Q_r = np.zeros((9, 9))
    Q_r[:6, :6] = (
        2
        * dt
        * np.kron([[w.q_attitude + w.q11 + w.q12 * k1**2, w.q12 * k1], [w.q12 * k1, w.q12]], I3)
    )
    c_r = c.terminal_r.weight_scale
    P_r = np.zeros((9, 9))
    P_r[:6, :6] = c_r * np.kron([[1 + w.h11 * k1**2, w.h11 * k1], [w.h11 * k1, w.h11]], I3)
    x_r0 = np.r_[xi0, w0, np.zeros(3)]  # the lag model starts with no applied torque
    tau_lqr = _lqr_first_input(A_r, B_r, Q_r, [2 * dt * w.r1 * I3] * N, P_r, x_r0)

    # translational channel in (p_e, v, F_a - hover), input dF = F + m g e3: the applied
    # force follows the command through the identified lag, per axis (exact ZOH step)
    m, k3 = c.m, g.k3_per_s
    tau_F = c.lag.force_s
    e = np.exp(-dt / tau_F)
    E, a1, a2 = np.diag(e), np.diag(tau_F * (1 - e)), np.diag(tau_F * (dt - tau_F * (1 - e)))
    A_t = np.block([[I3, dt * I3, a2 / m], [Z3, I3, a1 / m], [Z3, Z3, E]])
    B_t = np.vstack([(dt**2 / 2 * I3 - a2) / m, (dt * I3 - a1) / m, I3 - E])
    Q_pv = 2 * dt * np.kron([[w.q21 + w.q22 * k3**2, w.q22 * k3], [w.q22 * k3, w.q22]], I3)
    Q_t = np.zeros((9, 9))
    Q_t[:6, :6] = Q_pv
    c_t = c.terminal_t.weight_scale
    P_t = np.zeros((9, 9))
    P_t[:6, :6] = c_t * np.kron([[w.h21 + w.h22 * k3**2, w.h22 * k3], [w.h22 * k3, w.h22]], I3)
    R_t = [2 * dt * (w.r21 + w.force_rate) * I3] + [2 * dt * w.r21 * I3] * (N - 1)
    dF_lqr = _lqr_first_input(A_t, B_t, Q_t, R_t, P_t, np.r_[dp0, v0, np.zeros(3)])

    assert out.info["terminal_exact"]
    np.testing.assert_allclose(tau, tau_lqr, rtol=1e-3, atol=1e-3 * np.abs(tau_lqr).max())
    np.testing.assert_allclose(dF, dF_lqr, rtol=1e-3, atol=1e-3 * np.abs(dF_lqr).max())


def _random_layout_scenario(seed: int):
    """paper-flight with four sub-UAVs on an irregular layout (w_c != 0): arms jittered
    +-20 deg off a square, radii 0.4-0.7 m (a platform one would build)."""
    rng = np.random.default_rng(seed)
    sc = load_scenario("paper-flight")
    sub = sc.sub_uav[0]
    angles = np.arange(4) * np.pi / 2 + np.radians(rng.uniform(-20, 20, 4))
    radii = rng.uniform(0.4, 0.7, 4)
    subs = [
        sub.model_copy(update={"position_m": (r * math.cos(a), r * math.sin(a), 0.0)})
        for a, r in zip(angles, radii, strict=True)
    ]
    return sc.model_copy(update={"sub_uav": subs})


@pytest.mark.parametrize("name", ["paper-flight", "paper-sim", "track-6d", "layout"])
def test_terminal_sets_are_certified_and_hold_on_fresh_samples(name):
    sc = _random_layout_scenario(3) if name == "layout" else load_scenario(name)
    model = PlatformModel.from_scenario(sc)
    plan = PlanLimits.from_scenario(sc, model)
    rot, trans = terminal_sets(sc, model, plan, reference_from_scenario(sc, model.com_in_mp_m))
    assert rot.certified and trans.certified, (rot.describe(), trans.describe())
    assert rot.level > 0 and trans.level > 0
    if sc.target.trajectory is not None:
        return
    # Independent check of Omega_t: sample it, apply (13)-(14), check U and dV/dt + N <= 0.
    rng = np.random.default_rng(7)
    g, w = sc.controller.geometric, sc.controller.gmpc.weights
    m, k3, k4 = model.mass_total_kg, g.k3_per_s, g.k4_per_s
    z = rng.normal(size=(5000, 6))
    V = 0.5 * (w.h21 * np.sum(z[:, :3] ** 2, 1) + w.h22 * np.sum(z[:, 3:] ** 2, 1))
    z *= np.sqrt(trans.level / V * rng.uniform(0, 1, 5000) ** (1 / 3))[:, None]
    p_e, v_e = z[:, :3], z[:, 3:]
    dF = m * (k3**2 * p_e - (k3 + k4) * v_e)
    _, fh_in, _ = plan.inscribed()
    assert np.hypot(dF[:, 0], dF[:, 1]).max() <= fh_in + 1e-9
    assert np.abs(dF[:, 2]).max() <= plan.force_z_n + 1e-9
    v = v_e - k3 * p_e
    Vdot = w.h21 * np.sum(p_e * v, 1) + w.h22 * np.sum(v_e * (-k4 * v_e), 1)
    N_t = w.q21 * np.sum(p_e**2, 1) + w.q22 * np.sum(v_e**2, 1) + w.r21 * np.sum(dF**2, 1)
    assert np.max(trans.weight_scale * Vdot + N_t) <= 0.0
    # ... and of Omega_r: the torque law stays inside the torque polytope's ball.
    _, _, tau_in = plan.inscribed()
    theta = np.arccos(1 - rng.uniform(0, 1, 2000) * rot.level)
    axes = rng.normal(size=(2000, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    R_e = np.array([exp_so3(a * t) for a, t in zip(axes, theta, strict=True)])
    tau = attitude_terminal_law(
        R_e, np.zeros((2000, 3)), np.eye(3), model.inertia_total_kgm2, g.k1_per_s, g.k2_per_s
    )
    assert np.linalg.norm(tau, axis=1).max() <= tau_in


@pytest.mark.parametrize("seed", [11, 12])
def test_feasible_at_every_step_from_random_initial_errors(seed):
    """Random layout, random start inside the limits (yaw +-180, tilt to the limit)."""
    rng = np.random.default_rng(seed)
    sc = _random_layout_scenario(seed)
    tilt = math.radians(sc.limits.tilt_max_deg) * rng.uniform(0.3, 0.95)
    tilt_axis = np.array([*rng.normal(size=2), 0.0])
    tilt_axis /= np.linalg.norm(tilt_axis)
    yaw = rng.uniform(-math.pi, math.pi)
    R0 = exp_so3(yaw * E3) @ exp_so3(tilt * tilt_axis)
    from scipy.spatial.transform import Rotation

    sc = with_overrides(
        sc,
        **{
            "duration_s": 6.0,
            "initial.position_m": tuple(rng.uniform(-8, 8, 3)),
            "initial.attitude_rotvec_rad": tuple(Rotation.from_matrix(R0).as_rotvec()),
            "initial.velocity_mps": tuple(rng.uniform(-1, 1, 3) / math.sqrt(3)),
        },
    )
    sim = Simulation(sc)
    res = sim.run()
    stats = res.controller_stats
    assert res.counters.error is None and res.counters.diverged_reason is None
    assert stats["failures"]["status"] == 0 and stats["failures"]["nan"] == 0
    assert stats["fallback_terminal_law_steps"] == 0
    # the solution at every step is the MPC's, inside U (projection changes nothing)
    assert np.all(res.trajectory["u_unclipped_excess_max"] <= 1e-6)


def test_time_budget_fallbacks_shifted_then_terminal_law():
    """A budget no solve can meet: every later step falls back, first on the shifted
    previous solution for at most shifted_fallback_max_s, then on the terminal laws;
    never outside U."""
    sc = with_overrides(
        load_scenario("paper-flight"),
        **{
            "duration_s": 2.0,
            "controller.gmpc.time_budget_s": 1e-9,
            "controller.gmpc.enforce_time_budget": True,
        },
    )
    sim = Simulation(sc)
    res = sim.run()
    st = res.controller_stats
    steps = res.counters.outer_steps
    assert st["failures"]["timeout"] == steps - 1  # the first solve is exempt
    # the previous plan is flown open loop for N - 1 MPC steps at most, and for at most
    # shifted_fallback_max_s since the last good solve (outer steps of 0.02 s)
    g = sc.controller.gmpc
    open_loop_s = min((g.horizon_steps - 1) * g.step_s, g.shifted_fallback_max_s)
    shifted = int(np.ceil(open_loop_s / 0.02)) - 1
    assert st["fallback_shifted_steps"] == pytest.approx(shifted, abs=1)
    assert st["fallback_terminal_law_steps"] == steps - 1 - st["fallback_shifted_steps"]
    fb = res.trajectory["fallback"]
    assert fb[0] == 0 and set(np.unique(fb[1:])) == {1.0, 2.0}
    assert np.all(res.trajectory["u_excess_torque_nm"] <= 1e-9)
    assert np.all(res.trajectory["u_excess_fh_n"] <= 1e-9)
    assert np.all(res.trajectory["u_excess_fz_n"] <= 1e-9)


def test_failed_solve_uses_the_shifted_previous_solution(monkeypatch):
    sc = with_overrides(load_scenario("paper-flight"), **{"duration_s": 1.0})
    sim = Simulation(sc)
    c = sim.controller
    real = c.trans.solve

    def flaky():  # QP failures at two steps mid-run
        return SolveStatus.QP_FAILURE if c._steps in (30, 31) else real()

    monkeypatch.setattr(c.trans, "solve", flaky)
    res = sim.run()
    st = res.controller_stats
    assert st["failures"]["status"] >= 1
    assert st["fallback_shifted_steps"] == st["failures"]["status"]
    assert st["fallback_terminal_law_steps"] == 0
    assert res.counters.error is None


def test_track_6d_tracks_position_and_attitude_independently(tmp_path):
    sc = with_overrides(load_scenario("track-6d"), **{"duration_s": 24.0})  # ramp + one lap
    s = run_to_dir(sc, tmp_path, plots=False)
    assert s["status"] == "converged"
    assert s["tracking_rms_position_m"] < 0.1
    assert s["tracking_rms_attitude_deg"] < 2.0
    assert s["max_input_violation"] <= 1e-6


def test_generated_code_is_cached_per_shape():
    from iap.control.gmpc.acados_solver import AcadosChannelSolver, cache_root

    a = AcadosChannelSolver(rotational_ocp(), 20, "rot")
    b = AcadosChannelSolver(rotational_ocp(), 20, "rot")
    assert not b.built_now and b.build_time_s == a.build_time_s > 0
    assert (cache_root() / a.name / "BUILT").exists()
    import iap

    source_tree = Path(iap.__file__).resolve().parents[2]
    assert source_tree not in cache_root().resolve().parents  # outside the source tree


def test_real_time_iteration_tracks_the_converged_solution():
    """One SQP-RTI step per control period gives (almost) IPOPT's converged solution of
    the identical problem: the closed loops agree to well below a newton."""
    from iap.control.gmpc.controller import GmpcController

    sc = with_overrides(load_scenario("paper-flight"), **{"duration_s": 1.0})
    rti = Simulation(sc).run().trajectory
    sim = Simulation(sc)
    sim.controller = GmpcController(sim.model, sim.bounds, sc, sim.reference, backend="ipopt")
    conv = sim.run()
    assert conv.controller_stats["failures"] == {"status": 0, "nan": 0, "timeout": 0}
    cols = [f"u_cmd_{s}" for s in ("fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm")]
    diff = max(np.abs(rti[c] - conv.trajectory[c]).max() for c in cols)
    assert diff < 0.05


class _FakeChannel(StageLoops):
    """A ChannelBackend that records what it is given and fails on demand."""

    description, converges, failovers, build_time_s, built_now = "fake", False, 0, 0.0, False

    def __init__(self, ch, horizon, tag, hpipm_mode="SPEED"):
        self.name, self.N, self.nx, self.nu = f"fake_{hpipm_mode}", horizon, 2, 1
        self.data, self.status, self.iterate, self.solves = {}, SolveStatus.OK, None, 0

    def set_cost(self, stage, field, value):
        self.data["cost", stage, field] = np.array(value)

    def set_constraint(self, stage, field, value):
        self.data["constraint", stage, field] = np.array(value)

    def set_matrix(self, stage, field, value):
        self.data["matrix", stage, field] = np.array(value)

    def set_params(self, stage, p):
        self.data["params", stage] = np.array(p)

    def set_x0(self, x0):
        self.data["x0"] = np.array(x0)

    def set_iterate(self, X, U):
        self.iterate = (np.array(X), np.array(U))

    def solve(self):
        self.solves += 1
        return self.status

    def get_iterate(self):
        return self.iterate

    def get_u0(self):
        return self.iterate[1][0]

    def terminal_slack(self):
        return np.zeros(1)

    def terminal_multipliers(self):
        return np.zeros(1)

    def reset_memory(self):
        self.iterate = None


def test_failover_replays_the_step_into_the_robust_twin(monkeypatch):
    from iap.control.gmpc import acados_solver

    monkeypatch.setattr(acados_solver, "AcadosChannelSolver", _FakeChannel)
    pair = acados_solver.FailoverChannelSolver(rotational_ocp(), 3, "t")
    assert isinstance(pair, ChannelBackend) and isinstance(pair.fast, ChannelBackend)
    pair.set_cost(3, "W", np.eye(2))
    pair.set_constraint(1, "lbu", [-1.0])
    pair.set_matrix(0, "D", np.ones((1, 1)))
    pair.set_params(2, np.arange(3.0))
    pair.set_x0([1.0, 2.0])
    pair.set_params_stages(np.arange(12.0).reshape(4, 3) + 10)  # stage 2's again, then
    pair.set_params(2, np.arange(3.0) + 1)  # the latest value counts
    pair.set_stage_constraints([0, 2], "D", np.full((2, 1, 1), 7.0))
    pair.set_stage_constraints([1, 2], "ug", np.array([[3.0], [4.0]]))
    pair.set_constraint(3, "ug", [5.0, 6.0])  # the terminal stage's, of its own shape
    pair.set_iterate(np.zeros((4, 2)), np.full((3, 1), 0.5))
    assert pair.solve() is SolveStatus.OK and pair.failovers == 0
    assert ("cost", 3, "W") in pair.safe.data and len(pair.safe.data) == 1  # cost: both
    pair.fast.status = SolveStatus.QP_FAILURE
    assert pair.solve() is SolveStatus.OK and pair.failovers == 1
    assert pair.safe.data.keys() == pair.fast.data.keys()  # the step replayed, every value
    for key, value in pair.fast.data.items():
        assert np.array_equal(pair.safe.data[key], value), key
    assert pair.get_u0() == 0.5 and pair.fast.iterate is not None  # fast continues
    pair.safe.status = SolveStatus.NAN
    assert pair.solve() is SolveStatus.NAN and pair.failovers == 2


def test_the_twin_goes_on_with_the_step_it_took_over(monkeypatch):
    """A step of several SQP iterations (the first step's converged solve) whose QP the
    fast solver failed: the twin, having taken one, takes the next ones too while
    nothing is set in between, instead of the fast solver failing each in turn (and
    the whole record replayed each time). Any new data ends it."""
    from iap.control.gmpc import acados_solver

    monkeypatch.setattr(acados_solver, "AcadosChannelSolver", _FakeChannel)
    pair = acados_solver.FailoverChannelSolver(rotational_ocp(), 3, "t")
    pair.set_x0([1.0, 2.0])
    pair.set_iterate(np.zeros((4, 2)), np.full((3, 1), 0.5))
    pair.fast.status = SolveStatus.QP_MAX_ITER
    assert pair.solve() is SolveStatus.OK and (pair.fast.solves, pair.safe.solves) == (1, 1)
    for _ in range(3):  # the step's next SQP iterations
        assert pair.solve() is SolveStatus.OK
    assert (pair.fast.solves, pair.safe.solves, pair.failovers) == (1, 4, 1)
    assert pair.fast.iterate is not None  # kept warm with the twin's iterate
    pair.set_x0([1.0, 2.5])  # the next step: the fast solver first again
    assert pair.solve() is SolveStatus.OK
    assert (pair.fast.solves, pair.safe.solves, pair.failovers) == (2, 5, 2)
    pair.fast.status = SolveStatus.OK
    pair.set_iterate(np.zeros((4, 2)), np.full((3, 1), 0.5))
    assert pair.solve() is SolveStatus.OK and (pair.fast.solves, pair.safe.solves) == (3, 5)
    pair.fast.status = SolveStatus.QP_FAILURE
    pair.set_iterate(np.zeros((4, 2)), np.full((3, 1), 0.5))
    assert pair.solve() is SolveStatus.OK and pair.failovers == 3
    pair.safe.status = SolveStatus.NAN  # a twin that fails too: the fast one next
    assert pair.solve() is SolveStatus.NAN and (pair.fast.solves, pair.safe.solves) == (5, 8)


def test_the_twin_solves_the_step_without_the_terminal_rows_curvature(monkeypatch):
    """The translational terminal row's curvature (stage N's curv_lam) is the fast
    path's: the robust twin, replaying a step the fast solver failed, gets every
    parameter but that one, which it takes as 0 (the plain Gauss-Newton QP)."""
    from iap.control.gmpc import acados_solver

    monkeypatch.setattr(acados_solver, "AcadosChannelSolver", _FakeChannel)
    ocp = translational_ocp(0, "world")
    lam = ocp.layout.slices()["curv_lam"]
    pair = acados_solver.FailoverChannelSolver(ocp, 3, "t")
    P = np.arange(4.0 * ocp.p.shape[0]).reshape(4, -1) + 1.0
    pair.set_params_stages(P)
    pair.set_iterate(np.zeros((4, 2)), np.zeros((3, 1)))
    pair.fast.status = SolveStatus.QP_FAILURE
    assert pair.solve() is SolveStatus.OK and pair.failovers == 1
    for i in range(3):
        assert np.array_equal(pair.safe.data["params", i], P[i])
    expected = P[3].copy()
    expected[lam] = 0.0
    assert np.array_equal(pair.safe.data["params", 3], expected)
    assert np.array_equal(pair.fast.data["params", 3], P[3])


def test_a_qp_at_its_iteration_limit_is_not_taken_for_a_solution():
    """acados' SQP-RTI returns success when HPIPM stops at its iteration limit, though
    the iterate is then not the QP's solution (rows it carries may be violated). The
    solver reads the QP's own status: such a solve is QP_MAX_ITER, not usable, and the
    robust twin takes the step. Here the fast solver's tolerances cannot be met, so
    each of its translational QPs runs to the limit."""
    sim = Simulation(with_overrides(load_scenario("paper-flight"), duration_s=0.2))
    fast = sim.controller.trans.fast
    for field in ("qp_tol_stat", "qp_tol_eq", "qp_tol_ineq", "qp_tol_comp"):
        fast._solver.options_set(field, 1e-300)
    stats = sim.run().controller_stats
    assert fast.solve() is SolveStatus.QP_MAX_ITER and fast.last_qp() == (2, 50)
    assert not SolveStatus.QP_MAX_ITER.usable
    # every step's translational QP (the first step's later SQP iterations stay with
    # the twin that took its first; a re-solve with new rows tries the fast one again)
    assert stats["qp_failovers"] >= stats["solves"] >= 10
    assert stats["failures"] == {"status": 0, "nan": 0, "timeout": 0}  # the twin solved


def test_whole_horizon_transfers_fly_as_the_per_stage_calls(monkeypatch):
    """The one-call transfers of stage_io.c (every stage's parameters, a field of many
    stages' constraint rows) set what the per-stage calls set: the same flight, bit for
    bit, with acados' solvers sent stage by stage instead."""
    from iap.control.gmpc import acados_solver

    sc = with_overrides(load_scenario("paper-flight"), duration_s=1.0)
    batched = Simulation(sc).run().trajectory
    for name in ("set_params_stages", "set_stage_constraints"):
        monkeypatch.setattr(acados_solver.AcadosChannelSolver, name, getattr(StageLoops, name))
    per_stage = Simulation(sc).run().trajectory
    assert batched.keys() == per_stage.keys()
    for col in (c for c in batched if c != "solve_time_ms"):  # wall time differs
        assert np.array_equal(batched[col], per_stage[col], equal_nan=True), col


def test_solver_codes_map_to_their_own_meaning():
    from iap.control.gmpc.acados_solver import acados_status
    from iap.control.gmpc.ipopt_solver import ipopt_status

    assert [acados_status(c) for c in range(5)] == [
        SolveStatus.OK,
        SolveStatus.NAN,
        SolveStatus.MAX_ITER,
        SolveStatus.MIN_STEP,
        SolveStatus.QP_FAILURE,
    ]
    assert acados_status(5) is SolveStatus.ERROR  # ACADOS_READY: never a solve's result
    assert (
        ipopt_status("Solve_Succeeded").usable and ipopt_status("Solved_To_Acceptable_Level").usable
    )
    assert ipopt_status("Maximum_Iterations_Exceeded") is SolveStatus.NOT_CONVERGED
    assert ipopt_status("Infeasible_Problem_Detected") is SolveStatus.INFEASIBLE
    assert ipopt_status("Maximum_CpuTime_Exceeded") is SolveStatus.TIMEOUT
    assert ipopt_status("Something_New") is SolveStatus.ERROR
    usable = {s for s in SolveStatus if s.usable}
    assert usable == {SolveStatus.OK, SolveStatus.ACCEPTABLE, SolveStatus.MAX_ITER}
    assert not StepStatus(SolveStatus.OK, SolveStatus.QP_FAILURE).usable
