"""Helpers for the NatNet tests: a pcapng reader, free loopback ports, rich synthetic frames."""

from __future__ import annotations

import socket
import struct
from pathlib import Path

import numpy as np

from drivers.natnet import protocol as P
from simulators.natnet.capture import read_pcapng

DATA = Path(__file__).resolve().parent / "data"
V3 = DATA / "natnet-v3"
V2 = DATA / "natnet-v2"


def read_pcapng_udp(path: Path) -> list[dict]:
    """UDP datagrams of a pcapng capture as dicts (src, dst, sport, dport, payload, ts)."""
    return [vars(d) for d in read_pcapng(path)]


def free_udp_ports(n: int) -> list[int]:
    """``n`` distinct loopback UDP ports that were free a moment ago (all bound at once, so no
    two are the same)."""
    socks = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def rich_frame(version: P.Version, seed: int = 0, n_markers: int = 7) -> P.FrameOfData:
    """A frame with every section filled (what ``version`` can carry), from a seeded generator."""
    rng = np.random.default_rng(seed)

    def f32(*shape):
        return rng.normal(size=shape).astype(np.float32)

    rb = np.zeros(3, P.RIGID_BODY_DTYPE)
    rb["id"], rb["pos"], rb["rot"] = [1, 2, 9], f32(3, 3), f32(3, 4)
    if version >= (2, 0):
        rb["error"] = f32(3)
    if version >= (2, 6):
        rb["params"] = [1, 0, 1]
    legacy = None
    if version < (3, 0):
        legacy = [P.RigidBodyMarkers(f32(k + 1, 3), np.arange(k + 1, dtype=np.int32) + 10,
                                     f32(k + 1)) for k in range(3)]
        if version < (2, 0):
            legacy = [P.RigidBodyMarkers(m.pos) for m in legacy]
    lab = np.zeros(n_markers, P.MARKER_DTYPE)
    lab["id"] = (3 << 16) | np.arange(1, n_markers + 1)
    lab["pos"], lab["size"] = f32(n_markers, 3), np.abs(f32(n_markers))
    if version >= (2, 6):
        lab["params"] = rng.integers(0, 64, n_markers)
    if version >= (3, 0):
        lab["residual"] = np.abs(f32(n_markers))
    f = P.FrameOfData(frame_number=int(rng.integers(0, 2**31 - 1)),
                      marker_sets=[("Set A", f32(4, 3)), ("all", f32(2, 3))],
                      unlabeled=f32(5, 3), rigid_bodies=rb, rigid_body_markers=legacy, labeled=lab,
                      timecode=123456, timecode_sub=78)
    if version >= (2, 1):
        srb = rb.copy()
        srb["id"] = (5 << 16) | np.arange(1, 4)
        f.skeletons = [P.SkeletonData(5, srb, legacy)]
    if version >= (4, 1):
        am = lab[:3].copy()
        f.assets = [P.AssetData(11, rb[:2].copy(), am)]
    if version >= (2, 9):
        f.force_plates = [P.AnalogData(1, [f32(3) for _ in range(6)])]
    if version >= (2, 11):
        f.devices = [P.AnalogData(2, [f32(2), f32(0)])]
    if version < (3, 0):
        f.latency = float(np.float32(rng.random()))
    if version >= (2, 7):
        f.timestamp = float(rng.random() * 1000)
    elif version >= (2, 6):
        f.timestamp = float(np.float32(rng.random() * 1000))
    if version >= (3, 0):
        f.stamp_camera_mid_exposure, f.stamp_data_received, f.stamp_transmit = 10**12, 10**12 + 5, 10**12 + 9
    if version >= (4, 1):
        f.precision_secs, f.precision_frac = 1700000000, 12345
    if version >= (2, 6):
        f.params = P.FRAME_MODELS_CHANGED | P.FRAME_LIVE
    return f


def rich_modeldef(version: P.Version) -> P.ModelDef:
    """Descriptions of every type ``version`` has, with distinct values."""
    rb = P.RigidBodyDescription("Body", 4, -1, (0.1, 0.2, 0.3))
    if version >= (4, 2):
        rb.orientation = (0.0, 0.0, 0.0, 1.0)
    if version >= (3, 0):
        rb.marker_offsets = np.arange(9, dtype=np.float32).reshape(3, 3)
        rb.marker_labels = np.array([1, 2, 3], np.int32)
        if version >= (4, 0):
            rb.marker_names = ["a", "b", "c"]
    d: list[P.Description] = [P.MarkerSetDescription("Body", ["m1", "m2", "m3"]), rb,
                              P.SkeletonDescription("Skel", 7, [rb, P.RigidBodyDescription(
                                  rb.name + "2", 5, 4, (1.0, 2.0, 3.0), rb.orientation, rb.marker_offsets,
                                  rb.marker_labels, rb.marker_names)])]
    if version >= (3, 0):
        d += [P.ForcePlateDescription(1, "FP-1", 0.6, 0.4, (0.0, 0.0, 0.0),
                                      np.arange(144, dtype=np.float32), np.arange(12, dtype=np.float32),
                                      2, 1, ["Fx", "Fy", "Fz"]),
              P.DeviceDescription(2, "EMG", "SN2", 1, 1, ["ch1", "ch2"]),
              P.CameraDescription("Cam 1", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))]
    if version >= (4, 1):
        d.append(P.AssetDescription("Asset", 1, 12, [rb], [P.AssetMarkerDescription("am", 3, (0.5, 0.5, 0.5),
                                                                                     0.01, 2)]))
    return P.ModelDef(d)


def fuzz_corpus() -> list[tuple[bytes, P.Version]]:
    """Seed packets for mutation: every real capture plus rich frames/MODELDEFs of every version."""
    seeds = [(p.read_bytes(), (3, 0)) for p in sorted(V3.glob("*.bin"))]
    seeds += [(p.read_bytes(), v) for p in sorted(V2.glob("*.bin"))
              for v in [{"1.5.0": (2, 5), "1.7.2": (2, 7), "1.9.0": (2, 9)}[p.name.split("-")[2]]]]
    for v in P.SUPPORTED_VERSIONS:
        seeds.append((P.encode_frame(rich_frame(v, seed=1, n_markers=4), v), v))
        seeds.append((P.encode_modeldef(rich_modeldef(v), v), v))
    return seeds


def fuzz_packets(n: int, seed: int = 0):
    """``n`` deterministic (packet, version) pairs: mutated real packets and random ones.

    Mutations: bit flips, random bytes, insertions, deletions, truncation, huge counts, and a
    header length fixed up (or not) to match, so that the decoder sees deep malformed bodies
    and not only bad headers.
    """
    rng = np.random.default_rng(seed)
    corpus = fuzz_corpus()
    versions = P.SUPPORTED_VERSIONS
    for _ in range(n):
        kind = rng.random()
        if kind < 0.1:                                           # random bytes, random header
            body = rng.bytes(int(rng.integers(0, 600)))
            msg = int(rng.choice([0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 100, int(rng.integers(0, 65536))]))
            pkt = struct.pack("<HH", msg, len(body) if rng.random() < 0.7 else int(rng.integers(0, 65536))) + body
            yield pkt, versions[int(rng.integers(0, len(versions)))]
            continue
        raw, v = corpus[int(rng.integers(0, len(corpus)))]
        b = bytearray(raw)
        for _ in range(int(rng.integers(1, 6))):
            op = rng.random()
            if not b:
                break
            i = int(rng.integers(0, len(b)))
            if op < 0.35:
                b[i] ^= 1 << int(rng.integers(0, 8))
            elif op < 0.55:
                b[i] = int(rng.integers(0, 256))
            elif op < 0.65:
                b[i:i] = rng.bytes(int(rng.integers(1, 9)))
            elif op < 0.75:
                del b[i:i + int(rng.integers(1, 9))]
            elif op < 0.85:
                b = b[:i]
            elif op < 0.95 and i + 4 <= len(b):                  # an absurd count or size
                b[i:i + 4] = struct.pack("<i", int(rng.choice([-1, 2**31 - 1, 65535, 1 << 20])))
            else:
                b.extend(rng.bytes(int(rng.integers(1, 32))))
        if len(b) >= 4 and rng.random() < 0.8:                   # keep the header consistent
            b[2:4] = struct.pack("<H", min(len(b) - 4, 0xFFFF))
        if rng.random() < 0.2:
            v = versions[int(rng.integers(0, len(versions)))]
        yield bytes(b), v
