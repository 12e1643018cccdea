"""Frame authentication in the manner of AUTOSAR SecOC, for CAN FD.

A bus is not a trust boundary: any node (or anything clipped onto the wires) can send
any ID. A secured frame is the authentic payload followed by a freshness value and a
truncated MAC, padded to the next CAN FD length:

    secured = payload || freshness (4 bytes, big-endian) || MAC[:mac_bytes]
    MAC     = AES-128-CMAC (or HMAC-SHA256) over frame_id (4 bytes) || freshness || payload

Keys: one per sub-UAV, shared by the master and that sub-UAV, authenticates what the
sub-UAV sends and what the master addresses to it; the master's broadcast key (COMMIT,
EMERGENCY, HEARTBEAT_MASTER) is held by every sub-UAV. Keys are derived from one
provisioning secret with HKDF-SHA256 (info "swarmlink-key-<owner>"), so a sub-UAV only
ever holds its own key and the broadcast key. (Limitation: a sub-UAV that is itself
compromised could forge broadcasts; per-receiver MACs or signatures would close that.)

Freshness: each sender counts per frame ID (starting at 1); a receiver accepts a frame
only if its counter is above the last one it accepted for that ID (gaps from lost
frames are fine), so a replayed frame is rejected. Counters must survive a reboot (or
be tied to a synchronised clock, as SecOC does) -- not modelled here.
"""

from __future__ import annotations

import hashlib
import hmac
from dataclasses import dataclass, field

from cryptography.hazmat.primitives import cmac, hashes
from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

from iap.bus.codec import FD_PADDING_BYTE, fd_length
from iap.bus.dbc import BROADCAST
from iap.errors import IapError

FRESHNESS_BYTES = 4
BROADCAST_KEY = "master"  # owner name of the master's broadcast key


class AuthError(IapError):
    """A secured frame failed verification; ``reason`` is 'mac', 'replay' or 'length'."""

    def __init__(self, reason: str, detail: str):
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


def key_owner(name: str, address: int) -> str:
    """Owner of the key of a message: the broadcast key for the DBC's broadcast
    functions, else the addressed (or sending) sub-UAV's."""
    return BROADCAST_KEY if name in BROADCAST else str(address)


def derive_key(secret: bytes, owner: str) -> bytes:
    """16-byte key of one owner ('master' or the sub-UAV address as a string)."""
    return HKDF(
        algorithm=hashes.SHA256(), length=16, salt=None, info=f"swarmlink-key-{owner}".encode()
    ).derive(secret)


def mac(key: bytes, message: bytes, algorithm: str, n_bytes: int) -> bytes:
    if algorithm == "aes-cmac":
        c = cmac.CMAC(algorithms.AES(key))
        c.update(message)
        return c.finalize()[:n_bytes]
    if algorithm == "hmac-sha256":
        return hmac.new(key, message, hashlib.sha256).digest()[:n_bytes]
    raise ValueError(f"MAC algorithm: expected 'aes-cmac' or 'hmac-sha256', got {algorithm!r}")


@dataclass
class SecOC:
    """One node's keys, freshness counters and replay windows."""

    keys: dict[str, bytes]  # owner -> key, only the keys this node holds
    algorithm: str = "aes-cmac"
    mac_bytes: int = 8
    tx_freshness: dict[int, int] = field(default_factory=dict)
    rx_freshness: dict[int, int] = field(default_factory=dict)

    @classmethod
    def for_node(cls, secret: bytes, owners, algorithm="aes-cmac", mac_bytes=8) -> SecOC:
        return cls({o: derive_key(secret, o) for o in owners}, algorithm, mac_bytes)

    def secured_length(self, payload_length: int) -> int:
        return fd_length(payload_length + FRESHNESS_BYTES + self.mac_bytes)

    def _mac_input(self, frame_id: int, freshness: int, payload: bytes) -> bytes:
        return frame_id.to_bytes(4, "big") + freshness.to_bytes(FRESHNESS_BYTES, "big") + payload

    def protect(self, frame_id: int, payload: bytes, owner: str) -> bytes:
        fresh = self.tx_freshness.get(frame_id, 0) + 1
        self.tx_freshness[frame_id] = fresh
        tag = mac(
            self.keys[owner],
            self._mac_input(frame_id, fresh, payload),
            self.algorithm,
            self.mac_bytes,
        )
        out = payload + fresh.to_bytes(FRESHNESS_BYTES, "big") + tag
        return out + bytes([FD_PADDING_BYTE]) * (self.secured_length(len(payload)) - len(out))

    def verify(self, frame_id: int, data: bytes, payload_length: int, owner: str) -> bytes:
        """The authentic payload; raises AuthError (and keeps state) if the frame is bad."""
        if len(data) < payload_length + FRESHNESS_BYTES + self.mac_bytes:
            raise AuthError("length", f"frame 0x{frame_id:03X} has {len(data)} bytes")
        key = self.keys.get(owner)
        if key is None:
            raise AuthError("mac", f"no key of {owner!r} on this node")
        payload = bytes(data[:payload_length])
        i = payload_length + FRESHNESS_BYTES
        fresh = int.from_bytes(data[payload_length:i], "big")
        tag = bytes(data[i : i + self.mac_bytes])
        expected = mac(
            key, self._mac_input(frame_id, fresh, payload), self.algorithm, self.mac_bytes
        )
        if not hmac.compare_digest(tag, expected):
            raise AuthError("mac", f"frame 0x{frame_id:03X}: MAC mismatch")
        if fresh <= self.rx_freshness.get(frame_id, 0):
            raise AuthError(
                "replay",
                f"frame 0x{frame_id:03X}: freshness {fresh} <= last accepted "
                f"{self.rx_freshness.get(frame_id, 0)}",
            )
        self.rx_freshness[frame_id] = fresh
        return payload
