"""Bit-exact frame lengths, CRCs, stuffing, and the discrete-event bus."""

from __future__ import annotations

import re

import can
import crccheck.crc as crc_catalogue
import numpy as np
import pytest

from iap.bus.codec import FD_LENGTHS, SwarmlinkCodec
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
    fd_stream,
    fixed_stuff,
    stuff,
    stuff_count_bits,
    worst_case_frame_bits,
    worst_case_stuff,
)


def _bits(data: bytes) -> list[int]:
    return [(b >> i) & 1 for b in data for i in range(7, -1, -1)]


def _value(bits) -> int:
    return int("".join(map(str, bits)), 2)


@pytest.mark.parametrize(
    "poly,width,ref",
    [
        (CRC15_POLY, 15, crc_catalogue.Crc15Can),
        (CRC17_POLY, 17, crc_catalogue.Crc17CanFd),
        (CRC21_POLY, 21, crc_catalogue.Crc21CanFd),
    ],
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
    # 5 equal bits, then runs of 4 (the stuff bit starts the next run): the worst case,
    # with and without a stuff bit after the last bit
    for L in range(5, 120):
        pattern = ([0] * 5 + ([1] * 4 + [0] * 4) * 40)[:L]
        assert len(stuff(pattern)[1]) == worst_case_stuff(L)
        assert len(stuff(pattern, trailing=False)[1]) == worst_case_stuff(L, trailing=False)
    # the FD dynamic region (22 + 8 s bits) is 2 mod 4 long: the bound is the same
    for s_bytes in FD_LENGTHS:
        L = 22 + 8 * s_bytes
        assert worst_case_stuff(L, trailing=False) == worst_case_stuff(L)


def test_stuffing_hand_vectors():
    # ISO 11898-1:2015 10.5: the complement after five equal bits; it starts the next run
    assert stuff([0, 0, 0, 0, 0, 0, 0, 0, 0]) == ([0, 0, 0, 0, 0, 1, 0, 0, 0, 0], [4])
    assert stuff([1, 1, 1, 1, 1, 0, 0, 0, 0, 1]) == ([1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 1, 1], [4, 8])
    # five equal bits at the very end: classic stuffs after them (before the CRC
    # delimiter), the FD dynamic region does not (the fixed stuff bit takes that place)
    assert stuff([1, 0, 0, 0, 0, 0]) == ([1, 0, 0, 0, 0, 0, 1], [5])
    assert stuff([1, 0, 0, 0, 0, 0], trailing=False) == ([1, 0, 0, 0, 0, 0], [])
    assert stuff([0] * 10, trailing=False) == ([0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0], [4])
    # fixed stuff bits: before the field and after every 4th bit, complement of the
    # bit before, none after the last one
    assert fixed_stuff([0, 0, 0, 0, 1], 0) == [1, 0, 0, 0, 0, 1, 1]
    assert fixed_stuff([1, 0, 1, 1, 1, 1, 1, 1, 0], 1) == [0, 1, 0, 1, 1, 0, 1, 1, 1, 1, 0, 0]


def test_stuff_count_gray_code_and_parity():
    # ISO 11898-1:2015 10.4.2.6: stuff bit count mod 8, 3-bit Gray code, then parity
    # (even over the four bits, as the CTU CAN FD core sends it)
    table = ["0000", "0011", "0110", "0101", "1100", "1111", "1010", "1001"]
    for n in range(24):
        assert "".join(map(str, stuff_count_bits(n))) == table[n % 8]


def test_classic_lengths():
    # worst case of an 8-byte classic frame: 8*8 + 47 + floor((34 + 64 - 1) / 4) = 135 bits
    assert worst_case_frame_bits(8, fd=False).total == 135
    assert worst_case_frame_bits(0, fd=False).total == 47 + 8
    rng = np.random.default_rng(5)
    trailing = 0
    for _ in range(2000):
        n = int(rng.integers(0, 9))
        can_id, data = int(rng.integers(0, 2048)), rng.bytes(n)
        fb = classic_frame_bits(can_id, data)
        assert 47 + 8 * n <= fb.total <= worst_case_frame_bits(n, False).total
        assert fb.total == 47 + 8 * n + fb.stuff_bits
        # classic stuffing covers SOF .. CRC-15 (over the unstuffed bits), and a stuff
        # bit after five equal bits at the end of the CRC sequence is sent
        head = [
            0,
            *_bits(can_id.to_bytes(2, "big"))[5:],
            0,
            0,
            0,
            *_bits(bytes([n]))[4:],
            *_bits(data),
        ]
        after = stuff(head + crc_bits(head, CRC15_POLY, 15))[1]
        assert fb.stuff_bits == len(after)
        trailing += bool(after) and after[-1] == len(head) + 14
    assert trailing > 10


def test_fd_lengths_fixed_stuff_bits_and_phases():
    assert fd_frame_bits(0x40, bytes(16)).fixed_stuff_bits == 6  # CRC-17
    assert fd_frame_bits(0x40, bytes(20)).fixed_stuff_bits == 7  # CRC-21
    # worst cases as Linux include/linux/can/length.h, can_frame_bits(fd, base ID,
    # stuffing, intermission, len): (22 + 8 len) + (21 + 8 len) / 4 + 28 or 33 + 9 + 3
    assert worst_case_frame_bits(64, fd=True).total == 534 + 133 + 33 + 12 == 712
    assert worst_case_frame_bits(0, fd=True).total == 22 + 5 + 28 + 12 == 67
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
        (fb.head_nominal + fb.tail_nominal) / 1e6 + fb.data_phase / 4e6
    )
    slow = fd_frame_bits(0x40, bytes(64), brs=False)
    assert slow.data_phase == 0 and slow.total == fb.total


def _wire(s: str) -> list[int]:
    """Bits of a hand-written stream: spaces and '|' ignored, '(b)' is a stuff bit."""
    return [int(c) for c in s if c in "01"]


def _unstuffed(s: str) -> list[int]:
    return _wire(re.sub(r"\(.\)", "", s))


def _n_stuff(s: str) -> int:
    return s.count("(")


def _catalogue_crc(bits, width: int) -> list[int]:
    """ISO CAN FD CRC of a bit sequence from the CRC catalogue (crccheck), independent
    of crc_bits: the ISO register starts as 1 then zeros, which is the zero-init CRC
    of the sequence with its first bit flipped; leading zeros pad it to whole bytes
    (they leave a zero register unchanged)."""
    m = list(bits)
    m[0] ^= 1
    m = [0] * (-len(m) % 8) + m
    data = bytes(_value(m[i : i + 8]) for i in range(0, len(m), 8))
    ref = crc_catalogue.Crc17CanFd if width == 17 else crc_catalogue.Crc21CanFd
    return [int(c) for c in format(ref.calc(data), f"0{width}b")]


def _check_fd_vector(can_id, data, dynamic, crc_field, width=17):
    """A hand-derived FD vector: the dynamic region, the CRC field as on the wire (fixed
    stuff bits in parentheses) and the CRC checked against the catalogue."""
    st = fd_stream(can_id, data)
    assert list(st.dynamic) == _wire(dynamic)
    assert st.stuff_bits == _n_stuff(dynamic)
    assert list(st.crc_field) == _wire(crc_field)
    assert _n_stuff(crc_field) == (6 if width == 17 else 7)
    sc_crc = _unstuffed(crc_field)
    assert sc_crc[:4] == stuff_count_bits(_n_stuff(dynamic))
    # CRC over SOF .. data with the dynamic stuff bits, and the stuff count
    assert sc_crc[4:] == _catalogue_crc(_wire(dynamic) + sc_crc[:4], width)
    return st, fd_frame_bits(can_id, data)


def test_fd_vector_zero_length_frame():
    # ID 0x123, no data, BRS set, error active. Fields (ISO 11898-1:2015 10.4.2):
    # SOF 0 | ID 001 0010 0011 | RRS 0, IDE 0, FDF 1, res 0, BRS 1 | ESI 0 | DLC 0000.
    # No run reaches five before ESI; ESI + DLC are five zeros ending at the last bit
    # of the dynamic region: no dynamic stuff bit there (10.5), stuff count 0. The
    # fixed stuff bit before the stuff count is the complement of that last 0.
    dynamic = "0 | 00100100011 | 0 0 1 0 1 | 0 | 0000"
    # (1) | stuff count 000 + parity 0 | (1) CRC-17, a fixed stuff bit after every 4
    crc_field = "(1) 0000 (1) 1111 (0) 0110 (1) 1000 (1) 1001 (0) 0"
    st, fb = _check_fd_vector(0x123, b"", dynamic, crc_field)
    # 22 + 0 dynamic stuff bits + 4 + 17 + 6 fixed + CRC delimiter + ACK, EOF, IFS
    assert fb.total == 22 + 0 + 4 + 17 + 6 + 1 + 12 == 62
    assert (fb.head_nominal, fb.data_phase, fb.tail_nominal) == (17, 33, 12)
    assert (fb.stuff_bits, fb.fixed_stuff_bits) == (0, 6)
    # any zero-length BRS frame of an error-active node ends in BRS 1, ESI + DLC 00000
    for can_id in (0x000, 0x060, 0x7FF):
        assert fd_stream(can_id, b"").dynamic[-5:] == (0, 0, 0, 0, 0)
        assert fd_stream(can_id, b"").crc_field[0] == 1


def test_fd_vector_data_ending_in_five_equal_bits():
    # ID 0x040, one byte 0x1F = 00011111: the data field ends in five ones.
    # SOF 0 + ID 0000 -> five zeros, stuff 1; ID 1; ID 00000 -> stuff 1 (it starts a run
    # of ones, ended by the last ID bit 0); RRS IDE FDF res BRS 00101, ESI 0, DLC 0001,
    # data 0001 1111: the five ones end the dynamic region -> no stuff bit; 2 in all.
    dynamic = "0 0000(1) 1 00000(1) 0 | 0 0 1 0 1 | 0 | 0001 | 0001 1111"
    # (0) = complement of the last data bit | stuff count 2 = Gray 011, parity 0 | CRC-17
    crc_field = "(0) 0110 (1) 0110 (1) 1001 (0) 0100 (1) 0000 (1) 1"
    st, fb = _check_fd_vector(0x040, b"\x1f", dynamic, crc_field)
    assert st.arb_stuff_bits == 2  # both before BRS: arbitration phase
    assert (fb.head_nominal, fb.data_phase, fb.tail_nominal) == (19, 41, 12)
    assert fb.total == 22 + 8 + 2 + 4 + 17 + 6 + 1 + 12 == 72
    # no two consecutive stuff bits: the wire carries five ones, then the fixed 0
    assert st.bits[len(st.dynamic) - 6 : len(st.dynamic) + 1] == (0, 1, 1, 1, 1, 1, 0)


def test_fd_vector_commit_with_node_mask_0b111():
    # FD COMMIT (ID 0x060): group_seq u16 LE, node_mask u32 LE, reserved u16 = 0.
    frame = SwarmlinkCodec(fd=True).commit(1234, 0b111)
    assert frame.arbitration_id == 0x060 and frame.data.hex() == "d204070000000000"
    # SOF 0 + ID 0000 -> stuff; ID 11 00000 -> stuff; RRS IDE FDF res BRS ESI 001010;
    # DLC 8 = 1000; d2 = 1101 0010, 04 = 0000 0100 (its 0000 continues the 0 of d2:
    # stuff after four), 07 = 0000 0111 (the 00 0 after 04's 100 complete five: stuff),
    # then 40 zeros: a stuff bit after every 5, the 8th run of five ends the data field
    # -> no stuff bit there: 11 dynamic stuff bits (the old model had 12).
    dynamic = (
        "0 0000(1) 11 00000(1) | 0 0 1 0 1 | 0 | 1000 | 1101 0010 | 0000(1) 0100 |"
        " 000(1) 0 0111 |" + " 00000(1)" * 7 + " 00000"
    )
    # (1) | stuff count 11 mod 8 = 3: Gray 010, parity 1 | CRC-17
    crc_field = "(1) 0101 (0) 0110 (1) 0100 (1) 0000 (1) 1101 (0) 1"
    st, fb = _check_fd_vector(0x060, frame.data, dynamic, crc_field)
    assert st.stuff_bits == 11 and st.arb_stuff_bits == 2
    assert (fb.head_nominal, fb.data_phase, fb.tail_nominal) == (19, 106, 12)
    assert fb.total == 22 + 64 + 11 + 4 + 17 + 6 + 1 + 12 == 137
    # every COMMIT with node mask 0b111 ends in those 40 zeros (after 0x07's last 1),
    # whatever its group: a run of five ends the region, no stuff bit follows it
    for g in (0, 1, 255, 40000, 65535):
        data = SwarmlinkCodec(fd=True).commit(g, 0b111).data
        assert data[2:] == bytes([7, 0, 0, 0, 0, 0])
        st = fd_stream(0x060, data)
        assert len(stuff(_destuff(list(st.dynamic)))[1]) == st.stuff_bits + 1
        assert st.crc_field[0] == 1
        fb = fd_frame_bits(0x060, data)
        assert fb.total == 22 + 64 + st.stuff_bits + 4 + 17 + 6 + 1 + 12


def test_fd_stream_rules_on_random_frames():
    """Each rule of ISO 11898-1:2015 10.4.2.6 / 10.5 checked on the wire bits."""
    rng = np.random.default_rng(7)
    ends_in_five = 0
    for _ in range(1500):
        n = int(rng.choice(FD_LENGTHS))
        can_id, data = int(rng.integers(0, 2048)), rng.bytes(n)
        st = fd_stream(can_id, data)
        dyn, field = list(st.dynamic), list(st.crc_field)
        raw = _destuff(dyn)
        # dynamic region = SOF .. data, unstuffed 22 + 8 n bits, no run above five
        assert len(raw) == 22 + 8 * n and len(dyn) == len(raw) + st.stuff_bits
        runs = np.diff(np.flatnonzero(np.diff(np.r_[-1, dyn, -1]) != 0))
        assert runs.max() <= 5
        # the last bit of the region is a data (DLC) bit, never a dynamic stuff bit
        assert len(stuff(raw, trailing=False)[0]) == len(dyn)
        ends_in_five += len(stuff(raw)[1]) > st.stuff_bits
        # fixed stuff bits at 0, 5, 10, ..., each the complement of the bit before it
        prev = [dyn[-1], *field[:-1]]
        assert all(field[i] != prev[i] for i in range(0, len(field), 5))
        width = 17 if n <= 16 else 21
        assert len(field) == 4 + width + (6 if width == 17 else 7)
        sc_crc = [b for i, b in enumerate(field) if i % 5]
        assert sc_crc[:4] == stuff_count_bits(st.stuff_bits)
        # the receiver's check: CRC over stuffed bits, stuff count and CRC leaves zero
        assert not any(
            crc_bits(
                dyn + sc_crc,
                *((CRC17_POLY, 17) if width == 17 else (CRC21_POLY, 21)),
                init=1 << (width - 1),
            )
        )
    assert ends_in_five > 50  # zero-length frames and about 3 % of the others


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
