"""Every Swarmlink fault injected on the python-can virtual bus: detection time and reaction.

Times are simulated (the rig steps every node every 4 ms), so the bounds are exact.
"""

from __future__ import annotations

import can
import numpy as np
import pytest
from bus_rig import TICK_S, Rig, virtual_bus

from iap.bus.dbc import Command, NodeMode
from iap.bus.events import EventKind
from iap.bus.faults import FaultSpec
from iap.bus.master import DetectorState
from iap.bus.node import NodeConfig
from iap.bus.slave import FAILSAFE_HOLD_S

CFG = NodeConfig()  # timeouts 0.1 s, telemetry 50 Hz, heartbeat 10 Hz, resend margin 6 ms


def test_random_loss_lost_setpoints_are_detected_and_resent():
    # groups every 100 ms, so a re-send (after the next telemetry) is what recovers; the
    # master timeout spans more than two group periods (the schema enforces that)
    cfg = NodeConfig(master_timeout_s=0.35)
    rig = Rig(
        n=3,
        faults={"sub1": FaultSpec(rx_loss_probability=0.2)},
        setpoint_period_s=0.1,
        seed=4,
        config=cfg,
    )
    rig.run_until(4.0)
    s1 = rig.slaves[0]
    resends = [e for e in rig.events_of(EventKind.SETPOINT_RESENT) if e.address == 0]
    assert rig.buses[1].counts["rx_lost"] > 0
    assert resends, "a lost setpoint or commit must be re-sent"
    for e in resends:  # detected by the next telemetry after the margin
        delay = e.t_s - rig.release_s[e.group]
        assert (
            CFG.resend_margin_s
            < delay
            <= 1 / CFG.telemetry_rate_hz + CFG.resend_margin_s + 2 * TICK_S
        )
    applied = s1.counts["groups_applied"]
    assert applied >= 0.8 * len(rig.sent)  # 64 % of groups get through without re-sends
    assert rig.slaves[1].counts["groups_applied"] >= len(rig.sent) - 1
    assert not rig.master.failed and s1.mode == NodeMode.ACTIVE
    rig.close()


def test_burst_loss_longer_than_the_timeout_gives_failsafe_then_resume():
    # mean burst 1 / 0.004 = 250 frames ~ 0.4 s of traffic at sub1 (it hears all frames)
    spec = FaultSpec(burst_enter_probability=0.002, burst_exit_probability=0.004)
    rig = Rig(n=3, faults={"sub1": spec}, seed=2)
    rig.run_until(6.0)
    s1 = rig.slaves[0]
    assert rig.buses[1].counts["rx_lost_burst"] > 100
    lost = rig.events_of(EventKind.MASTER_LOST, "sub1")
    assert lost, "a burst longer than master_timeout_s must trip the failsafe"
    for e in lost:
        assert CFG.master_timeout_s - 1e-4 <= e.silent_s <= CFG.master_timeout_s + TICK_S + 1e-4
    assert rig.master.counts["resume_sent"] >= 1
    assert s1.counts["mode_changed"] >= 1  # FAILSAFE -> ACTIVE on RESUME
    rig.run_until(rig.t + 0.3)
    if not rig.buses[1]._burst_bad:
        assert s1.mode == NodeMode.ACTIVE
    rig.close()


def _commit_masks(rig, t_from):
    sniff = virtual_bus(rig.channel)
    masks = []
    rig.run_until(t_from)
    while sniff.recv(0) is not None:
        pass

    def grab(r):
        while (m := sniff.recv(0)) is not None:
            if m.arbitration_id == r.codec.frame_id("COMMIT"):
                masks.append(int(r.codec.decode(m.arbitration_id, m.data).signals["node_mask"]))

    rig.run_until(rig.t + 0.2, grab)
    sniff.shutdown()
    return masks


def test_silent_sub_uav_is_suspect_then_dead_within_the_thresholds_never_killed():
    t_silent = 0.5
    rig = Rig(n=3, faults={"sub2": FaultSpec(silent_from_s=t_silent)})
    rig.run_until(t_silent + 0.2)
    period = CFG.telemetry_period_s
    sus = rig.first_event(EventKind.NODE_SUSPECT)
    assert sus is not None and sus.address == 1
    last_rx = rig.master.views[1].last_rx_s
    assert last_rx < t_silent
    # k1 whole periods missed: detected within node_timeout_s + one period + one instant
    assert CFG.node_timeout_s - period < sus.t_s - last_rx <= CFG.node_timeout_s + period + TICK_S
    assert rig.first_event(EventKind.NODE_FAILED) is None and rig.master.suspect == [1]
    rig.run_until(t_silent + CFG.node_dead_s + 0.1)
    e = rig.first_event(EventKind.NODE_FAILED)
    assert e is not None and e.address == 1
    assert CFG.node_dead_s - period < e.t_s - last_rx <= CFG.node_dead_s + period + TICK_S
    assert rig.master.failed == [1]
    # loss alone never kills: no EMERGENCY, it keeps its place in every COMMIT (the
    # allocation decides its thrust) and stays ACTIVE (its receiver still works)
    assert rig.first_event(EventKind.EMERGENCY_SENT) is None
    assert rig.slaves[1].mode == NodeMode.ACTIVE and rig.slaves[1].output()[1] > 0.0
    masks = _commit_masks(rig, rig.t)
    assert masks and all(m == 0b111 for m in masks)
    rig.close()


def test_dead_sub_uav_heard_again_is_readmitted_after_n_good_periods():
    rig = Rig(n=3, faults={"sub2": FaultSpec(bus_off_from_s=0.3, bus_off_duration_s=2.0)})
    rig.run_until(2.5)
    dead = rig.first_event(EventKind.NODE_FAILED)
    assert dead is not None and rig.master.failed == [1]  # heard again, not yet N periods
    rig.run_until(2.3 + CFG.readmit_periods * CFG.telemetry_period_s + 0.1)
    back = rig.first_event(EventKind.NODE_READMITTED)
    assert back is not None and back.address == 1 and rig.master.failed == []
    first_rx = min(
        e.t_s for e in rig.events_of(EventKind.BUS_OFF_RECOVERED, "sub2") if e.t_s >= 2.3
    )
    assert back.t_s - first_rx >= (CFG.readmit_periods - 1) * CFG.telemetry_period_s
    assert rig.slaves[1].mode == NodeMode.ACTIVE  # resumed, never killed
    rig.close()


def test_land_is_final_until_an_operator_resume():
    rig = Rig(n=3)
    rig.run_until(0.3)
    rig.master.land(rig.t, range(3))
    rig.run_until(1.0)
    for s in rig.slaves:
        assert s.mode == NodeMode.FAILSAFE and s.landing
        assert s.output()[1] == pytest.approx(9.5)  # failsafe descent thrust, level
    assert rig.master.counts["command_resume"] == 0  # no automatic RESUME
    for a in range(3):  # an automatic RESUME (arg 0) is refused
        rig.master.command(rig.t, a, Command.RESUME)
    rig.run_until(rig.t + 0.05)
    assert all(s.mode == NodeMode.FAILSAFE for s in rig.slaves)
    assert rig.first_event(EventKind.RESUME_IGNORED) is not None
    rig.master.operator_resume(rig.t)
    rig.run_until(rig.t + 0.1)
    assert all(s.mode == NodeMode.ACTIVE and not s.landing for s in rig.slaves)
    rig.close()


def test_master_loss_sends_every_slave_to_failsafe_within_the_timeout():
    t_silent = 0.4
    rig = Rig(n=3, faults={"master": FaultSpec(silent_from_s=t_silent)})
    rig.run_until(t_silent + 0.3)
    for s in rig.slaves:
        e = rig.first_event(EventKind.MASTER_LOST, s.name)
        assert e is not None
        assert e.t_s - t_silent <= CFG.master_timeout_s + TICK_S + 1e-9
        assert CFG.master_timeout_s - 1e-4 <= e.silent_s
        q, T = s.output()
        assert s.mode == NodeMode.FAILSAFE
        assert T == pytest.approx(s.thrust_n)  # first FAILSAFE_HOLD_S on the last setpoint
    rig.run_until(t_silent + CFG.master_timeout_s + FAILSAFE_HOLD_S + 2 * TICK_S)
    for s in rig.slaves:
        q, T = s.output()
        assert rig.first_event(EventKind.FAILSAFE_LEVEL, s.name) is not None
        assert T == pytest.approx(9.5)  # failsafe thrust
        assert q[1] == pytest.approx(0.0) and q[2] == pytest.approx(0.0)  # level
    rig.close()


def test_crc_detected_corruption_gives_error_frames_and_no_data_loss():
    rig = Rig(n=3, faults={"sub3": FaultSpec(rx_crc_error_probability=0.2)}, seed=1)
    rig.run_until(1.0)
    s3 = rig.slaves[2]
    assert s3.counts["rx_error_frame"] == rig.buses[3].counts["rx_crc_error"] > 0
    assert s3.counts["groups_applied"] >= len(rig.sent) - 1  # retransmitted copies arrive
    rig.close()


def test_corruption_past_the_crc_classic_is_counted_and_gross_errors_rejected():
    """Classic frames have no room for a MAC: only implausible values can be caught."""
    rig = Rig(n=3, faults={"sub1": FaultSpec(rx_corrupt_probability=0.5)}, seed=3)
    rig.run_until(1.0)
    s1 = rig.slaves[0]
    assert rig.buses[1].counts["rx_corrupted"] > 50
    q, _ = s1.output()
    assert np.linalg.norm(q) == pytest.approx(1.0)  # always a unit quaternion
    junk = virtual_bus(rig.channel)  # a corrupted SETPOINT with |(x, y, z)| > 1
    f = rig.codec.encode(
        "SETPOINT",
        {
            "q_x": 0.9,
            "q_y": 0.9,
            "q_z": 0.0,
            "thrust": 30.0,
            "group_seq": (rig.master.group + 1) % 16,
        },
        0,
    )
    before = s1.counts["rx_rejected_invalid"]
    junk.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False))
    s1.step(rig.t)
    assert s1.counts["rx_rejected_invalid"] == before + 1
    junk.shutdown()
    rig.close()


def test_corruption_past_the_crc_fd_with_mac_is_always_rejected():
    rig = Rig(
        n=3, fd=True, auth=True, faults={"sub1": FaultSpec(rx_corrupt_probability=0.5)}, seed=3
    )
    applied = []
    rig.run_until(
        2.0, lambda r: applied.append((r.slaves[0].applied_group, r.slaves[0].output()[1]))
    )
    s1 = rig.slaves[0]
    assert s1.counts["rx_rejected_mac"] > 20
    assert s1.counts["rx_rejected_invalid"] == 0  # nothing corrupted got as far as decoding
    lsb = rig.codec.message("SETPOINT").get_signal_by_name("thrust").scale
    for g, T in applied:  # every applied thrust is exactly one the master sent
        if g in rig.sent:
            assert abs(T - rig.sent[g][0][1]) <= 0.5 * lsb + 1e-9
    rig.close()


@pytest.mark.parametrize("duration_s,slaves_failsafe", [(0.05, False), (0.3, True)])
def test_master_bus_off_hold_and_resend_after_recovery(duration_s, slaves_failsafe):
    t_off = 0.5
    spec = FaultSpec(bus_off_from_s=t_off, bus_off_duration_s=duration_s)
    rig = Rig(n=3, faults={"master": spec})
    rig.run_until(t_off + duration_s + 0.3)
    off = rig.first_event(EventKind.BUS_OFF, "master")
    back = rig.first_event(EventKind.BUS_OFF_RECOVERED, "master")
    assert off is not None and t_off <= off.t_s <= t_off + TICK_S  # seen at the next instant
    assert back is not None and t_off + duration_s <= back.t_s <= t_off + duration_s + TICK_S
    # a group (the held one, or a new one due at that instant) goes out at once
    assert rig.first_event(EventKind.TX_RECOVERED).t_s == back.t_s
    assert rig.master.counts["group_resent"] <= 1
    assert not rig.master.failed  # its own bus-off is not the sub-UAVs' fault
    lost = [rig.first_event(EventKind.MASTER_LOST, s.name) for s in rig.slaves]
    assert all(lost) == slaves_failsafe and any(lost) == slaves_failsafe
    for s in rig.slaves:  # everyone back to ACTIVE (RESUME after a failsafe)
        assert s.mode == NodeMode.ACTIVE
        assert s.applied_group == rig.master.group or s.applied_group == rig.master.group - 1
    rig.close()


def test_sub_uav_bus_off_shorter_than_the_dead_threshold_is_transient():
    spec = FaultSpec(bus_off_from_s=0.3, bus_off_duration_s=1.0)
    rig = Rig(n=3, faults={"sub3": spec})
    rig.run_until(1.8)
    e = rig.first_event(EventKind.NODE_SUSPECT)
    assert e is not None and e.address == 2
    assert e.t_s - 0.3 <= CFG.node_timeout_s + CFG.telemetry_period_s + TICK_S + 1e-9
    assert (
        rig.first_event(EventKind.NODE_FAILED) is None
        and rig.first_event(EventKind.EMERGENCY_SENT) is None
    )
    assert (
        rig.first_event(EventKind.NODE_RECOVERED) is not None
        and rig.master.views[2].state == DetectorState.HEALTHY
    )
    assert rig.slaves[2].counts["bus_off"] == 1 and rig.slaves[2].counts["tx_failed"] > 0
    assert rig.slaves[2].mode == NodeMode.ACTIVE
    rig.close()


def test_unknown_ids_and_short_frames_are_counted_not_crashing():
    rig = Rig(n=3)
    rig.run_until(0.05)
    junk = virtual_bus(rig.channel)
    junk.send(can.Message(arbitration_id=0x7F0, data=b"\x01", is_extended_id=False))
    junk.send(can.Message(arbitration_id=0x040, data=b"\x01\x02", is_extended_id=False))
    rig.run_until(rig.t + 0.01)
    assert rig.master.counts["rx_rejected_invalid"] >= 1
    assert rig.slaves[0].counts["rx_rejected_invalid"] >= 2  # unknown ID, short SETPOINT
    junk.shutdown()
    rig.close()


def test_implausible_setpoint_is_dropped_a_true_step_applied_one_group_late():
    from iap.bus.slave import SETPOINT_MAX_THRUST_STEP_N

    rig = Rig(n=3)
    rig.run_until(0.1)
    s2 = rig.slaves[1]
    s2.step(rig.t)
    q0, T0 = s2.output()
    inject = virtual_bus(rig.channel)  # stands in for the master (a bit flip: +20.48 N)

    def send(T, g):
        for f in (rig.codec.setpoint(1, q0, T, g), rig.codec.commit(g, 1 << 1)):
            inject.send(
                can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False)
            )
        s2.step(rig.t)

    g = rig.master.group
    send(T0 + 20.48, g + 1)  # one corrupted setpoint: far from the applied and the last
    assert s2.output()[1] == pytest.approx(T0, abs=0.01)
    assert s2.counts["rx_rejected_implausible"] == 1
    send(T0, g + 2)  # the next good one is applied
    assert s2.output()[1] == pytest.approx(T0, abs=0.01) and s2.applied_group == g + 2
    big = T0 + 2 * SETPOINT_MAX_THRUST_STEP_N  # a true step: dropped once, then applied
    send(big, g + 3)
    send(big, g + 4)
    assert s2.output()[1] == pytest.approx(big, abs=0.01) and s2.applied_group == g + 4
    send(T0, g + 200)  # a COMMIT far ahead of a recent one: dropped
    assert s2.applied_group == g + 4
    inject.shutdown()
    rig.close()
