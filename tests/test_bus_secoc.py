"""Swarmlink authentication on CAN FD: spoofed, replayed and tampered frames are rejected."""

from __future__ import annotations

import can
import numpy as np
import pytest
from bus_rig import SECRET, Rig, virtual_bus

from iap.bus.dbc import NodeMode
from iap.bus.secoc import AuthError, SecOC, derive_key


def _send(bus, arbitration_id, data):
    bus.send(
        can.Message(
            arbitration_id=arbitration_id,
            data=data,
            is_extended_id=False,
            is_fd=True,
            bitrate_switch=True,
        )
    )


@pytest.mark.parametrize("algorithm", ["aes-cmac", "hmac-sha256"])
def test_authenticated_traffic_flows(algorithm):
    rig = Rig(n=3, fd=True, auth=True, algorithm=algorithm)
    rig.run_until(0.3)
    assert all(s.counts["groups_applied"] >= len(rig.sent) - 1 for s in rig.slaves)
    assert all(v.q_wxyz is not None for v in rig.master.views.values())
    assert sum(n.rejects() for n in [rig.master, *rig.slaves]) == 0
    rig.close()


def test_spoofed_setpoint_without_the_key_is_rejected():
    rig = Rig(n=3, fd=True, auth=True)
    rig.run_until(0.1)
    attacker = virtual_bus(rig.channel)
    s1 = rig.slaves[0]
    s1.step(rig.t)
    before = s1.output()
    # a forged SETPOINT + COMMIT for sub1, MAC'd with a key the attacker guessed
    forger = SecOC({"0": bytes(16), "2": bytes(16), "master": bytes(16)})
    g = rig.master.group + 1
    sp = rig.codec.setpoint(0, [0.7, 0.7, 0.0, 0.0], 40.0, g)
    cm = rig.codec.commit(g, 0b1)
    _send(attacker, sp.arbitration_id, forger.protect(sp.arbitration_id, sp.data, "0"))
    _send(attacker, cm.arbitration_id, forger.protect(cm.arbitration_id, cm.data, "master"))
    s1.step(rig.t)
    assert s1.counts["rx_rejected_mac"] == 2
    assert s1.output()[1] == before[1] and s1.applied_group != g
    # a sub-UAV's own key cannot speak for another sub-UAV
    insider = SecOC({"1": derive_key(SECRET, "1")})
    sp2 = rig.codec.setpoint(0, [1, 0, 0, 0], 1.0, g)
    _send(attacker, sp2.arbitration_id, insider.protect(sp2.arbitration_id, sp2.data, "1"))
    s1.step(rig.t)
    assert s1.counts["rx_rejected_mac"] == 3
    # a spoofed telemetry frame is rejected by the master as well
    tel = rig.codec.telemetry(2, [1, 0, 0, 0], [0, 0, 0], 30.0, 0.0, 0, 4, 0, 1)[0]
    _send(attacker, tel.arbitration_id, forger.protect(tel.arbitration_id, tel.data, "2"))
    rig.master.step(rig.t)
    assert rig.master.counts["rx_rejected_mac"] == 1
    assert rig.master.views[2].mode == NodeMode.ACTIVE
    attacker.shutdown()
    rig.close()


def test_replayed_frames_are_rejected():
    rig = Rig(n=3, fd=True, auth=True)
    sniffer = virtual_bus(rig.channel)
    rig.run_until(0.2)
    recorded = []
    while (m := sniffer.recv(0)) is not None:
        recorded.append(m)
    kinds = {m.arbitration_id for m in recorded}
    assert rig.codec.frame_id("SETPOINT", 0) in kinds and rig.codec.frame_id("COMMIT") in kinds
    s1 = rig.slaves[0]
    s1.step(rig.t)
    applied = s1.applied_group
    n_for_s1 = sum(
        1
        for m in recorded
        if m.arbitration_id
        in (
            rig.codec.frame_id("SETPOINT", 0),
            rig.codec.frame_id("COMMIT"),
            rig.codec.frame_id("HEARTBEAT_MASTER"),
        )
    )
    for m in recorded:  # replay everything, valid MACs and all
        _send(sniffer, m.arbitration_id, bytes(m.data))
    s1.step(rig.t)
    assert s1.counts["rx_rejected_replay"] == n_for_s1
    assert s1.applied_group == applied
    rig.master.step(rig.t)
    assert rig.master.counts["rx_rejected_replay"] > 0
    sniffer.shutdown()
    rig.close()


def test_tampered_frame_is_rejected_and_counted():
    rig = Rig(n=3, fd=True, auth=True)
    rig.run_until(0.1)
    node = SecOC.for_node(SECRET, ["0", "master"])
    node.tx_freshness = {k: 10_000 for k in range(0x800)}  # fresh, so only the MAC decides
    sp = rig.codec.setpoint(0, [1, 0, 0, 0], 15.0, rig.master.group + 1)
    good = bytearray(node.protect(sp.arbitration_id, sp.data, "0"))
    good[9] ^= 0x01  # one thrust bit
    bus = virtual_bus(rig.channel)
    _send(bus, sp.arbitration_id, bytes(good))
    s1 = rig.slaves[0]
    s1.step(rig.t)
    assert s1.counts["rx_rejected_mac"] == 1
    bus.shutdown()
    rig.close()


def test_secoc_unit():
    a = SecOC.for_node(b"k" * 16, ["master", "3"], mac_bytes=4)
    b = SecOC.for_node(b"k" * 16, ["master", "3"], mac_bytes=4)
    payload = np.arange(12, dtype=np.uint8).tobytes()
    d1, d2 = a.protect(0x43, payload, "3"), a.protect(0x43, payload, "3")
    assert len(d1) == 20  # 12 + 4 + 4 -> next FD length
    assert b.verify(0x43, d2, 12, "3") == payload  # a lost frame (gap) is fine
    with pytest.raises(AuthError, match="replay"):
        b.verify(0x43, d1, 12, "3")  # older than the last accepted
    with pytest.raises(AuthError, match="mac"):
        b.verify(0x44, a.protect(0x43, payload, "3"), 12, "3")  # frame ID is authenticated
    with pytest.raises(AuthError, match="length"):
        b.verify(0x43, d1[:10], 12, "3")
    assert derive_key(b"k" * 16, "3") != derive_key(b"k" * 16, "4")
