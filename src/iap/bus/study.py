"""Bus load and latency of a Swarmlink configuration: analysis and a bus-only simulation.

Traffic per second for n sub-UAVs: setpoint groups (n SETPOINT + 1 COMMIT) at the
setpoint rate; telemetry (2 frames per sub-UAV on classic CAN, 1 on CAN FD) at the
telemetry rate; heartbeats of every node. EMERGENCY and COMMAND are sporadic and left
out of the load (one frame each, when they happen).

Load = sum(frames/s x frame time) with either the frames' actual stuff bits
(representative payloads: near-hover setpoints and telemetry, random MACs) or the
worst case. Worst-case setpoint latency (release of a group to delivery of its
COMMIT): non-preemptive fixed-priority response time (Davis et al. 2007) -- one
lower-priority frame already on the wire (the longest telemetry or heartbeat frame),
then the n SETPOINTs, then the COMMIT, every frame with worst-case stuffing; valid
while this is shorter than the group period and the load is below 1 (else None).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from iap.bus.codec import SwarmlinkCodec
from iap.bus.dbc import MasterMode, NodeMode
from iap.bus.link import BusLink, bus_timing, percentiles
from iap.bus.node import Measurement
from iap.bus.secoc import SecOC, key_owner
from iap.bus.timing import BusTiming


@dataclass(frozen=True)
class TrafficLine:
    name: str
    frames_per_s: float
    payload_bytes: int
    wire_bytes: int  # with SecOC trailer and FD padding
    bits_typical: float
    bits_worst: int


@dataclass(frozen=True)
class BusAnalysis:
    n: int
    lines: list[TrafficLine]
    load_typical: float
    load_worst: float
    setpoint_latency_worst_s: float | None
    group_frames_s_typical: float  # time the n SETPOINTs + COMMIT take, actual stuffing

    def as_dict(self) -> dict:
        return {
            "n": self.n,
            "load_typical": self.load_typical,
            "load_worst": self.load_worst,
            "setpoint_latency_worst_s": self.setpoint_latency_worst_s,
            "lines": [line.__dict__ for line in self.lines],
        }


def _random_quat(rng, tilt_max_rad=0.6) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    a = rng.uniform(0.0, tilt_max_rad)
    return np.concatenate([[np.cos(a / 2)], np.sin(a / 2) * axis])


def representative_frames(codec: SwarmlinkCodec, secoc: SecOC | None, rng, n_samples=64):
    """Sample frames of each periodic function, as encoded on the wire."""
    out: dict[str, list[tuple[int, bytes]]] = {}

    def wire(frame, name, address):
        data = frame.data
        if secoc is not None:
            data = secoc.protect(frame.arbitration_id, data, key_owner(name, address))
        return frame.arbitration_id, data

    for k in range(n_samples):
        a = int(rng.integers(0, 32))
        g = int(rng.integers(0, 1 << 16))
        q = _random_quat(rng)
        T = rng.uniform(10.0, 25.0)
        out.setdefault("SETPOINT", []).append(wire(codec.setpoint(a, q, T, g), "SETPOINT", a))
        out.setdefault("COMMIT", []).append(
            wire(codec.commit(g, int(rng.integers(1, 1 << 32))), "COMMIT", 0)
        )
        tel = codec.telemetry(
            a, q, rng.normal(scale=0.5, size=3), T, rng.uniform(0, 40), 1, NodeMode.ACTIVE, g, k
        )
        for f, name in zip(tel, codec.telemetry_names, strict=True):
            out.setdefault(name, []).append(wire(f, name, a))
        hb = codec.encode(
            "HEARTBEAT_NODE",
            {"mode": NodeMode.ACTIVE, "health": 1, "applied_group": g % 256, "seq": k % 256},
            a,
        )
        out.setdefault("HEARTBEAT_NODE", []).append(wire(hb, "HEARTBEAT_NODE", a))
        hbm = codec.encode("HEARTBEAT_MASTER", {"mode": MasterMode.RUN, "seq": k % 256})
        out.setdefault("HEARTBEAT_MASTER", []).append(wire(hbm, "HEARTBEAT_MASTER", 0))
    return out


@lru_cache(maxsize=64)
def message_times(timing: BusTiming, auth: bool = False, mac_bytes: int = 8, seed: int = 0):
    """Per periodic function: (payload B, wire B, mean bits, worst bits, mean s, worst s)."""
    codec = SwarmlinkCodec(timing.fd)
    secoc = (
        SecOC.for_node(bytes(16), ["master", *map(str, range(32))], mac_bytes=mac_bytes)
        if auth
        else None
    )
    frames = representative_frames(codec, secoc, np.random.default_rng(seed))
    out = {}
    for name, samples in frames.items():
        wire_bytes = len(samples[0][1])
        bits = [timing.frame_bits(i, d) for i, d in samples]
        wc = timing.worst_case_bits(wire_bytes)
        out[name] = (
            codec.payload_length(name),
            wire_bytes,
            float(np.mean([b.total for b in bits])),
            wc.total,
            float(np.mean([timing.duration_s(b) for b in bits])),
            timing.duration_s(wc),
        )
    return out


def analyse(
    n: int,
    timing: BusTiming,
    setpoint_rate_hz: float,
    telemetry_rate_hz: float,
    heartbeat_rate_hz: float = 10.0,
    auth: bool = False,
    mac_bytes: int = 8,
    seed: int = 0,
) -> BusAnalysis:
    """Load (typical and worst case) and worst-case setpoint latency for n sub-UAVs."""
    times = message_times(timing, auth, mac_bytes, seed)
    telemetry = SwarmlinkCodec(timing.fd).telemetry_names
    rates = {
        "SETPOINT": n * setpoint_rate_hz,
        "COMMIT": setpoint_rate_hz,
        "HEARTBEAT_NODE": n * heartbeat_rate_hz,
        "HEARTBEAT_MASTER": heartbeat_rate_hz,
        **{name: n * telemetry_rate_hz for name in telemetry},
    }
    lines, load_t, load_w = [], 0.0, 0.0
    for name, fps in rates.items():
        payload, wire, bits_t, bits_w, t_typ, t_wc = times[name]
        load_t += fps * t_typ
        load_w += fps * t_wc
        lines.append(TrafficLine(name, fps, payload, wire, bits_t, bits_w))
    blocking = max(times[k][5] for k in (*telemetry, "HEARTBEAT_NODE", "HEARTBEAT_MASTER"))
    R = blocking + n * times["SETPOINT"][5] + times["COMMIT"][5]
    ok = load_w < 1.0 and R <= 1.0 / setpoint_rate_hz
    return BusAnalysis(
        n,
        lines,
        load_t,
        load_w,
        R if ok else None,
        n * times["SETPOINT"][4] + times["COMMIT"][4],
    )


def simulate_bus_only(cfg, model, duration_s: float, step_s: float, seed: int = 0) -> dict:
    """Run the in-loop link without physics: near-hover setpoints and telemetry.

    Gives the measured load and the latency distribution of a configuration (the
    arbitration and phasing of real traffic, which the analysis bounds).
    """
    rng = np.random.default_rng(seed)
    link = BusLink(cfg, model, step_s, seed)
    n = model.n
    hover_n = model.hover_thrust_total_n / n
    from scipy.spatial.transform import Rotation

    for k in range(int(round(duration_s / step_s)) + 1):
        t = k * step_s
        q = np.array([_random_quat(rng, 0.3) for _ in range(n)])
        thrust = hover_n + rng.normal(scale=1.0, size=n)
        R = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
        meas = [
            Measurement(q[i], rng.normal(scale=0.3, size=3), float(thrust[i]), 20.0)
            for i in range(n)
        ]
        link.step(t, thrust, R, meas)
    out = link.finish(duration_s)
    out["setpoint_latency_s"] = percentiles(link.commit_latencies_s())
    return out


def timing_of(cfg) -> BusTiming:
    return bus_timing(cfg)
