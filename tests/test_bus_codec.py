"""Swarmlink codec: DBC round trips against stored fixtures, scaling, ID map, errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cantools
import numpy as np
import pytest

from iap.bus.codec import FD_LENGTHS, CodecError, SwarmlinkCodec
from iap.bus.dbc import BASE_ID, DbcError, dbc_path, load_pair

FIXTURES = Path(__file__).parent / "fixtures" / "bus"


def _fixture(fd: bool) -> list[dict]:
    return json.loads((FIXTURES / f"frames_{'fd' if fd else 'classic'}.json").read_text())["frames"]


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_fixture_frames_encode_bit_exact_and_decode_by_meaning(fd):
    codec = SwarmlinkCodec(fd)
    for case in _fixture(fd):
        frame = codec.encode(case["message"], case["signals"], case["address"])
        assert f"0x{frame.arbitration_id:03X}" == case["frame_id"], case["message"]
        assert frame.data.hex() == case["data"], case["message"]
        dec = codec.decode(int(case["frame_id"], 16), bytes.fromhex(case["data"]))
        assert (dec.name, dec.address) == (case["message"], case["address"])
        msg = codec.message(case["message"])
        for name, value in case["signals"].items():
            half_lsb = 0.5 * msg.get_signal_by_name(name).scale
            assert math.isclose(dec.signals[name], value, abs_tol=half_lsb + 1e-12), name


def test_hand_computed_bytes():
    """Little-endian signals as the DBC states them, checked by hand."""
    c = SwarmlinkCodec(False)
    assert c.commit(0x12, 0x7).data == bytes([0x12, 0x07, 0x00, 0x00, 0x00])
    # q_x = 0.1 -> raw round(0.1 * 32767) = 3277 = 0x0CCD; thrust 20.55 N -> 2055 = 0x807
    f = c.encode(
        "SETPOINT", {"q_x": 0.1, "q_y": 0.0, "q_z": 0.0, "thrust": 20.55, "group_seq": 0xB}
    )
    assert f.data[:2] == bytes([0xCD, 0x0C])
    assert f.data[6] == 0x07 and f.data[7] == (0xB << 4) | 0x8
    assert f.arbitration_id == 0x040


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_setpoint_quantisation_is_the_dbc_scaling(fd):
    codec = SwarmlinkCodec(fd)
    rng = np.random.default_rng(1)
    lsb_q = 1.0 / 32767.0
    lsb_t = codec.message("SETPOINT").get_signal_by_name("thrust").scale
    for _ in range(300):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        T = rng.uniform(0.0, 35.0)
        f = codec.setpoint(int(rng.integers(0, 32)), q, T, int(rng.integers(0, 1 << 20)))
        d = codec.decode(f.arbitration_id, f.data)
        q_back = codec.quat_from_signals(d.signals)
        q_ref = q if q[0] >= 0 else -q
        assert abs(d.signals["thrust"] - T) <= 0.5 * lsb_t + 1e-9
        assert np.allclose(q_back[1:], q_ref[1:], atol=0.5 * lsb_q + 1e-12) or q_ref[0] < 0.05
        # as a rotation: error of a few 1e-5 rad (0.002 deg) away from w = 0
        if q_ref[0] > 0.3:
            ang = 2 * math.acos(min(1.0, abs(float(q_back @ q_ref))))
            assert ang < 2e-4


def test_id_map_priorities_and_addressing():
    for fd in (False, True):
        c = SwarmlinkCodec(fd)
        ids = {m.name: m.frame_id for m in c.db.messages}
        for name, base in ids.items():
            assert BASE_ID[name] == base
        order = sorted(ids, key=ids.get)
        assert order[:4] == ["EMERGENCY", "COMMAND", "SETPOINT", "COMMIT"]
        assert order[-1] == "HEARTBEAT_NODE"
        # 32 addresses per function, no overlap between functions
        all_ids = {c.frame_id(n, a) for n in ids for a in range(32)}
        assert (
            len(all_ids)
            == len({n for n in ids if n not in ("EMERGENCY", "COMMIT", "HEARTBEAT_MASTER")}) * 32
            + 3
        )
        assert c.frame_id("SETPOINT", 31) < c.frame_id("COMMIT")  # commit after the group


def test_dbc_files_load_with_cantools_and_fit_their_bus():
    for fd in (False, True):
        db = cantools.database.load_file(str(dbc_path(fd)))
        for m in db.messages:
            assert m.is_fd == fd
            assert m.length <= 8 if not fd else m.length in FD_LENGTHS
            assert not m.is_extended_frame
    sp = cantools.database.load_file(str(dbc_path(False))).get_message_by_name("SETPOINT")
    assert sp.cycle_time == 20


def test_errors_name_message_signal_and_value():
    c = SwarmlinkCodec(False)
    with pytest.raises(CodecError, match="SETPOINT.*thrust"):
        c.encode("SETPOINT", {"q_x": 0, "q_y": 0, "q_z": 0, "thrust": 99.0, "group_seq": 0})
    with pytest.raises(CodecError, match="NOPE"):
        c.encode("NOPE", {})
    with pytest.raises(CodecError, match="0x7FF"):
        c.decode(0x7FF, bytes(8))
    with pytest.raises(CodecError, match="at least 8 bytes"):
        c.decode(0x040, bytes(3))
    with pytest.raises(CodecError, match="address"):
        c.frame_id("SETPOINT", 32)
    # thrust beyond the DBC range is clamped by the semantic helper, not wrapped
    d = c.decode(*(lambda f: (f.arbitration_id, f.data))(c.setpoint(0, [1, 0, 0, 0], 50.0, 0)))
    assert d.signals["thrust"] == pytest.approx(40.95)


def test_implausible_quaternion_is_rejected():
    c = SwarmlinkCodec(False)
    assert c.quat_from_signals({"q_x": 0.9, "q_y": 0.9, "q_z": 0.0}) is None
    cf = SwarmlinkCodec(True)
    assert cf.quat_from_signals({"q_w": 0.5, "q_x": 0.0, "q_y": 0.0, "q_z": 0.0}) is None


def test_telemetry_frames_per_kind():
    for fd, names in ((False, ["TELEMETRY_ATT", "TELEMETRY_AUX"]), (True, ["TELEMETRY"])):
        c = SwarmlinkCodec(fd)
        frames = c.telemetry(
            4, [0.98, 0.1, 0.1, 0.1], [0.5, -0.5, 100.0], 14.2, 30.0, 1, 2, 300, 17
        )
        got = [c.decode(f.arbitration_id, f.data) for f in frames]
        assert [g.name for g in got] == names and all(g.address == 4 for g in got)
        aux = got[-1].signals
        assert aux["rate_z"] == pytest.approx(
            c.message(names[-1]).get_signal_by_name("rate_z").maximum
        )  # clipped, not wrapped
        assert aux["applied_group"] == 300 % c.applied_group_modulus


def _dbc_texts():
    return dbc_path(False).read_text(), dbc_path(True).read_text()


def test_ids_senders_broadcast_and_value_tables_come_from_the_dbc():
    _, _, messages = load_pair(*_dbc_texts())
    assert messages.base_id == BASE_ID
    assert messages.base_id["SETPOINT"] == 0x040 and messages.base_id["TELEMETRY"] == 0x080
    assert messages.broadcast == {"EMERGENCY", "COMMIT", "HEARTBEAT_MASTER"}
    assert messages.sent_by("MASTER") == {
        "EMERGENCY",
        "COMMAND",
        "SETPOINT",
        "COMMIT",
        "HEARTBEAT_MASTER",
    }
    assert messages.sent_by("SUBUAV") == {
        "TELEMETRY_ATT",
        "TELEMETRY_AUX",
        "TELEMETRY",
        "HEARTBEAT_NODE",
    }


@pytest.mark.parametrize(
    "edit,match",
    [
        (("BO_ 64 SETPOINT: 12 MASTER", "BO_ 65 SETPOINT: 12 MASTER"), "SETPOINT.*address bits"),
        (
            ("BO_ 64 SETPOINT: 12 MASTER", "BO_ 256 SETPOINT: 12 MASTER"),
            "SETPOINT.*expected the same",
        ),
        (("BO_ 32 COMMAND: 4 MASTER", "BO_ 32 COMMAND: 4 SUBUAV"), "COMMAND"),
        (('BA_ "SwarmlinkBroadcast" BO_ 96 1;', ""), "COMMIT.*expected the same"),
        (('VAL_ 192 mode 0 "BOOT" 1 "RUN"', 'VAL_ 192 mode 0 "BOOT" 1 "GO"'), "mode VAL_"),
        (("BO_ 224 HEARTBEAT_NODE: 6 SUBUAV", "BO_ 224 HEARTBEAT_NODE: 6 OTHER"), "sender"),
    ],
)
def test_inconsistent_dbc_files_are_refused_at_load(edit, match):
    classic, fd = _dbc_texts()
    assert edit[0] in fd
    with pytest.raises(DbcError, match=match):
        load_pair(classic, fd.replace(edit[0], edit[1]))
