"""The Swarmlink bus in the closed loop, allocation without failed sub-UAVs, `iap bus`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import make_model, star_joints

from iap.allocation.constrained import ConstrainedAllocator
from iap.allocation.min_norm import MinNormAllocator
from iap.analysis.metrics import summarize
from iap.cli.app import main
from iap.errors import ScenarioError
from iap.scenario.loader import load_scenario, with_overrides
from iap.sim.loop import Simulation


def _fly(sc):
    sim = Simulation(sc)
    return summarize(sim.run(), sim.model, sim.bounds)


def _paper_flight(**overrides):
    """paper-flight with the stand-alone geometric law: deterministic and fast, so the
    difference to the ideal link is the bus's alone."""
    return with_overrides(
        load_scenario("paper-flight"), **{"controller.kind": "geometric"}, **overrides
    )


@pytest.fixture(scope="module")
def paper_flight_pair():
    sc = _paper_flight()
    return _fly(sc), _fly(with_overrides(sc, bus={}))


def test_paper_flight_converges_through_the_bus(paper_flight_pair):
    ideal, bus = paper_flight_pair
    assert "bus" not in ideal
    assert bus["status"] == "converged"
    assert abs(bus["settling_time_s"] - ideal["settling_time_s"]) <= 0.5
    b = bus["bus"]
    json.dumps(b)  # summary.json material
    assert 0.02 < b["load"] < 0.2  # 3 sub-UAVs at 50 Hz on 1 Mbit/s classic
    lat = b["setpoint_latency_s"]
    assert lat["n"] == pytest.approx(25.0 * 50, abs=2)
    assert 0.0 < lat["p50"] <= lat["p99"] <= lat["max"] < 1e-3
    assert b["applied_latency_s"]["max"] == pytest.approx(0.004)  # next 4 ms loop instant
    assert b["events_total"] == 0 and b["error_frames"] == 0 and not b["failed_sub_uavs"]
    assert b["counts"]["sub1"]["groups_applied"] >= 1249


def test_fd_with_authentication_in_the_loop():
    sc = _paper_flight(duration_s=2.0, bus={"kind": "fd", "auth": {"enabled": True}})
    s = _fly(sc)
    b = s["bus"]
    assert s["status"] != "error" and b["auth"]
    assert b["counts"]["master"]["rx_frames"] > 300
    assert not any(k.startswith("rx_rejected") for c in b["counts"].values() for k in c)


def test_bit_errors_and_bus_off_in_the_loop_are_survived_and_counted():
    sc = _paper_flight(
        duration_s=2.0,
        bus={"faults": {"bit_error_rate": 2e-5, "bus_off_node": 2, "bus_off_at_s": 1.0}},
    )
    s = _fly(sc)
    b = s["bus"]
    assert s["status"] != "error"
    assert b["error_frames"] >= 32  # the faulty transceiver's attempts, plus random bit errors
    offs = b["bus_off_events"]  # a 20 ms transceiver fault: bus-off, recovery, maybe again
    assert offs and {e["node"] for e in offs} == {"sub2"}
    assert 1.0 <= offs[0]["t_s"] < 1.02
    assert b["failed_sub_uavs"] == []  # offline for less than the node timeout
    c = b["counts"]["sub2"]
    assert c["bus_off"] == c["bus_off_recovered"] == len(offs)


def test_silent_sub_uav_is_excluded_when_the_rest_keeps_rank_6():
    sc = with_overrides(
        load_scenario("paper-sim"),
        duration_s=3.0,
        **{"controller.kind": "geometric"},
        bus={"faults": {"silent_sub_uav": 2, "silent_from_s": 1.0}},
    )
    s = _fly(sc)
    b = s["bus"]
    assert s["status"] != "error" and np.isfinite(s["final_position_error_m"])
    assert b["failed_sub_uavs"] == [2] and b["excluded_sub_uavs"] == [2]
    kinds = [e["kind"] for e in b["events"] if e["node"] == "master"]
    assert kinds[:3] == ["node_suspect", "node_failed", "sub_uav_excluded"]
    t_fail = next(e["t_s"] for e in b["events"] if e["kind"] == "node_failed")
    assert 1.0 + 1.5 - 0.02 < t_fail <= 1.0 + 1.5 + 0.02 + 0.004 + 1e-9  # node_dead_s
    assert b["counts"]["sub2"].get("emergency_received", 0) == 0  # never killed
    assert s["faults"][0]["reaction"].startswith("dead at")


def test_silent_sub_uav_of_three_cannot_be_excluded_controlled_descent():
    sc = _paper_flight(duration_s=2.5, bus={"faults": {"silent_sub_uav": 1, "silent_from_s": 0.5}})
    s = _fly(sc)
    b = s["bus"]
    assert s["status"] == "landed", s["message"]
    assert b["failed_sub_uavs"] == [1] and b["exclusion_impossible"]
    assert b["descent"]["cause"].startswith("sub-UAV 1: the rest cannot keep rank(B) = 6")
    assert not any(e["kind"] == "emergency_sent" for e in b["events"])  # no KILL, no LAND
    assert "controlled descent" in s["message"] and "silent from 0.5 s" in s["message"]


@pytest.mark.parametrize("allocator", [MinNormAllocator, ConstrainedAllocator])
def test_an_excluded_sub_uav_gets_no_force_and_the_rest_still_produce_u0(allocator):
    six = make_model(star_joints(6))
    alloc = allocator(six)
    u0 = np.array([1.0, -2.0, -60.0, 0.5, -0.3, 0.2])
    assert alloc.exclude(1)
    f = alloc.forces(u0)
    assert np.allclose(f[1], 0.0)
    assert np.allclose(six.allocation_matrix @ f.ravel(), u0, atol=1e-9)
    a = alloc.allocate(u0, np.eye(3))
    assert a.thrust_n[1] == 0.0 and np.allclose(a.attitude_cmd[1], np.eye(3))
    three = allocator(make_model(star_joints(3)))
    assert not three.exclude(0) and three.excluded == []


def test_bus_schema_errors():
    sc = load_scenario("paper-flight")
    with pytest.raises(ScenarioError, match="bus.auth.enabled.*kind = 'fd'"):
        with_overrides(sc, bus={"auth": {"enabled": True}})
    with pytest.raises(ScenarioError, match="bus.faults.silent_sub_uav.*1..3"):
        with_overrides(sc, bus={"faults": {"silent_sub_uav": 5}})
    with pytest.raises(ScenarioError, match="bus.master_timeout_s.*two setpoint periods"):
        with_overrides(sc, bus={"setpoint_rate_hz": 10.0})
    with pytest.raises(ScenarioError, match="bus.nominal_bitrate_bps"):
        with_overrides(sc, bus={"nominal_bitrate_bps": 800_000})


def test_iap_bus_command(capsys, tmp_path):
    out_json = tmp_path / "bus.json"
    assert (
        main(
            [
                "bus",
                "paper-flight",
                "--kind",
                "fd",
                "--setpoint-rate",
                "250",
                "--telemetry-rate",
                "250",
                "--duration",
                "0.5",
                "--json",
                str(out_json),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "bus load:" in text and "p99" in text and "worst case (analysis)" in text
    res = json.loads(out_json.read_text())
    assert 0.05 < res["simulation"]["load"] < 0.5
    assert res["analysis"]["load_typical"] <= res["analysis"]["load_worst"]
    lat = res["simulation"]["setpoint_latency_s"]
    assert lat["max"] <= res["analysis"]["setpoint_latency_worst_s"]  # the bound holds
    assert main(["bus", "paper-flight", "--auth"]) == 2
    assert "bus.auth.enabled" in capsys.readouterr().err


@pytest.mark.parametrize("allocator", [MinNormAllocator, ConstrainedAllocator])
def test_a_readmitted_sub_uav_is_allocated_again(allocator):
    six = make_model(star_joints(6))
    alloc = allocator(six)
    u0 = np.array([1.0, -2.0, -60.0, 0.5, -0.3, 0.2])
    f_all = alloc.forces(u0)
    assert alloc.exclude(1) and np.allclose(alloc.forces(u0)[1], 0.0)
    assert alloc.include(1) and alloc.excluded == [] and list(alloc.kept) == list(range(6))
    assert np.allclose(alloc.forces(u0), f_all, atol=1e-6)  # as before the exclusion
    assert not alloc.include(1)  # not excluded: nothing to re-admit


def test_hover_check_of_the_remaining_sub_uavs():
    from iap.bus.link import HOVER_THRUST_MARGIN, remaining_can_hover

    six = make_model(star_joints(6))  # a hexagon minus one: 5 x 35 N hold it
    assert remaining_can_hover(six, [1]) == (True, "")
    four = make_model(star_joints(4))  # a square minus one: two collinear carry it all
    ok, why = remaining_can_hover(four, [1])
    assert not ok and f"{HOVER_THRUST_MARGIN:g} x the weight" in why
