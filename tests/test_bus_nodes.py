"""Swarmlink master and slaves on the python-can virtual bus: groups, telemetry, commands."""

from __future__ import annotations

import can
import numpy as np
import pytest
from bus_rig import Rig, virtual_bus

from iap.bus.codec import SwarmlinkCodec
from iap.bus.dbc import Action, Command, DbcError, NodeMode
from iap.bus.events import BusEvent, EventKind
from iap.bus.slave import SlaveNode


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_all_slaves_apply_each_group_together_quantised_as_the_dbc(fd):
    rig = Rig(n=4, fd=fd)
    seen = []

    def check(r):
        groups = {s.applied_group for s in r.slaves}
        assert len(groups) == 1  # one setpoint group everywhere at every instant
        seen.append(groups.pop())

    rig.run_until(0.5, check)
    lsb = rig.codec.message("SETPOINT").get_signal_by_name("thrust").scale
    g = rig.slaves[0].applied_group
    assert g >= 24 and len(set(seen)) >= 24
    for a, s in enumerate(rig.slaves):
        q_cmd, T_cmd = rig.sent[g][a]
        q, T = s.output()
        assert abs(T - T_cmd) <= 0.5 * lsb + 1e-9
        assert np.allclose(q, q_cmd, atol=1e-4)
        assert s.counts["groups_applied"] >= len(rig.sent) - 1  # the last may be in flight
    # applied one loop instant after release (delivery is instant on virtual)
    assert rig.slaves[0].applied_at_s == pytest.approx(rig.release_s[g] + 0.004)
    assert rig.master.counts["rx_rejected_invalid"] == 0
    rig.close()


def test_setpoint_is_held_until_its_commit():
    rig = Rig(n=3)
    rig.run_until(0.1)
    slave = rig.slaves[1]
    slave.step(rig.t)  # take what the master sent last
    before = slave.output()
    inject = virtual_bus(rig.channel)  # stands in for the master
    q = np.array([np.cos(0.1), np.sin(0.1), 0, 0])
    g = rig.master.group + 1  # the next group, a plausible step (see SlaveNode._implausible)
    T = before[1] + 3.0
    f = rig.codec.setpoint(1, q, T, g)
    inject.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False))
    slave.step(rig.t)
    assert slave.output()[1] == before[1]  # not applied without its COMMIT
    c = rig.codec.commit(g, 1 << 1)
    inject.send(can.Message(arbitration_id=c.arbitration_id, data=c.data, is_extended_id=False))
    slave.step(rig.t)
    assert slave.output()[1] == pytest.approx(T, abs=0.01)
    assert slave.applied_group == g % rig.codec.commit_group_modulus
    inject.shutdown()
    rig.close()


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_master_sees_telemetry(fd):
    rig = Rig(n=3, fd=fd)
    rig.run_until(0.3)
    for v in rig.master.views.values():
        assert v.q_wxyz is not None and np.allclose(v.q_wxyz, [1, 0, 0, 0], atol=1e-4)
        assert v.thrust_n == pytest.approx(10.0, abs=0.01)
        assert v.joint_angle_deg == pytest.approx(5.0, abs=0.5)
        assert v.mode == NodeMode.ACTIVE
        assert not v.failed
    assert rig.master.counts["rx_lost_by_seq"] == 0
    rig.close()


def test_arm_and_disarm_commands():
    rig = Rig(n=3)
    rig.run_until(0.05)
    s = rig.slaves[2]
    rig.master.command(rig.t, 2, Command.DISARM)
    rig.step()
    assert s.mode == NodeMode.STANDBY and s.output()[1] == 0.0
    rig.master.command(rig.t, 2, Command.ARM)
    rig.run_until(rig.t + 0.05)
    assert s.mode == NodeMode.ACTIVE and s.output()[1] > 5.0
    assert rig.slaves[0].mode == NodeMode.ACTIVE  # addressed to sub 3 only
    rig.close()


def test_events_are_typed_records_with_a_text_rendering():
    e = BusEvent(1.5, "master", EventKind.NODE_SUSPECT, address=1, silent_s=0.1)
    assert (e.kind, e.address, e.silent_s) == (EventKind.NODE_SUSPECT, 1, 0.1)
    assert e.as_dict() == {
        "t_s": 1.5,
        "node": "master",
        "kind": "node_suspect",
        "detail": "address 1: silent for 0.1000 s",
    }
    kill = BusEvent(0.0, "master", EventKind.EMERGENCY_SENT, action=Action.KILL, mask=0b10)
    assert kill.detail == "KILL to mask 0x00000002"
    back = BusEvent(
        0.0, "sub1", EventKind.MODE_CHANGED, mode_from=NodeMode.FAILSAFE, mode_to=NodeMode.ACTIVE
    )
    assert back.detail == "FAILSAFE -> ACTIVE"
    mac = BusEvent(
        0.0,
        "sub1",
        EventKind.RX_REJECTED_MAC,
        message="SETPOINT",
        frame_address=0,
        reason="mac: MAC mismatch",
    )
    assert mac.detail == "SETPOINT[0]: mac: MAC mismatch"


def test_commands_and_emergencies_are_recorded_with_their_fields():
    rig = Rig(n=3)
    rig.run_until(0.05)
    rig.master.land(rig.t, [0, 2])
    rig.run_until(rig.t + 0.01)
    sent = rig.first_event(EventKind.EMERGENCY_SENT)
    assert (sent.node, sent.action, sent.mask) == ("master", Action.LAND, 0b101)
    got = rig.events_of(EventKind.EMERGENCY_RECEIVED)
    assert [(e.node, e.action) for e in got] == [("sub1", Action.LAND), ("sub3", Action.LAND)]
    rig.master.operator_resume(rig.t, [2])
    rig.run_until(rig.t + 0.01)
    (resume,) = rig.events_of(EventKind.RESUME_SENT)
    assert resume.address == 2 and resume.operator
    (changed,) = rig.events_of(EventKind.MODE_CHANGED)
    assert (changed.node, changed.mode_from, changed.mode_to) == (
        "sub3",
        NodeMode.FAILSAFE,
        NodeMode.ACTIVE,
    )
    rig.close()


def test_a_node_without_a_handler_for_a_message_it_receives_is_refused():
    class Deaf(SlaveNode):
        HANDLERS = {k: v for k, v in SlaveNode.HANDLERS.items() if k != "COMMIT"}

    bus = virtual_bus("swarmlink-test-deaf")
    with pytest.raises(DbcError, match="COMMIT"):
        Deaf(bus, SwarmlinkCodec(False), 0)
    bus.shutdown()
