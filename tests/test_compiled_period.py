"""A whole outer period in one compiled call (iap.dynamics.period_kernel) gives the run the
per-chunk path gives (``Simulation(..., compiled_period=False)``).

- the compiled sub-UAV attitude law is bit-identical to SubUavAttitudeController.torque;
- paper-flight (geometric 4 s, gmpc 2 s) and paper-sim (geometric 2 s, its disturbance)
  fly the same trajectory and counters either way, every period of the fast run compiled;
- so do odd loop rates (a 1-step chunk; inner instants every other chunk and a run that
  ends inside a chunk) and motor faults: one starting inside a period (that period is
  stepped per chunk) and detected inside a later one (telemetry, and the motion residual),
  and ones starting with a period (a stuck thrust; a lost one whose joint hits its limit);
- a [bus] or a mirrored link is stepped per chunk.

The trajectories are compared to 1e-9; on the machine this was written on they are
bit-identical (the arithmetic is the same, operation for operation).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from iap.control.sub_uav_attitude import SubUavAttitudeController
from iap.dynamics.period_kernel import attitude_torque_into
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.link import IdealLink, MirroredLink
from iap.sim.loop import SimResult, Simulation
from iap.so3 import exp_so3

GEOMETRIC = {"controller.kind": "geometric"}
TOL = 1e-9


def _fly(sc, **kw) -> SimResult:
    return Simulation(sc, **kw).run()


def _assert_same_run(fast: SimResult, slow: SimResult) -> None:
    """Every trajectory column but the MPC's solve time to TOL, the counters and the
    motor-fault summary equal."""
    assert fast.counters.error is None and slow.counters.error is None
    assert sorted(fast.trajectory) == sorted(slow.trajectory)
    for name, col in fast.trajectory.items():
        if name == "solve_time_ms":
            continue
        np.testing.assert_allclose(col, slow.trajectory[name], rtol=0, atol=TOL, err_msg=name)
    a, b = dataclasses.asdict(fast.counters), dataclasses.asdict(slow.counters)
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], float):
            assert a[key] == pytest.approx(b[key], rel=0, abs=TOL), key
        else:
            assert a[key] == b[key], key
    assert fast.simulated_s == slow.simulated_s
    assert fast.faults == slow.faults


def _both_ways(sc) -> tuple[SimResult, SimResult]:
    fast, slow = _fly(sc), _fly(sc, compiled_period=False)
    assert slow.compiled_periods == 0
    _assert_same_run(fast, slow)
    return fast, slow


def _periods(sc) -> int:
    """Outer periods with physics steps in them (the last one may be cut by duration_s)."""
    dt = sc.simulation.physics_step_s
    n_steps, every = round(sc.duration_s / dt), round(1.0 / (sc.controller.rate_hz * dt))
    return -(-n_steps // every)


def test_compiled_attitude_law_is_the_python_one_bit_for_bit():
    rng = np.random.default_rng(7)
    n = 6
    J = np.array(
        [np.diag(rng.uniform(0.01, 0.03, 3)) + 1e-3 * rng.normal(size=(3, 3)) for _ in range(n)]
    )
    law = SubUavAttitudeController(J, rng.uniform(0.2, 2.0, n), 25.0, 0.9)
    params = law.compiled_params()
    out, scratch = np.empty((n, 3)), np.empty((3, 3))
    clipped = 0
    for _ in range(500):
        R = np.array([exp_so3(rng.normal(size=3)) for _ in range(n + 1)])
        R_d = np.array([exp_so3(rng.normal(size=3)) for _ in range(n)])
        x = rng.normal(size=9 + 4 * n) * rng.uniform(0.01, 10.0)
        want = law.torque(R[1:], x[9 : 9 + 3 * n].reshape(n, 3), R_d)
        attitude_torque_into(R, x, n, params, R_d, out, scratch)
        assert np.array_equal(out.view(np.int64), want.view(np.int64))
        clipped += int(np.any(np.abs(want) == law.torque_max_nm))
    assert clipped > 50  # the clip was exercised too


@pytest.mark.parametrize(
    ("name", "overrides"),
    [
        ("paper-flight", {"duration_s": 4.0, **GEOMETRIC}),
        ("paper-flight", {"duration_s": 2.0}),  # gmpc, the scenario's controller
        ("paper-sim", {"duration_s": 2.0, **GEOMETRIC}),
    ],
    ids=["paper-flight-geometric", "paper-flight-gmpc", "paper-sim-geometric"],
)
def test_reference_flights_are_the_same_either_way(name, overrides):
    sc = with_overrides(load_scenario(name), **overrides)
    if name == "paper-sim":
        assert sc.disturbance.force_random_walk_n_per_sqrt_s > 0  # its RNG is in the loop
    fast, _ = _both_ways(sc)
    assert fast.compiled_periods == _periods(sc) == round(sc.duration_s * 50)


@pytest.mark.parametrize(
    "overrides",
    [
        {"controller.rate_hz": 40.0, "duration_s": 1.0},  # 25-step period: 1-step chunks
        # inner instants every other 4-step chunk; ends 2 steps into a chunk
        {"sub_uav_control.rate_hz": 125.0, "duration_s": 1.0102},
    ],
    ids=["chunk-of-one-step", "inner-every-other-chunk"],
)
def test_odd_loop_rates_are_the_same_either_way(overrides):
    sc = with_overrides(load_scenario("paper-flight"), **GEOMETRIC, **overrides)
    fast, _ = _both_ways(sc)
    assert fast.compiled_periods == _periods(sc) > 0


@pytest.mark.parametrize("source", ["telemetry", "both"])
def test_a_motor_fault_is_the_same_either_way(source):
    """Sub-UAV 1 lost 2 ms into a period (that period per chunk), detected inside a later
    one (the detectors read the compiled period's telemetry afterwards, in order)."""
    sc = with_overrides(
        load_scenario("paper-sim"),
        duration_s=3.0,
        fault=[{"sub_uav": 1, "at_s": 1.002, "kind": "thrust_lost"}],
        **GEOMETRIC,
        **{"fault_detection.source": source},
    )
    fast, _ = _both_ways(sc)
    assert fast.compiled_periods == _periods(sc) - 1
    assert fast.faults is not None
    (record,) = fast.faults["records"]
    detected = record["detected_at_s"]
    assert detected is not None and round(detected * 1000) % 20 != 0  # mid-period
    assert record["reaction"].startswith("excluded")


@pytest.mark.parametrize(
    "fault",
    [
        {"sub_uav": 2, "at_s": 1.0, "kind": "thrust_stuck"},  # at the thrust it has then
        {"sub_uav": 1, "at_s": 0.5, "kind": "thrust_lost"},  # passive: hits its joint limit
    ],
    ids=["stuck", "lost"],
)
def test_a_motor_fault_at_a_period_start_is_the_same_either_way(fault):
    """paper-flight, the sub-UAV's attitude torque lost too; the fault starts with a
    period, so every period is compiled."""
    fault = fault | {"attitude_torque_lost": True}
    sc = with_overrides(load_scenario("paper-flight"), duration_s=2.0, fault=[fault], **GEOMETRIC)
    fast, _ = _both_ways(sc)
    assert fast.compiled_periods == _periods(sc)
    if fault["kind"] == "thrust_lost":
        assert fast.counters.joint_limit_contact_s > 0.1  # counted from the kernel's flags


def test_a_bus_link_is_stepped_per_chunk():
    sc = with_overrides(load_scenario("paper-flight"), duration_s=1.0, bus={}, **GEOMETRIC)
    result = _fly(sc)
    assert result.counters.error is None and result.simulated_s == 1.0
    assert result.bus is not None and result.compiled_periods == 0


def test_a_mirrored_link_is_stepped_per_chunk_and_flies_the_same():
    sc = with_overrides(load_scenario("paper-flight"), duration_s=1.0, **GEOMETRIC)
    seen: list[float] = []
    mirrored = MirroredLink(IdealLink(), lambda t, R, T: seen.append(t))
    slow = Simulation(sc).run(link=mirrored)
    assert slow.compiled_periods == 0 and len(seen) == slow.counters.outer_steps
    fast = _fly(sc)
    assert fast.compiled_periods == _periods(sc)
    _assert_same_run(fast, slow)
