"""Fuzz targets for the device protocols: NatNet decode, Xbus, Joy-Con and DualSense.

Each target is ``<name>_inputs(count, seed)`` (deterministic (label, bytes) pairs, made from real
captures or from the simulators' own encoders, then mutated) and ``<name>_run(bytes)`` ("ok",
"refused" or "uncaught", see :mod:`_fuzz_util`).  The device targets go through the code the live
drivers run, in process and without hardware:

- ``xbus``: an :class:`~drivers.xbus.device.MtiDevice` reads the mutated byte stream from a
  stand-in serial port in chunks cut at random boundaries (as a UART delivers them): deframing
  (:class:`~drivers.xbus.protocol.XbusParser`), MTData2, the sample conversion and
  :func:`~coach_live.inertial.samples.check_sample`.  One input in sixteen goes through a whole
  :class:`~drivers.xbus.driver.XbusDriver` (alignment, fusion, body model) as well;
- ``joycon`` / ``dualsense``: the driver (:class:`~drivers.joycon.driver.JoyConDriver`,
  :class:`~drivers.dualsense.driver.DualSenseDriver`) on a stand-in HID transport that answers
  with the mutated conversation: handshake replies and calibration, then input reports.  One
  input in sixteen also feeds its first samples to the suit's frames consumer
  (:class:`~drivers.hid_imu.SuitFrames`: fusion and body model), as ``drive --suit`` does.

"refused" is the driver's own error type escaping (CoachLiveError: a failed handshake is a
DeviceError) or a drop the driver counted (bad checksum, garbage bytes, malformed reports or
samples); "uncaught" is any other exception, or an output that breaks its contract (a sample
that is not finite, a quaternion that is not unit, a frame with a valid joint that is not
finite: an AssertionError naming it).  Fusion and the body model cost about 0.1–0.3 ms per
sample, which is why only a deterministic subset of inputs pays for them.
"""

from __future__ import annotations

import copy
import math
import random
import re
import struct
import types
from collections import deque
from functools import lru_cache
from pathlib import Path
from typing import Iterator

import numpy as np

from _fuzz_util import guarded, mutate_bytes, mutate_records, pack, unpack
from coach_live.errors import CoachLiveError, DecodeError, DeviceError

DATA = Path(__file__).resolve().parent / "data"
#: A serial port path that cannot exist: a device that drops its port never reopens a real one.
NO_PORT = "/nonexistent/coach-live-fuzz-mti"
#: Every how many inputs one goes through fusion and the body model as well, and with how many
#: samples at most (about 0.3 ms each).
CONSUMER_EVERY = 16
CONSUMER_SAMPLES = 12


# =========================================================================== shared checks

def _finite3(v) -> bool:
    return len(v) == 3 and math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


def check_sample(s) -> None:
    """What every sample a driver hands on must satisfy (after ``check_sample`` refused the rest)."""
    if not math.isfinite(s.time_s):
        raise AssertionError(f"sample time {s.time_s!r} is not finite")
    for name in ("acc", "gyr", "mag"):
        v = getattr(s, name)
        if v is not None and not (np.ndim(v) == 1 and _finite3(v)):
            raise AssertionError(f"sample {name} {v!r} is not three finite numbers")
    if s.quat is not None:
        q = s.quat
        if np.ndim(q) != 1 or len(q) != 4 or not abs(sum(float(x) * float(x) for x in q) - 1.0) < 1e-6:
            raise AssertionError(f"sample quaternion {q!r} is not unit")
    if s.acc is None or s.gyr is None:
        if s.quat is None:
            raise AssertionError("sample has neither a quaternion nor acc and gyr")


def check_frame(frame) -> None:
    """A delivered frame must be self-consistent (names, shapes, finite where valid)."""
    n = len(frame.joints)
    if frame.positions.shape != (n, 3) or frame.valid.shape != (n,) or len(set(frame.joints)) != n:
        raise AssertionError(f"inconsistent frame: {n} joints, positions {frame.positions.shape}, "
                             f"valid {frame.valid.shape}")
    if not np.isfinite(frame.positions[frame.valid]).all():
        raise AssertionError(f"frame {frame.seq} of '{frame.performer_id}' has a valid joint that is not "
                             f"finite: {frame.positions[frame.valid & ~np.isfinite(frame.positions).all(1)][:1]}")
    if not math.isfinite(frame.time_s):
        raise AssertionError(f"frame time {frame.time_s!r} is not finite")


_SHARED = (type, types.FunctionType, types.MethodType, types.BuiltinFunctionType, types.ModuleType)


def _fresh(obj, depth: int = 0, memo: dict[int, object] | None = None):
    """A copy of a consumer template that shares nothing mutable with it (cheaper than deepcopy:
    arrays, dicts and lists are copied one level, plain objects recursively).  An object reached
    twice (a driver's body, also held by its calibrator) is copied once, as deepcopy would."""
    memo = {} if memo is None else memo
    if id(obj) in memo:
        return memo[id(obj)]
    if isinstance(obj, np.ndarray):
        out = obj.copy()
    elif isinstance(obj, dict):
        out = {k: _fresh(v, depth + 1, memo) if isinstance(v, np.ndarray) else v for k, v in obj.items()}
    elif isinstance(obj, list):
        out = list(obj)
    elif isinstance(obj, deque):
        out = deque(obj, obj.maxlen)
    elif depth > 3 or not hasattr(obj, "__dict__") or isinstance(obj, _SHARED):
        return obj
    else:
        out = copy.copy(obj)
        memo[id(obj)] = out
        for k, v in vars(out).items():
            setattr(out, k, _fresh(v, depth + 1, memo))
        return out
    memo[id(obj)] = out
    return out


# =========================================================================== NatNet decode

def natnet_inputs(count: int, seed: int) -> Iterator[tuple[str, bytes]]:
    """Mutated and random NatNet packets (``tests/_natnet_util.fuzz_packets``) with the bitstream
    they are decoded as in the first two bytes."""
    from _natnet_util import fuzz_packets

    for k, (pkt, v) in enumerate(fuzz_packets(count, seed)):
        yield f"#{k} v{v[0]}.{v[1]} {pkt[:4].hex()}", bytes(v) + pkt


def _natnet(data: bytes) -> tuple[str, str]:
    from drivers.natnet import protocol as P

    body_types = {P.FRAMEOFDATA: P.FrameOfData, P.MODELDEF: P.ModelDef, P.SERVERINFO: P.ServerInfo,
                  P.CONNECT: P.Sender, P.DISCOVERY: P.Sender, P.ECHOREQUEST: int,
                  P.ECHORESPONSE: P.EchoResponse, P.REQUEST: str, P.MESSAGESTRING: str,
                  P.RESPONSE: (int, str)}
    version, pkt = (data[0], data[1]), data[2:]
    msg_id, length = struct.unpack_from("<HH", pkt) if len(pkt) >= 4 else (None, None)
    m = P.decode(pkt, version)
    if msg_id is None or 4 + length > len(pkt) or msg_id not in P.KNOWN_IDS:
        raise AssertionError(f"accepted a packet whose header is impossible: {pkt[:4].hex()}")
    if m.msg_id != msg_id or not isinstance(m.body, body_types.get(msg_id, type(None))):
        raise AssertionError(f"packet 0x{msg_id:04x} decoded to message {m.msg_id} with a {type(m.body).__name__}")
    if msg_id == P.FRAMEOFDATA:  # whatever decodes is a consistent frame: it encodes again
        P.decode(P.encode_frame(m.body, version), version)
    return "ok", ""


natnet_run = guarded(_natnet, (DecodeError,))


# =========================================================================== Xbus

def _imu_recording(sensor_id: str, n: int = 48, rate: float = 100.0, phase: float = 0.0):
    """A short synthetic IMU recording with a device quaternion (for the virtual MTi)."""
    from coach_live.inertial.rotations import quat_mul
    from simulators.imu_synth import ImuRecording

    t = np.arange(n) / rate
    ang = 0.8 * np.sin(2 * np.pi * 0.7 * t + phase)
    q = np.stack([np.cos(ang / 2), np.sin(ang / 2), np.zeros(n), np.zeros(n)], 1)
    q = np.array([quat_mul(np.array([np.cos(0.3), 0.0, 0.0, np.sin(0.3)]), r) for r in q])
    acc = np.stack([0.3 * np.sin(t * 5), 9.81 * np.cos(ang), 9.81 * np.sin(ang)], 1)
    gyr = np.stack([np.gradient(ang, t), 0.1 * np.cos(t * 3), np.zeros(n)], 1)
    mag = np.tile([20.0, 5.0, -42.0], (n, 1))
    return ImuRecording(sensor_id, t + 12.5, acc, gyr, mag, q)


def _mti300_payloads() -> list[bytes]:
    text = (DATA / "xbus-mti300" / "mtmanager_packets.md").read_text()
    return [bytes.fromhex(h) for h in re.findall(r"## Raw Data\s+```\s*\n([0-9A-Fa-f \n]+?)\n```", text)]


@lru_cache(maxsize=1)
def xbus_seeds() -> tuple[tuple[str, int, tuple[bytes, ...]], ...]:
    """(name, device configuration, framed messages): the real captures, the MTi-300 payloads,
    and the virtual MTi's output in every precision and coordinate frame, alone and as a bus."""
    from drivers.xbus import protocol as xp
    from drivers.xbus.device import output_configuration
    from simulators.xbus.virtual import VirtualMti

    seeds = []
    for path in sorted(DATA.glob("xbus-mtig710/*/output.bin")):
        msgs = xp.parse_stream(path.read_bytes())
        seeds.append((f"mtig710-{path.parent.name}", 0,
                      tuple(xp.encode_message(m.mid, m.data, m.bid) for m in msgs)))
    seeds.append(("mti300", 0, tuple(xp.encode_message(xp.MID_MTDATA2, p) for p in _mti300_payloads() * 3)))
    rec = _imu_recording("s0")
    for prec in (xp.PREC_FLOAT32, xp.PREC_FP1220, xp.PREC_FP1632, xp.PREC_FLOAT64):
        for coords in (xp.COORD_ENU, xp.COORD_NED, xp.COORD_NWU):
            sim = VirtualMti(rec)
            sim.output = output_configuration(prec, coords)
            seeds.append((f"sim-p{prec}-c{coords}", 0,
                          tuple(xp.encode_message(xp.MID_MTDATA2, sim._sample_payload(rec, k))
                                for k in range(len(rec.times)))))
    recs = [rec, _imu_recording("s1", phase=1.0)]
    sim = VirtualMti(recs)
    seeds.append(("sim-bus", 1, tuple(xp.encode_message(xp.MID_MTDATA2, sim._sample_payload(r, k), bid)
                                      for k in range(len(rec.times)) for r, bid in zip(recs, sim.bids))))
    return tuple(seeds)


def _items(payload: bytes) -> list[tuple[int, int, int]]:
    """(offset, xdi, size) of the MTData2 items a payload seems to hold (stops where it breaks)."""
    out, i = [], 0
    while i + 3 <= len(payload):
        size = payload[i + 2]
        out.append((i, (payload[i] << 8) | payload[i + 1], size))
        i += 3 + size
    return out


_ODD_F32 = [struct.pack(">f", x) for x in (math.nan, math.inf, -math.inf, 0.0, -0.0, 3.4e38, 1e-45, 2.0, -1.0)]
_ODD_F64 = [struct.pack(">d", x) for x in (math.nan, math.inf, 1e308, -1e308, 0.0, 5e-324, 2.0)]


def _mutate_payload(payload: bytes, rng: random.Random) -> tuple[str, bytes]:
    """A mutation of an MTData2 payload that keeps its framing plausible: an item's identity
    (field, precision or coordinate bits), its size byte, or its value (NaN, infinity, huge,
    zero, a counter or sample time at its wrap), else a generic byte mutation."""
    from drivers.xbus import protocol as xp

    items = _items(payload)
    b = bytearray(payload)
    if not items or rng.random() < 0.3:
        fields = [(off, 2, ">") for off, _, _ in items] + [(off + 2, 1, ">") for off, _, _ in items]
        return mutate_bytes(payload, rng, fields)
    off, xdi, size = rng.choice(items)
    op = rng.choice(("xdi", "prec", "coords", "size", "value", "value", "value"))
    if op == "xdi":
        new = rng.choice((rng.randrange(0x10000), *xp.FIELDS, 0x2010 | rng.randrange(16), 0xFFFF))
        b[off:off + 2] = struct.pack(">H", new)
    elif op == "prec":
        b[off + 1] = (b[off + 1] & ~xp.XDI_PREC_MASK) | rng.randrange(4)
    elif op == "coords":
        b[off + 1] = (b[off + 1] & ~xp.XDI_COORD_MASK) | rng.choice((0, 4, 8, 12))
    elif op == "size":
        b[off + 2] = rng.choice((0, 1, size - 1, size + 1, 0xFF, rng.randrange(256))) & 0xFF
    else:
        spec = xp.FIELDS.get(xdi & xp.XDI_FIELD_MASK)
        start, end = off + 3, min(len(b), off + 3 + size)
        if spec is not None and spec.kind == "float":
            w = xp.PRECISION_SIZES[xdi & xp.XDI_PREC_MASK]
            odd = _ODD_F64 if w == 8 else _ODD_F32 if w == 4 else [b"\x7f\xff\xff\xff\x7f\xff", bytes(6)]
            for k in range(start, end - w + 1, w):
                if rng.random() < 0.5:
                    b[k:k + w] = rng.choice(odd)[:w]
        elif end > start:
            b[start:end] = rng.choice((b"\xff" * size, bytes(size), rng.randbytes(size)))[:end - start]
    return f"{op}@{off}", bytes(b)


def _mutate_message(msg: bytes, rng: random.Random) -> tuple[str, bytes]:
    """One mutation of one framed Xbus message.  Most keep a valid checksum, so that damaged
    payloads reach the MTData2 decoder and the sample checks and do not stop at the framing."""
    from drivers.xbus import protocol as xp

    if len(msg) < 5:  # already cut short by an earlier mutation
        return mutate_bytes(msg, rng)
    ext = len(msg) > 5 and msg[3] == 0xFF
    hdr = 6 if ext else 4
    bid, mid, data = msg[1], msg[2], msg[hdr:-1]
    op = rng.choice(("payload", "payload", "payload", "payload", "bytes", "bid", "mid", "len", "checksum"))
    if op == "payload":
        how, data = _mutate_payload(data, rng)
        if len(data) > xp.MAX_DATA:
            data = data[:xp.MAX_DATA]
        return f"payload[{how}]", xp.encode_message(mid, data, bid)
    if op == "bytes":
        return mutate_bytes(msg, rng, [(3, 1, ">")] + ([(4, 2, ">")] if ext else []))
    if op == "bid":
        return op, xp.encode_message(mid, data, rng.choice((0, 1, 2, 3, 0xFE, 0xFF, rng.randrange(256))))
    if op == "mid":
        return op, xp.encode_message(rng.choice((xp.MID_WAKEUP, xp.MID_ERROR, xp.MID_DEVICE_ID, 0x37,
                                                 rng.randrange(256))), data, bid)
    if op == "len":  # a length byte or an extended length the message does not hold
        b = bytearray(msg)
        n = rng.choice((xp.MAX_DATA, xp.MAX_DATA + 1, 0xFFFF, len(data) + 1, len(data) + 300, rng.randrange(0x10000)))
        if rng.random() < 0.7:
            b[3:hdr] = bytes([0xFF]) + struct.pack(">H", n)
        else:
            b[3:hdr] = bytes([rng.choice((0, 0xFE, len(data) + 1))])
        if rng.random() < 0.5:
            b[-1] = (-sum(b[1:-1])) & 0xFF
        return f"len={n}", bytes(b)
    b = bytearray(msg)
    b[-1] ^= 1 << rng.randrange(8)
    return op, bytes(b)


def _mutate_stream(msgs: list[bytes], rng: random.Random, others: list[list[bytes]]) -> tuple[str, bytes]:
    """Message-level mutations, then stream-level ones: runs of preambles or false headers,
    garbage, a message spliced into the middle of another, truncation."""
    how, msgs = mutate_records(msgs, rng, _mutate_message, others)
    stream = bytearray(b"".join(msgs))
    done = [how]
    for _ in range(rng.choice((0, 0, 1, 1, 2))):
        op = rng.choice(("preambles", "false_headers", "garbage", "splice", "truncate"))
        i = rng.randrange(len(stream) + 1)
        if op == "preambles":
            n = rng.choice((1, 2, 5, 64, 300)) if rng.random() < 0.97 else rng.choice((4096, 65536))
            stream[i:i] = b"\xfa" * n
        elif op == "false_headers":
            n = rng.choice((1, 3, 20, 200)) if rng.random() < 0.97 else 8000
            stream[i:i] = rng.choice((b"\xfa\xff\x36\xff\x07\xff", b"\xfa\xff\x36\xfe", b"\xfa\xfa\xff")) * n
        elif op == "garbage":
            stream[i:i] = rng.randbytes(rng.randint(1, 40))
        elif op == "splice":
            other = rng.choice(rng.choice(others))
            stream[i:i] = other[:rng.randrange(1, len(other) + 1)]
        else:
            del stream[i:]
        done.append(f"{op}@{i}")
    return ",".join(done), bytes(stream)


def xbus_inputs(count: int, seed: int) -> Iterator[tuple[str, bytes]]:
    """``count`` mutated Xbus streams (every sixth one as it is): a window of 2–8 messages of
    a seed stream.  Layout: u8 device configuration (bit 0: a bus of two; bit 7: the whole
    driver), u32 chunking seed, the bytes."""
    rng = random.Random(seed)
    seeds = xbus_seeds()
    everything = [list(m) for _, _, m in seeds]
    for k in range(count):
        name, config, msgs = seeds[k % len(seeds)]
        n = rng.randint(2, 8)
        a = rng.randrange(max(1, len(msgs) - n))
        window = list(msgs[a:a + n])
        if k % 6 == 0:
            how, stream = "as-is", b"".join(window)
        else:
            how, stream = _mutate_stream(window, rng, everything)
        config |= 0x80 if k % CONSUMER_EVERY == 3 else 0
        yield f"{name}[{a}:{a + n}]:{how}", bytes([config]) + struct.pack("<I", rng.getrandbits(32)) + stream


class _Line:
    """A serial port whose reads return the stream in the chunks it was cut into."""

    def __init__(self, chunks: list[bytes]) -> None:
        self.chunks = deque(chunks)

    @property
    def in_waiting(self) -> int:
        return len(self.chunks[0]) if self.chunks else 0

    def read(self, n: int = 1) -> bytes:
        return self.chunks.popleft() if self.chunks else b""

    def write(self, data: bytes) -> int:
        return len(data)

    def fileno(self) -> int:
        return -1

    def close(self) -> None:
        pass


def _chunks(stream: bytes, rng: random.Random) -> list[bytes]:
    """The stream cut as a serial port might deliver it: now and then byte by byte, mostly in
    reads of up to 8, 64, 600 or 4096 bytes; a long stream in at most about 100 reads."""
    top = rng.choices((1, 8, 64, 600, 4096), (3, 12, 35, 30, 20))[0]
    top = max(top, len(stream) // 50)
    out, i = [], 0
    while i < len(stream):
        n = rng.randint(1, top)
        out.append(stream[i:i + n])
        i += n
    return out


@lru_cache(maxsize=2)
def _xbus_body(bus: bool):
    from coach_live.inertial.body import Body, template_offsets
    return Body(template_offsets(), {"pelvis": "s0", "trunk": "s1"} if bus else {"pelvis": "s0"})


def _xbus(data: bytes) -> tuple[str, str]:
    from drivers.xbus.device import MtiDevice
    from drivers.xbus.driver import XbusDriver

    config, chunk_seed, stream = data[0], struct.unpack_from("<I", data, 1)[0], data[5:]
    bus = bool(config & 1)
    line = _Line(_chunks(stream, random.Random(chunk_seed)))
    device = MtiDevice(NO_PORT, "s0", bus={1: "s0", 2: "s1"} if bus else None)
    device.serial = line
    driver = (XbusDriver([device], _fresh(_xbus_body(bus)), "p1", calibration_s=0.05, still_rad_s=1000.0)
              if config & 0x80 else None)  # any motion counts as still: fuzz inputs reach the solver
    reads = 0
    while line.chunks and device.serial is line:  # a WakeUp drops the port: the input ends there
        reads += 1
        if driver is None:
            for s in device.read():
                check_sample(s)
        else:
            for f in driver.read(0.0):
                check_frame(f)
    p = device.parser
    if p.work > 7 * len(stream) + 6 * reads + 6:
        raise AssertionError(f"the parser did {p.work} units of work for {len(stream)} bytes in {reads} reads")
    drops = p.garbage_bytes + p.checksum_errors + p.length_errors + device.decode_errors
    if drops:
        return "refused", (f"{p.garbage_bytes} garbage bytes, {p.checksum_errors} checksum errors, "
                           f"{p.length_errors} length errors, {device.decode_errors} decode errors: "
                           f"{device.last_error}")
    return "ok", ""


xbus_run = guarded(_xbus, (CoachLiveError,))


# =========================================================================== HID (Joy-Con, DualSense)

class _Replay:
    """A HID transport answering with a recorded conversation: reads return the next report;
    feature report 0x05 is ``feature``.  Once the reports are used up, a read during the
    handshake fails as an unplugged device does (so a lost reply costs nothing) and a read
    while streaming returns nothing (the device is quiet)."""

    def __init__(self, reports: list[bytes], feature: bytes = b"") -> None:
        self.reports = deque(reports)
        self.feature = feature
        self.streaming = False

    def read(self, size: int, timeout_ms: int) -> bytes:
        if self.reports:
            return self.reports.popleft()[:size]
        if self.streaming:
            return b""
        raise DeviceError("the recorded conversation ended during the handshake")

    def write(self, data: bytes) -> int:
        return len(data)

    def get_feature_report(self, report_id: int, size: int) -> bytes:
        return self.feature[:size]

    def send_feature_report(self, data: bytes) -> int:
        return len(data)

    def close(self) -> None:
        pass


class _Recorder:
    """A pass-through transport noting every non-empty report read (to record seeds)."""

    def __init__(self, inner) -> None:
        self.inner, self.reads = inner, []

    def read(self, size: int, timeout_ms: int) -> bytes:
        r = self.inner.read(size, timeout_ms)
        if r:
            self.reads.append(bytes(r))
        return r

    def __getattr__(self, name):
        return getattr(self.inner, name)


def _hid_recording(seconds: float = 1.0):
    from simulators.joycon.recording import ImuRecording

    t = np.arange(0.0, seconds, 0.002)
    acc = np.stack([0.8 * np.sin(3 * t), 9.7 + 0.5 * np.cos(5 * t), 1.2 * np.sin(2 * t)], 1)
    gyr = np.stack([1.5 * np.sin(4 * t), -0.7 * np.cos(3 * t), 0.3 * np.sin(9 * t)], 1)
    return ImuRecording(t, acc, gyr, "fuzz")


@lru_cache(maxsize=1)
def _suit_path() -> str:
    from _fuzz_util import _Scratch

    path = _Scratch.file(".suit.toml")
    # any motion counts as still (still_rad_s): fuzz inputs calibrate at once and reach the solver
    path.write_text('[suit]\nname = "fuzz"\ncalibration_s = 0.02\nstill_rad_s = 1000.0\n\n'
                    '[sensors.pelvis]\nid = "imu"\n')
    return str(path)


@lru_cache(maxsize=1)
def _suit_frames():
    from drivers.hid_imu import SuitFrames
    return SuitFrames(_suit_path(), "imu", "p1")


def _consume(samples: list) -> list:
    """Samples (the first :data:`CONSUMER_SAMPLES`) through a fresh copy of the suit's frames
    consumer; the frames are checked."""
    frames = _fresh(_suit_frames())(samples[:CONSUMER_SAMPLES])
    for f in frames:
        check_frame(f)
    return frames


def _hid_drive(driver_class, transport: _Replay, consumer: bool, **kwargs) -> tuple[str, str]:
    """Open ``driver_class`` on ``transport`` (its handshake), then read until the reports are
    used up, checking every sample (and, with ``consumer``, the frames made of them)."""
    try:
        driver = driver_class(lambda: transport, sensor_id="imu", **kwargs)
    except DeviceError as exc:  # the handshake or the calibration failed: the driver says so
        return "refused", str(exc)
    transport.streaming = True
    taken = []
    while transport.reports and driver.session is not None:
        samples = driver.read_samples(0.0)
        for s in samples:
            check_sample(s)
        taken += samples if consumer else []
    if taken:
        _consume(taken)
    st = driver.stats
    if st.malformed or st.errors:
        return "refused", f"{st.malformed} malformed, {st.errors} errors: {st.last_error}"
    return "ok", ""


@lru_cache(maxsize=1)
def joycon_seeds() -> tuple[tuple[str, int, tuple[bytes, ...]], ...]:
    """Conversations of the simulated controllers with the real session: (name, flags (bit 0:
    USB handshake), the handshake replies the session read, then 16 full reports)."""
    from drivers.joycon import protocol as p
    from drivers.joycon.driver import JoyConSession
    from simulators.joycon.device import SimulatedJoyCon

    rec = _hid_recording()
    user = p.ImuCalibration((12, -40, 7), (16000, 16500, 16390), (-3, 8, 30), (13300, 13450, 13390))
    seeds = []
    for name, product, usb, user_cal in (("right", p.PRODUCT_JOYCON_RIGHT, False, None),
                                         ("left", p.PRODUCT_JOYCON_LEFT, False, None),
                                         ("pro-usb", p.PRODUCT_PRO, True, None),
                                         ("right-user-cal", p.PRODUCT_JOYCON_RIGHT, False, user)):
        sim = SimulatedJoyCon(rec, product_id=product, user_calibration=user_cal, realtime=False)
        t = _Recorder(sim)
        session = JoyConSession(t, usb=usb)
        session.setup()
        while len(t.reads) < 64 and session.read_samples(0.0):
            pass
        replies = [r for r in t.reads if r[0] != p.REPORT_FULL]
        reports = [r for r in t.reads if r[0] == p.REPORT_FULL]
        seeds.append((name, int(usb), tuple(replies), tuple(reports[:16])))
    return tuple(seeds)


def _joycon_fields(report: bytes) -> list[tuple[int, int, str]]:
    # timer, battery, buttons, sticks; reply: ack, subcommand, SPI address and length; IMU counts
    fields = [(1, 1, "<"), (2, 1, "<"), (3, 3, "<"), (6, 3, "<"), (13, 1, "<"), (14, 1, "<"),
              (15, 4, "<"), (19, 1, "<"), (20, 2, "<"), (22, 2, "<")]
    return fields + [(13 + 2 * k, 2, "<") for k in range(18)]


def _mutate_hid_report(report: bytes, rng: random.Random) -> tuple[str, bytes]:
    """A report with another id, a length off, or its fields and bytes mutated."""
    op = rng.random()
    if op < 0.06 and len(report) >= 49:  # the IMU reads zero (not enabled yet, or asleep)
        b = bytearray(report)
        at = 16 if report[0] == 0x01 else 13  # DualSense gyro+acc, Joy-Con three samples
        b[at:at + (12 if report[0] == 0x01 else 36)] = bytes(12 if report[0] == 0x01 else 36)
        return "zero-imu", bytes(b)
    if op < 0.15:
        return "id", bytes([rng.choice((0x21, 0x30, 0x31, 0x3F, 0x01, 0x00, 0x81, rng.randrange(256)))]) + report[1:]
    if op < 0.2:
        return "length", report[:rng.choice((0, 1, 12, 13, 14, 15, 20, 48, 63))] if rng.random() < 0.7 \
            else report + rng.randbytes(rng.randint(1, 40))
    return mutate_bytes(report, rng, _joycon_fields(report))


def _hid_inputs(seeds, count: int, seed: int, most: int) -> Iterator[tuple[str, bytes]]:
    """The handshake of a seed conversation and a window of 1..``most`` of its streamed
    reports, mutated (every sixth input as it is)."""
    rng = random.Random(seed)
    others = [list(h + r) for _, _, h, r in seeds]
    for k in range(count):
        name, flags, handshake, stream = seeds[k % len(seeds)]
        n = rng.randint(1, most)
        a = rng.randrange(len(stream) - n + 1)
        reports = handshake + stream[a:a + n]
        name = f"{name}[{a}:{a + n}]"
        if k % 6 == 0:
            how, out = "as-is", list(reports)
        else:
            how, out = mutate_records(list(reports), rng, _mutate_hid_report, others)
        if k % CONSUMER_EVERY == 3:  # through the consumer, whose filter starts at the first report
            flags |= 0x80
            if rng.random() < 0.3 and len(out) > len(handshake):
                first, out[len(handshake)] = _mutate_hid_report(out[len(handshake)], rng)
                how += f",first[{first}]"
        yield f"{name}:{how}", bytes([flags]) + pack(out)


def joycon_inputs(count: int, seed: int) -> Iterator[tuple[str, bytes]]:
    """Mutated Joy-Con conversations (every sixth one as it is).  Layout: u8 flags (bit 0: USB
    handshake, bit 7: through the suit consumer), then the reports (:func:`_fuzz_util.pack`)."""
    return _hid_inputs(joycon_seeds(), count, seed, 6)


def _joycon(data: bytes) -> tuple[str, str]:
    from drivers.joycon.driver import JoyConDriver

    flags = data[0] if data else 0
    return _hid_drive(JoyConDriver, _Replay(unpack(data[1:])), bool(flags & 0x80), usb=bool(flags & 1))


joycon_run = guarded(_joycon, (CoachLiveError,))


@lru_cache(maxsize=1)
def dualsense_seeds() -> tuple[tuple[str, int, tuple[bytes, ...]], ...]:
    """The simulated DualSense (two calibrations): (name, 0, (feature report 0x05,), 24 input reports)."""
    from drivers.dualsense import protocol as p
    from simulators.dualsense.device import CALIBRATION, SimulatedDualSense

    other = p.Calibration(gyro_bias=(-20, 11, 0), gyro_plus=(8900, 8700, 8850), gyro_minus=(-8700, -8900, -8805),
                          gyro_speed_plus=540, gyro_speed_minus=540, acc_plus=(8200, 8190, 8250),
                          acc_minus=(-8150, -8170, -8120))
    seeds = []
    for name, cal in (("default", CALIBRATION), ("other", other)):
        sim = SimulatedDualSense(_hid_recording(), calibration=cal, realtime=False)
        sim.buttons, sim.touch = 0x28, (p.TouchPoint(True, 3, 960, 540), p.TouchPoint(False, 4, 0, 0))
        feature = sim.get_feature_report(p.FEATURE_CALIBRATION, p.CALIBRATION_SIZE)
        reports = [sim.read(p.USB_INPUT_SIZE, 0) for _ in range(24)]
        seeds.append((name, 0, (feature,), tuple(reports)))
    return tuple(seeds)


def dualsense_inputs(count: int, seed: int) -> Iterator[tuple[str, bytes]]:
    """Mutated DualSense conversations: the first record is the calibration feature report, the
    rest input reports.  Layout as :func:`joycon_inputs` (flags bit 7: the suit consumer)."""
    return _hid_inputs(dualsense_seeds(), count, seed, 10)


def _dualsense(data: bytes) -> tuple[str, str]:
    from drivers.dualsense.driver import DualSenseDriver

    records = unpack(data[1:])
    feature, reports = (records[0], records[1:]) if records else (b"", [])
    return _hid_drive(DualSenseDriver, _Replay(reports, feature), bool(data[:1] and data[0] & 0x80))


dualsense_run = guarded(_dualsense, (CoachLiveError,))
