"""Swarmlink codec: frames to and from signals, with cantools and the shipped DBC files.

ID map (11-bit standard IDs, the same for classic CAN and CAN FD): bits 10..5 are the
function, bits 4..0 the address of the sub-UAV (address = sub-UAV number - 1, 0..31).
The DBC files define each function once, at its base ID (address 0); the codec adds
and removes the address. IDs, senders and broadcast flags come from the DBC files
(:mod:`iap.bus.dbc`). A lower ID wins arbitration, so the order of the functions
is their priority: EMERGENCY > COMMAND > SETPOINT > COMMIT > TELEMETRY > HEARTBEAT.

Quaternions are world (NED) from body (FRD), scalar first in our API (``q_wxyz``).
Classic SETPOINT/TELEMETRY_ATT carry (x, y, z) only, with w >= 0 reconstructed (q and
-q are the same rotation; sub-UAV attitudes stay far from w = 0, a 180 deg rotation).
"""

from __future__ import annotations

from dataclasses import dataclass

import cantools
import numpy as np

from iap.bus.dbc import ADDRESS_MASK, BASE_ID, BROADCAST, MAX_NODES, SUB_UAV, database
from iap.errors import IapError

HEALTH_ARMED, HEALTH_FAILSAFE, HEALTH_SATURATED, HEALTH_REJECTS = 1, 2, 4, 8  # bits

#: Valid CAN FD payload lengths (DLC 0..15).
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
FD_PADDING_BYTE = 0xCC  # pads a payload to the next valid FD length (few stuff bits)


class CodecError(IapError):
    """A frame cannot be encoded or decoded (names the message, signal, limit, value)."""


@dataclass(frozen=True)
class Frame:
    """One CAN frame as it goes on the wire."""

    arbitration_id: int
    data: bytes
    is_fd: bool


@dataclass(frozen=True)
class Decoded:
    name: str
    address: int
    signals: dict


def fd_length(n_bytes: int) -> int:
    """Smallest valid CAN FD payload length >= n_bytes."""
    for n in FD_LENGTHS:
        if n >= n_bytes:
            return n
    raise CodecError(f"payload of {n_bytes} bytes: expected at most 64 bytes for CAN FD")


class SwarmlinkCodec:
    """Encode and decode Swarmlink frames for one bus kind (classic or CAN FD)."""

    def __init__(self, fd: bool = False):
        self.fd = fd
        self.db = database(fd)
        self._by_base = {m.frame_id: m for m in self.db.messages}
        # modulus of each sequence counter, from the DBC signal widths
        sp = self.db.get_message_by_name("SETPOINT")
        cm = self.db.get_message_by_name("COMMIT")
        self.setpoint_group_modulus = 1 << sp.get_signal_by_name("group_seq").length
        self.commit_group_modulus = 1 << cm.get_signal_by_name("group_seq").length
        self.thrust_max_n = float(sp.get_signal_by_name("thrust").maximum)
        #: the telemetry frame(s) of one sub-UAV, in ID order (two classic, one FD)
        self.telemetry_names = tuple(
            m.name
            for m in sorted(self.db.messages, key=lambda m: m.frame_id)
            if m.senders == [SUB_UAV] and m.name.startswith("TELEMETRY")
        )
        status = self.db.get_message_by_name(self.telemetry_names[-1])
        self.applied_group_modulus = 1 << status.get_signal_by_name("applied_group").length

    # ---- generic --------------------------------------------------------------------
    def message(self, name: str):
        try:
            return self.db.get_message_by_name(name)
        except KeyError:
            names = [m.name for m in self.db.messages]
            raise CodecError(f"message {name!r}: expected one of {names}") from None

    def name_of(self, arbitration_id: int) -> str | None:
        """The message of a frame ID (any address), None when not a Swarmlink function."""
        msg = self._by_base.get(arbitration_id & ~ADDRESS_MASK)
        return None if msg is None else msg.name

    def payload_length(self, name: str) -> int:
        return self.message(name).length

    def frame_id(self, name: str, address: int = 0) -> int:
        if name in BROADCAST:
            address = 0
        if not 0 <= address < MAX_NODES:
            raise CodecError(f"address of {name}: expected 0..{MAX_NODES - 1}, got {address}")
        return BASE_ID[name] + address

    def encode(self, name: str, signals: dict, address: int = 0) -> Frame:
        """Encode scaled signal values; raises CodecError on a value outside its range."""
        msg = self.message(name)
        try:
            data = msg.encode(signals, scaling=True, strict=True)
        except (cantools.database.EncodeError, KeyError, ValueError) as err:
            raise CodecError(f"message {name!r}: {err}") from err
        return Frame(self.frame_id(name, address), bytes(data), self.fd)

    def decode(self, arbitration_id: int, data: bytes) -> Decoded:
        """Decode a frame (payload may be longer than the message, e.g. a SecOC trailer)."""
        base, address = arbitration_id & ~ADDRESS_MASK, arbitration_id & ADDRESS_MASK
        msg = self._by_base.get(base)
        if msg is None:
            raise CodecError(f"frame ID 0x{arbitration_id:03X}: not a Swarmlink function")
        if len(data) < msg.length:
            raise CodecError(
                f"message {msg.name!r}: expected at least {msg.length} bytes, got {len(data)}"
            )
        try:
            sig = msg.decode(bytes(data[: msg.length]), decode_choices=False, scaling=True)
        except cantools.database.DecodeError as err:
            raise CodecError(f"message {msg.name!r}: {err}") from err
        return Decoded(msg.name, address, sig)

    # ---- quaternions ------------------------------------------------------------------
    def quat_signals(self, q_wxyz) -> dict:
        """Signals of a unit quaternion (sign chosen so that w >= 0)."""
        q = np.asarray(q_wxyz, dtype=float)
        q = q / np.linalg.norm(q)
        if q[0] < 0.0:
            q = -q
        q = np.clip(q, -1.0, 1.0)
        out = {"q_x": float(q[1]), "q_y": float(q[2]), "q_z": float(q[3])}
        if self.fd:
            out["q_w"] = float(q[0])
        return out

    def quat_from_signals(self, s: dict) -> np.ndarray | None:
        """Unit quaternion (w, x, y, z) from decoded signals; None if implausible."""
        x, y, z = s["q_x"], s["q_y"], s["q_z"]
        if self.fd:
            q = np.array([s["q_w"], x, y, z])
            norm = float(np.linalg.norm(q))
            # 4 x 16-bit quantisation moves the norm by < 1e-4; a corrupted frame by more
            if abs(norm - 1.0) > 1e-3:
                return None
            return q / norm
        r2 = x * x + y * y + z * z
        if r2 > 1.0 + 1e-4:
            return None
        return np.array([np.sqrt(max(0.0, 1.0 - r2)), x, y, z])

    # ---- semantic helpers ---------------------------------------------------------------
    def clamp_thrust(self, thrust_n: float) -> float:
        return float(min(max(thrust_n, 0.0), self.thrust_max_n))

    def setpoint(self, address: int, q_wxyz, thrust_n: float, group: int) -> Frame:
        s = self.quat_signals(q_wxyz)
        s["thrust"] = self.clamp_thrust(thrust_n)
        s["group_seq"] = group % self.setpoint_group_modulus
        return self.encode("SETPOINT", s, address)

    def commit(self, group: int, node_mask: int) -> Frame:
        s = {"group_seq": group % self.commit_group_modulus, "node_mask": node_mask}
        if self.fd:
            s["reserved"] = 0
        return self.encode("COMMIT", s)

    def telemetry(
        self,
        address: int,
        q_wxyz,
        rate_radps,
        thrust_n: float,
        joint_angle_deg: float,
        health: int,
        mode: int,
        applied_group: int,
        seq: int,
    ) -> list[Frame]:
        """The telemetry frame(s) of one sub-UAV (two on classic CAN, one on CAN FD)."""
        att = self.quat_signals(q_wxyz)
        thrust = self.clamp_thrust(thrust_n)
        aux_msg = self.message(self.telemetry_names[-1])
        rate_lim = aux_msg.get_signal_by_name("rate_x")
        rates = [float(np.clip(r, rate_lim.minimum, rate_lim.maximum)) for r in rate_radps]
        joint_max = aux_msg.get_signal_by_name("joint_angle").maximum
        aux = {
            "rate_x": rates[0],
            "rate_y": rates[1],
            "rate_z": rates[2],
            "joint_angle": float(np.clip(joint_angle_deg, 0.0, joint_max)),
            "health": health,
            "mode": mode,
            "applied_group": applied_group % self.applied_group_modulus,
        }
        if self.fd:
            parts = [{**att, **aux, "thrust": thrust}]
        else:
            parts = [{**att, "thrust": thrust}, aux]
        return [
            self.encode(name, {**s, "seq": seq % self.seq_modulus(name)}, address)
            for name, s in zip(self.telemetry_names, parts, strict=True)
        ]

    def seq_modulus(self, name: str) -> int:
        return 1 << self.message(name).get_signal_by_name("seq").length
