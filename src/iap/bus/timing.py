"""Bit-exact CAN frame lengths and transmission times (ISO 11898-1:2015).

Each frame's bit stream is built as it goes on the wire, so its length is exact:

Classic (CAN 2.0A, 11-bit ID): SOF, ID(11), RTR, IDE, r0, DLC(4), data, CRC-15 -- all
bit-stuffed (after five equal bits the complement is inserted) -- then CRC delimiter,
ACK slot, ACK delimiter, EOF(7) and the intermission (IFS, 3): 47 + 8 s bits before
stuffing for s data bytes. Worst case adds floor((34 + 8 s - 1) / 4) stuff bits
(Davis, Burns, Bril, Lukkien 2007, eq. 2).

CAN FD (ISO): SOF, ID(11), RRS, IDE, FDF, res, BRS, ESI, DLC(4), data -- dynamically
stuffed -- then the stuff count (3-bit Gray code of the number of dynamic stuff bits
mod 8, and a parity bit) and CRC-17 (up to 16 data bytes) or CRC-21, with fixed stuff
bits (one before the stuff count and one after every 4 bits); the CRC covers the
stuffed bits and the stuff count. The arbitration phase (SOF .. BRS, and ACK .. IFS)
runs at the nominal bitrate, the data phase (ESI .. CRC delimiter) at the data bitrate
when BRS is set.

Error frames: an error flag (6), its superposition by other nodes (up to 6, taken as 6)
and the delimiter (8), then the intermission (3): 23 bits at the nominal bitrate.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

from iap.bus.codec import FD_LENGTHS

CRC15_POLY, CRC17_POLY, CRC21_POLY = 0x4599, 0x1685B, 0x102899
ERROR_FRAME_BITS = 6 + 6 + 8 + 3  # flag, superposition, delimiter, intermission
BUS_OFF_RECOVERY_BITS = 128 * 11  # 128 occurrences of 11 recessive bits
IFS_BITS = 3


def crc_bits(bits, poly: int, width: int, init: int = 0) -> list[int]:
    """CRC of a bit sequence (MSB first, no reflection, no final xor), as bits."""
    reg = init
    top = 1 << (width - 1)
    mask = (1 << width) - 1
    for b in bits:
        fb = ((reg & top) != 0) ^ b
        reg = (reg << 1) & mask
        if fb:
            reg ^= poly
    return [(reg >> i) & 1 for i in range(width - 1, -1, -1)]


def stuff(bits) -> tuple[list[int], list[int]]:
    """Dynamic bit stuffing: the stuffed stream and, per stuff bit, the index of the
    original bit it follows."""
    out: list[int] = []
    after: list[int] = []
    run_bit, run = -1, 0
    for i, b in enumerate(bits):
        out.append(b)
        if b == run_bit:
            run += 1
        else:
            run_bit, run = b, 1
        if run == 5:
            s = 1 - b
            out.append(s)
            after.append(i)
            run_bit, run = s, 1
    return out, after


def _int_bits(value: int, width: int) -> list[int]:
    return [(value >> i) & 1 for i in range(width - 1, -1, -1)]


def _data_bits(data: bytes) -> list[int]:
    return [(byte >> i) & 1 for byte in data for i in range(7, -1, -1)]


def fd_dlc(length: int) -> int:
    if length not in FD_LENGTHS:
        raise ValueError(f"CAN FD payload length: expected one of {FD_LENGTHS}, got {length}")
    return FD_LENGTHS.index(length)


@dataclass(frozen=True)
class FrameBits:
    """Bit counts of one frame: the stream in three phases, and its stuff bits."""

    head_nominal: int  # SOF .. BRS (FD) or the whole stuffed part (classic), with stuff bits
    data_phase: int  # FD with BRS: ESI .. CRC delimiter; 0 otherwise
    tail_nominal: int  # the rest, to the end of the intermission
    stuff_bits: int  # dynamic stuff bits
    fixed_stuff_bits: int = 0  # FD only

    @property
    def total(self) -> int:
        return self.head_nominal + self.data_phase + self.tail_nominal


def classic_frame_bits(can_id: int, data: bytes) -> FrameBits:
    """Exact bit count of a classic base-format data frame."""
    if len(data) > 8:
        raise ValueError(f"classic CAN payload: expected at most 8 bytes, got {len(data)}")
    head = [0, *_int_bits(can_id, 11), 0, 0, 0, *_int_bits(len(data), 4), *_data_bits(data)]
    head += crc_bits(head, CRC15_POLY, 15)
    stuffed, after = stuff(head)
    tail = 3 + 7 + IFS_BITS  # CRC delimiter, ACK slot, ACK delimiter, EOF, IFS
    return FrameBits(len(stuffed), 0, tail, len(after))


def fd_frame_bits(can_id: int, data: bytes, brs: bool = True) -> FrameBits:
    """Exact bit count of an ISO CAN FD base-format frame."""
    dlc = fd_dlc(len(data))
    arb = [0, *_int_bits(can_id, 11), 0, 0, 1, 0, 1 if brs else 0]  # .. RRS IDE FDF res BRS
    ctrl = [0, *_int_bits(dlc, 4)]  # ESI (error active), DLC
    raw = arb + ctrl + _data_bits(data)
    stuffed, after = stuff(raw)
    n_stuff = len(after)
    gray = (n_stuff % 8) ^ ((n_stuff % 8) >> 1)
    sc = [*_int_bits(gray, 3), bin(gray).count("1") % 2]
    width, poly = (17, CRC17_POLY) if len(data) <= 16 else (21, CRC21_POLY)
    crc = crc_bits(stuffed + sc, poly, width, init=1 << (width - 1))
    fixed_field = sc + crc
    n_fixed = 1 + len(fixed_field) // 4  # one before the stuff count, one after every 4 bits
    # stuff bits inserted before BRS belong to the arbitration phase
    arb_stuff = sum(1 for i in after if i < len(arb) - 1)
    head = len(arb) + arb_stuff
    body = len(stuffed) - head + len(fixed_field) + n_fixed + 1  # + CRC delimiter
    tail = 2 + 7 + IFS_BITS  # ACK slot, ACK delimiter, EOF, IFS
    if brs:
        return FrameBits(head, body, tail, n_stuff, n_fixed)
    return FrameBits(head + body, 0, tail, n_stuff, n_fixed)


def worst_case_stuff(n_bits: int) -> int:
    """Most stuff bits a stuffed region of n_bits can get (5 equal bits, then every 4)."""
    return max(0, (n_bits - 1) // 4)


def worst_case_frame_bits(length: int, fd: bool, brs: bool = True) -> FrameBits:
    """Frame length with the most stuff bits its payload length allows."""
    if not fd:
        region = 34 + 8 * length
        n = worst_case_stuff(region)
        return FrameBits(region + n, 0, 13, n)
    fd_dlc(length)
    region = 22 + 8 * length
    n = worst_case_stuff(region)
    # worst-case stuff bits follow original bits 5, 9, 13, ...; those before BRS (bit 17)
    arb_stuff = sum(1 for k in range(n) if 4 + 4 * k < 16)
    width = 17 if length <= 16 else 21
    fixed_field = 4 + width
    n_fixed = 1 + fixed_field // 4
    head = 17 + arb_stuff
    body = region + n - head + fixed_field + n_fixed + 1
    if brs:
        return FrameBits(head, body, 12, n, n_fixed)
    return FrameBits(head + body, 0, 12, n, n_fixed)


@dataclass(frozen=True)
class BusTiming:
    """Bitrates of one bus and the time its frames take."""

    fd: bool = False
    nominal_bitrate_bps: float = 1_000_000.0
    data_bitrate_bps: float = 4_000_000.0  # FD data phase (used when BRS is set)

    @property
    def nominal_bit_s(self) -> float:
        return 1.0 / self.nominal_bitrate_bps

    def duration_s(self, bits: FrameBits) -> float:
        """Whole frame on the wire, intermission included."""
        nominal = bits.head_nominal + bits.tail_nominal
        return nominal / self.nominal_bitrate_bps + bits.data_phase / self.data_bitrate_bps

    def delivery_offset_s(self, bits: FrameBits) -> float:
        """From start of frame to the end of its EOF, when receivers take it as valid."""
        return self.duration_s(bits) - IFS_BITS / self.nominal_bitrate_bps

    def time_to_bit_s(self, bits: FrameBits, k: int) -> float:
        """Time from start of frame to the end of its k-th bit."""
        a = min(k, bits.head_nominal)
        d = min(max(k - bits.head_nominal, 0), bits.data_phase)
        c = max(k - bits.head_nominal - bits.data_phase, 0)
        return (a + c) / self.nominal_bitrate_bps + d / self.data_bitrate_bps

    def error_frame_s(self) -> float:
        return ERROR_FRAME_BITS / self.nominal_bitrate_bps

    def bus_off_recovery_s(self) -> float:
        return BUS_OFF_RECOVERY_BITS / self.nominal_bitrate_bps

    def frame_bits(self, can_id: int, data: bytes) -> FrameBits:
        return _frame_bits_cached(can_id, bytes(data), self.fd)

    def worst_case_bits(self, length: int) -> FrameBits:
        return worst_case_frame_bits(length, self.fd)


@lru_cache(maxsize=65536)
def _frame_bits_cached(can_id: int, data: bytes, fd: bool) -> FrameBits:
    return fd_frame_bits(can_id, data) if fd else classic_frame_bits(can_id, data)
