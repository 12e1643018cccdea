"""Tests of iap.model.capability: is U (eq. 6) inside the producible wrench set B f (eq. 5)?"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from iap.model.capability import (
    ALPHA_MAX,
    CapabilityReport,
    check_wrench_capability,
    solve_max_alpha,
)
from iap.model.platform import PlatformModel
from iap.model.wrench_set import WrenchBounds
from iap.so3 import exp_so3

G = 9.81


def star(cone_deg: float = 55.0, thrust_max: float = 30.0, thrust_min: float = 0.5, n: int = 3):
    """The prototype: n sub-UAVs (1.58 kg) on a 0.5 m circle, MP 1.5 kg."""
    ang = 2.0 * np.pi * np.arange(n) / n
    return PlatformModel(
        mp_mass_kg=1.5,
        mp_inertia_kgm2=np.diag([0.03, 0.03, 0.05]),
        sub_mass_kg=np.full(n, 1.58),
        sub_inertia_kgm2=np.array([np.diag([0.015, 0.015, 0.028])] * n),
        joint_in_mp_m=np.column_stack([0.5 * np.cos(ang), 0.5 * np.sin(ang), np.zeros(n)]),
        thrust_min_n=np.full(n, thrust_min),
        thrust_max_n=np.full(n, thrust_max),
        joint_cone_rad=np.full(n, math.radians(cone_deg)),
        motor_time_constant_s=np.full(n, 0.03),
        sub_torque_max_nm=np.full(n, 0.5),
        gravity_mps2=G,
    )


def bounds_for(model, tau_m, F_h, F_z, frame="world"):
    return WrenchBounds(tau_m, F_h, F_z, model.mass_total_kg * model.gravity_mps2, frame)


def check_forces(model, f, target, tol=1e-6):
    """B f reproduces target and every f_i satisfies the inner set (to tol, relative)."""
    f = np.asarray(f).reshape(model.n, 3)
    B = model.allocation_matrix
    scale = max(1.0, np.abs(target).max())
    assert np.abs(B @ f.ravel() - target).max() <= tol * scale
    for i, fi in enumerate(f):
        a = -fi[2]
        tmax = model.thrust_max_n[i]
        assert a >= model.thrust_min_n[i] - tol * tmax
        assert np.hypot(fi[0], fi[1]) <= math.tan(model.joint_cone_rad[i]) * a + tol * tmax
        assert np.linalg.norm(fi) <= tmax * (1 + tol)
        # the real (nonconvex) constraints hold too: angle to -e3 and |f_i| >= thrust_min
        ang = math.acos(np.clip(-fi[2] / np.linalg.norm(fi), -1.0, 1.0))
        assert ang <= model.joint_cone_rad[i] + 1e-6
        assert np.linalg.norm(fi) >= model.thrust_min_n[i] - tol * tmax


# (1) small bounds are producible ---------------------------------------------------------
def test_tiny_bounds_are_inside():
    m = star()
    rep = check_wrench_capability(m, bounds_for(m, 0.5, 1.0, 1.0), math.radians(35))
    assert isinstance(rep, CapabilityReport)
    assert rep.hover_feasible
    assert rep.inside and rep.margin > 0.5  # tiny U: several times over
    assert rep.n_samples >= 9 * 200  # grid samples plus the local refinement
    assert "inside" in rep.describe()


# (2) huge bounds are not -----------------------------------------------------------------
def test_huge_bounds_are_outside():
    m = star()
    rep = check_wrench_capability(m, bounds_for(m, 0.5, 1.0, 200.0), math.radians(35))
    assert rep.hover_feasible
    assert rep.margin < 0 and not rep.inside
    # 3 x 30 N can lift at most 90 N: going 200 N beyond 61.2 N hover reaches < 15%
    assert rep.margin < -0.85
    assert "NOT inside" in rep.describe()


def test_hover_infeasible_reports_minus_one():
    m = star(thrust_max=15.0)  # 3 x 15 N < m_t g = 61.2 N
    rep = check_wrench_capability(m, bounds_for(m, 0.5, 1.0, 1.0), 0.3)
    assert not rep.hover_feasible and rep.margin == -1.0 and not rep.inside


def test_samples_lie_on_the_boundary_of_U():
    from iap.model.capability import _attitudes, _bound_frame_samples, _to_body

    m = star()
    for frame in ("world", "body"):
        b = bounds_for(m, 6.0, 20.0, 20.0, frame)
        rng = np.random.default_rng(3)
        for R0 in _attitudes(math.radians(35), 5):
            for u in _to_body(b, _bound_frame_samples(b, 150, rng), R0):
                ex = b.excess(u, R0)
                assert ex.max() <= 1e-9 and ex.max() >= -1e-9  # in U, on its boundary


# (3) independent cross-check of one sample ----------------------------------------------
def slsqp_max_alpha(model, u_h, u, f0):
    """max alpha by SLSQP on smooth (squared) forms of the same constraints."""
    n = model.n
    B = model.allocation_matrix
    d = u - u_h
    tan2 = np.tan(model.joint_cone_rad) ** 2

    def cons_ineq(x):
        f = x[:-1].reshape(n, 3)
        a = -f[:, 2]
        return np.concatenate(
            [
                a - model.thrust_min_n,
                tan2 * a**2 - f[:, 0] ** 2 - f[:, 1] ** 2,
                model.thrust_max_n**2 - (f**2).sum(axis=1),
                [x[-1], ALPHA_MAX - x[-1]],
            ]
        )

    res = minimize(
        lambda x: -x[-1],
        np.concatenate([f0.ravel(), [0.0]]),
        jac=lambda x: np.concatenate([np.zeros(3 * n), [-1.0]]),
        method="SLSQP",
        constraints=[
            {"type": "eq", "fun": lambda x: B @ x[:-1] - u_h - x[-1] * d},
            {"type": "ineq", "fun": cons_ineq},
        ],
        options={"maxiter": 500, "ftol": 1e-12},
    )
    # SLSQP sometimes stops with "positive directional derivative" exactly at the
    # optimum (alpha on its cap); the caller checks feasibility and the value instead.
    assert res.success or res.status == 8, res.message
    return res.x[-1], res.x[:-1]


@pytest.mark.parametrize(
    "tau_m,F_h,F_z",
    [(0.5, 1.0, 1.0), (6.0, 20.0, 20.0)],
)
def test_worst_sample_cross_checked(tau_m, F_h, F_z):
    m = star(thrust_max=35.0)
    b = bounds_for(m, tau_m, F_h, F_z)
    rep = check_wrench_capability(m, b, math.radians(35), n_wrench_samples=60, n_attitudes=5)
    R0 = exp_so3(np.array(rep.worst_attitude_rotvec_rad))
    u_h = b.hover_wrench_body(R0)
    u = np.array(rep.worst_wrench_body)
    alpha, f = solve_max_alpha(m, u_h, u)
    assert alpha == pytest.approx(rep.margin + 1.0, rel=1e-6, abs=1e-7)
    # the solver's forces reproduce the wrench and satisfy every constraint
    check_forces(m, f, u_h + alpha * (u - u_h))
    if rep.inside:  # the sample u itself is producible: scale f back to alpha = 1
        t = 1.0 / alpha  # convex combination of the hover solution and f
        _, f_h = solve_max_alpha(m, u_h, u_h)
        check_forces(m, (1 - t) * f_h + t * f, u)
    # a different route: SLSQP from the minimum-norm hover allocation
    f0 = (m.allocation_pinv @ u_h).reshape(m.n, 3)
    alpha_sq, f_sq = slsqp_max_alpha(m, u_h, u, f0)
    assert alpha_sq == pytest.approx(alpha, rel=1e-4)
    check_forces(m, f_sq, u_h + alpha_sq * (u - u_h), tol=1e-5)


def test_solve_max_alpha_matches_a_hand_case():
    """Pure vertical: alpha* is set by the total thrust, 3 * 30 N (cones irrelevant)."""
    m = star()
    W = m.mass_total_kg * G
    u_h = np.array([0, 0, -W, 0, 0, 0.0])
    u = np.array([0, 0, -W - 10.0, 0, 0, 0.0])
    alpha, f = solve_max_alpha(m, u_h, u)
    assert alpha == pytest.approx((90.0 - W) / 10.0, rel=1e-6)
    check_forces(m, f, u_h + alpha * (u - u_h))
    # and down to the inner minimum thrust: 3 * 0.5 N
    u = np.array([0, 0, -W + 10.0, 0, 0, 0.0])
    alpha, f = solve_max_alpha(m, u_h, u)
    assert alpha == pytest.approx((W - 1.5) / 10.0, rel=1e-6)
    # hover infeasible: (nan, None)
    alpha, f = solve_max_alpha(star(thrust_max=15.0), u_h, u)
    assert math.isnan(alpha) and f is None


def test_cone_limits_body_horizontal_force():
    """Equal forces on the symmetric star give no torque: alpha* = tan(c) m_t g / F_h."""
    m = star(thrust_max=100.0)
    W = m.mass_total_kg * G
    u_h = np.array([0, 0, -W, 0, 0, 0.0])
    u = np.array([50.0, 0, -W, 0, 0, 0.0])
    alpha, f = solve_max_alpha(m, u_h, u)
    assert alpha == pytest.approx(math.tan(math.radians(55)) * W / 50.0, rel=1e-6)
    check_forces(m, f, u_h + alpha * (u - u_h))


def test_refinement_only_lowers_the_margin_and_stays_in_U():
    m = star(thrust_max=35.0)
    b = bounds_for(m, 6.0, 20.0, 20.0)
    tilt = math.radians(35)
    r0 = check_wrench_capability(m, b, tilt, n_wrench_samples=60, refine_evals=0)
    r1 = check_wrench_capability(m, b, tilt, n_wrench_samples=60)
    assert r0.n_samples == 9 * 60 and r1.n_samples > r0.n_samples
    assert r1.margin <= r0.margin + 1e-9
    assert r1.margin < r0.margin - 0.01  # the coarse grid misses the worst case
    rv = np.array(r1.worst_attitude_rotvec_rad)
    assert np.linalg.norm(rv) <= tilt + 1e-9 and abs(rv[2]) < 1e-9  # a pure tilt
    R0 = exp_so3(rv)
    assert np.abs(b.excess(np.array(r1.worst_wrench_body), R0)).max() <= 1e-7  # extreme of U
    alpha, _ = solve_max_alpha(m, b.hover_wrench_body(R0), np.array(r1.worst_wrench_body))
    assert alpha - 1.0 == pytest.approx(r1.margin, abs=1e-7)


# (4) monotonicity in the joint cone ------------------------------------------------------
def test_smaller_cone_reduces_margin():
    margins = []
    for cone in (55.0, 45.0, 40.0, 35.0):
        m = star(cone_deg=cone)
        b = bounds_for(m, 2.0, 10.0, 5.0)
        # on a fixed sample grid alpha* cannot rise when every cone shrinks (the inner
        # set only shrinks); the local refinement is path dependent, so it is off here
        rep = check_wrench_capability(m, b, math.radians(25), n_wrench_samples=80, refine_evals=0)
        assert rep.hover_feasible
        margins.append(rep.margin)
    assert all(b <= a + 1e-7 for a, b in zip(margins, margins[1:], strict=False)), margins
    assert margins[-1] < margins[0] - 0.05, margins


def test_body_frame_bounds_do_not_depend_on_attitude():
    m = star()
    b = bounds_for(m, 2.0, 10.0, 5.0, frame="body")
    r1 = check_wrench_capability(m, b, 0.0, n_wrench_samples=100, n_attitudes=1)
    r9 = check_wrench_capability(m, b, math.radians(35), n_wrench_samples=100, n_attitudes=9)
    # more random samples can only lower the minimum, never raise it above one attitude's
    assert r9.margin <= r1.margin + 1e-7
    assert r9.margin == pytest.approx(r1.margin, abs=0.05)


def test_deterministic():
    m = star()
    b = bounds_for(m, 6.0, 20.0, 20.0)
    r1 = check_wrench_capability(m, b, math.radians(35), n_wrench_samples=50, seed=4)
    r2 = check_wrench_capability(m, b, math.radians(35), n_wrench_samples=50, seed=4)
    assert r1.margin == r2.margin and r1.worst_wrench_body == r2.worst_wrench_body
