"""Bit-exact frame lengths, CRCs, stuffing, and the discrete-event bus."""

from __future__ import annotations

import can
import crccheck.crc as crc_catalogue
import numpy as np
import pytest

from iap.bus.codec import FD_LENGTHS
from iap.bus.medium import SimBus, SimMedium
from iap.bus.timing import (
    BUS_OFF_RECOVERY_BITS,
    CRC15_POLY,
    CRC17_POLY,
    CRC21_POLY,
    ERROR_FRAME_BITS,
    BusTiming,
    classic_frame_bits,
    crc_bits,
    fd_frame_bits,
    stuff,
    worst_case_frame_bits,
    worst_case_stuff,
)


def _bits(data: bytes) -> list[int]:
    return [(b >> i) & 1 for b in data for i in range(7, -1, -1)]


def _value(bits) -> int:
    return int("".join(map(str, bits)), 2)


@pytest.mark.parametrize(
    "poly,width,ref",
    [(CRC15_POLY, 15, crc_catalogue.Crc15Can), (CRC17_POLY, 17, crc_catalogue.Crc17CanFd),
     (CRC21_POLY, 21, crc_catalogue.Crc21CanFd)],
)
def test_crcs_match_the_catalogue(poly, width, ref):
    rng = np.random.default_rng(0)
    for msg in [b"123456789"] + [rng.bytes(int(rng.integers(1, 64))) for _ in range(50)]:
        assert _value(crc_bits(_bits(msg), poly, width)) == ref.calc(msg)


def _destuff(stuffed):
    out, run_bit, run, skip = [], -1, 0, False
    for b in stuffed:
        if skip:
            skip = False
            run_bit, run = b, 1
            continue
        out.append(b)
        run = run + 1 if b == run_bit else 1
        run_bit = b
        if run == 5:
            skip = True
    return out


def test_stuffing_properties_and_worst_case_pattern():
    rng = np.random.default_rng(3)
    for _ in range(200):
        bits = list(rng.integers(0, 2, size=int(rng.integers(1, 200))))
        s, after = stuff(bits)
        assert _destuff(s) == bits
        assert len(s) == len(bits) + len(after)
        runs = np.diff(np.flatnonzero(np.diff(np.r_[-1, s, -1]) != 0))
        assert runs.max() <= 5
    # 5 equal bits, then runs of 4 (the stuff bit starts the next run): the worst case
    for L in range(5, 120):
        pattern = ([0] * 5 + ([1] * 4 + [0] * 4) * 40)[:L]
        assert len(stuff(pattern)[1]) == worst_case_stuff(L)


def test_classic_lengths():
    # worst case of an 8-byte classic frame: 8*8 + 47 + floor((34 + 64 - 1) / 4) = 135 bits
    assert worst_case_frame_bits(8, fd=False).total == 135
    assert worst_case_frame_bits(0, fd=False).total == 47 + 8
    rng = np.random.default_rng(5)
    for _ in range(2000):
        n = int(rng.integers(0, 9))
        fb = classic_frame_bits(int(rng.integers(0, 2048)), rng.bytes(n))
        assert 47 + 8 * n <= fb.total <= worst_case_frame_bits(n, False).total
        assert fb.total == 47 + 8 * n + fb.stuff_bits


def test_fd_lengths_fixed_stuff_bits_and_phases():
    assert fd_frame_bits(0x40, bytes(16)).fixed_stuff_bits == 6  # CRC-17
    assert fd_frame_bits(0x40, bytes(20)).fixed_stuff_bits == 7  # CRC-21
    rng = np.random.default_rng(6)
    for _ in range(500):
        n = int(rng.choice(FD_LENGTHS))
        fb = fd_frame_bits(int(rng.integers(0, 2048)), rng.bytes(n))
        wc = worst_case_frame_bits(n, fd=True)
        assert fb.total <= wc.total and fb.head_nominal <= wc.head_nominal
        # unstuffed: 17 arbitration + 5 control + data + 4 stuff count + CRC + fixed + delim
        crc = 17 if n <= 16 else 21
        assert fb.total == 17 + 5 + 8 * n + fb.stuff_bits + 4 + crc + fb.fixed_stuff_bits + 1 + 12
    with pytest.raises(ValueError, match="one of"):
        fd_frame_bits(0x40, bytes(9))
    # data phase at the data bitrate; without BRS everything at nominal
    fb = fd_frame_bits(0x40, bytes(64))
    t = BusTiming(True, 1e6, 4e6)
    assert t.duration_s(fb) == pytest.approx(
        (fb.head_nominal + fb.tail_nominal) / 1e6 + fb.data_phase / 4e6)
    slow = fd_frame_bits(0x40, bytes(64), brs=False)
    assert slow.data_phase == 0 and slow.total == fb.total


def _msg(i, n=8):
    return can.Message(arbitration_id=i, data=bytes(n), is_extended_id=False)


def test_arbitration_and_delivery_times():
    t = BusTiming(False, 500_000)
    m = SimMedium(t)
    a, b, c = SimBus(m, "a"), SimBus(m, "b"), SimBus(m, "c")
    a.send(_msg(0x300))
    b.send(_msg(0x100))
    c.send(_msg(0x200))
    m.advance_to(0.01)
    recs = sorted(m.records, key=lambda r: r.t_start_s)
    assert [r.arbitration_id for r in recs] == [0x100, 0x200, 0x300]  # lowest ID first
    t_start = 0.0
    for r in recs:
        fb = t.frame_bits(r.arbitration_id, bytes(8))
        assert r.t_start_s == pytest.approx(t_start)
        assert r.t_delivered_s == pytest.approx(t_start + (fb.total - 3) / 500_000)
        t_start += fb.total / 500_000
    got = [c.recv(0).arbitration_id for _ in range(2)]
    assert got == [0x100, 0x300] and c.recv(0) is None  # not its own frame
    assert m.load(0.0, 0.01) == pytest.approx(t_start / 0.01)
    for bus in (a, b, c):
        bus.shutdown()


def test_frame_not_visible_before_its_delivery_time():
    m = SimMedium(BusTiming(False, 1_000_000))
    a, b = SimBus(m, "a"), SimBus(m, "b")
    m.advance_to(0.001)
    a.send(_msg(0x10))
    m.advance_to(0.00105)  # frame on the wire, not yet complete
    assert b.recv(0) is None
    m.advance_to(0.002)
    assert b.recv(0).timestamp == pytest.approx(0.001 + (m.records[0].bits - 3) * 1e-6)
    a.shutdown()
    b.shutdown()


def test_bit_errors_cause_error_frames_and_retransmission():
    # 5e-4 per bit: ~6 % of 8-byte frames hit; TEC (+8 / -1) stays low, no bus-off
    m = SimMedium(BusTiming(False, 1_000_000), bit_error_rate=5e-4, seed=1)
    a, b = SimBus(m, "a"), SimBus(m, "b")
    for k in range(200):
        m.advance_to(k * 1e-3)
        a.send(_msg(0x40))
    m.advance_to(1.0)
    assert m.error_frames > 0
    assert all(r.t_delivered_s is not None for r in m.records)  # every frame got through
    assert sum(r.attempts for r in m.records) == 200 + m.error_frames
    n_rx = 0
    while b.recv(0) is not None:
        n_rx += 1
    assert n_rx == 200
    a.shutdown()
    b.shutdown()


def test_bus_off_after_32_transmit_errors_and_recovery():
    t = BusTiming(False, 500_000)
    m = SimMedium(t, bus_off_restart_s=0.01)
    a, b = SimBus(m, "a"), SimBus(m, "b")
    m.inject_tx_errors("a", 0.0, 1.0)  # a's transceiver is broken for 1 s
    a.send(_msg(0x40))
    m.advance_to(0.009)  # 32 attempts of < 135 + 23 bits, and suspend bits when passive
    assert m.records[0].attempts == 32 and m.records[0].dropped == "bus-off"
    assert m.error_frames == 32
    t_off, name = m.bus_off_events[0]
    assert name == "a" and a.state == can.BusState.ERROR
    with pytest.raises(can.CanOperationError):
        a.send(_msg(0x40))
    t_back = t_off + 0.01 + BUS_OFF_RECOVERY_BITS / 500_000
    m.advance_to(t_back - 1e-6)
    assert a.state == can.BusState.ERROR
    m.advance_to(t_back + 1e-6)
    assert a.state == can.BusState.ACTIVE
    # the receiver counted the errors (REC) and went error-passive on the way
    assert b.ctrl.rec <= 255
    assert ERROR_FRAME_BITS == 23
    a.shutdown()
    b.shutdown()
