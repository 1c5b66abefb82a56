"""Fuzz targets for the runtime: the wire decoder, and the engine's message and control handling.

``wire``: seeds are messages of every type made by the encoder (frames with a joint mask or names
and an estimated mask, feedback with arrows, events and cue, events, status, hello, ends) and
control requests; mutations flip bytes, cut or extend messages, inflate counts and lengths (and
often fix the header's payload length so the decoder reads on), change version, type, flags and
topic, and replace JSON payloads by hostile ones (nested thousands deep, longer than accepted,
numbers of thousands of digits, not an object, not UTF-8).  ``run`` decodes with
:func:`coach_live.wire.decode` (control requests with :func:`~coach_live.wire.load_json`, as the
engine reads them) and checks that what decodes is consistent (header-only readers agree, arrays
have their shapes, and it encodes and decodes again).

``engine``: one :class:`~coach_live.runtime.engine_proc.EngineProcess` per process on inproc
ZeroMQ sockets (set up once, before the first input), with an expert built from the bundled C3D,
at most 4 performers and a short calibration window.  An input is a session: bus messages
(hello, frames, end) given to :meth:`~EngineProcess.handle` as the frame socket would, and control
requests sent through the engine's own REP socket (:meth:`~EngineProcess._serve_control`), from
a REQ socket.  Before each input the engine's per-session state is reset to what it was after
start-up, so every input meets the same engine.  Mutations: the wire mutations of the messages,
frames re-encoded with odd sequence numbers, times (back, far ahead, NaN), positions (NaN,
infinite, huge), joints or performer ids, and control requests with wrong types, unknown
commands and performers, deep or huge JSON.  After each input the engine's status must encode
into a message that a receiver accepts.

A comparator created for a new performer segment costs the engine about 25 ms, nearly all of it
spent deriving the same tables from the expert again; here a fresh one is a copy of one made
once for the same expert and configuration (about 1 ms), which behaves identically.

"refused": the code's own error type, a drop it counted (malformed, refused or unassigned
messages, late or implausible sequence numbers, errors answered to control requests); a
comparator exception the engine caught and counted is "refused" too but marked ``contained``
(the harness counts those separately: they are bugs behind a safety net).  "uncaught": anything
escaping ``handle`` or the control path, a reply that is not a JSON object with a boolean
``ok``, or a status a receiver would refuse.
"""

from __future__ import annotations

import copy
import json
import math
import os
import random
import struct
from functools import lru_cache
from pathlib import Path
from typing import Iterator

import numpy as np

from _fuzz_util import _Scratch, guarded, mutate_bytes, mutate_records, pack, unpack
from coach_live.errors import CoachLiveError, DecodeError

BUS, CONTROL = 0, 1


# =========================================================================== hostile JSON

def _deep(depth: int, rng: random.Random) -> bytes:
    if rng.random() < 0.5:
        return b"[" * depth + b"]" * depth
    return b'{"a":' * depth + b"1" + b"}" * depth


def hostile_json(rng: random.Random, kind: str = "object") -> tuple[str, bytes]:
    """A JSON text built to hurt a parser or a receiver; the label names it."""
    op = rng.choice(("deep", "deep", "huge", "digits", "not-object", "not-utf8", "literals",
                     "brackets-in-strings", "unterminated", "keys", "empty"))
    if op == "deep":
        depth = rng.choice((31, 32, 33, 100, 5000))
        inner = _deep(depth, rng)
        return f"deep{depth}", b'{"cmd":"stats","x":' + inner + b"}" if rng.random() < 0.5 else inner
    if op == "huge":
        n = rng.choice((70_000, 300_000))
        return f"huge{n}", b'{"cmd":"stats","pad":"' + b"x" * n + b'"}'
    if op == "digits":
        n = rng.choice((4300, 4301, 5000, 20000))
        return f"digits{n}", b'{"cmd":"set_sensitivity","value":' + b"7" * n + b'}'
    if op == "not-object":
        return op, rng.choice((b"[]", b"1", b'"stats"', b"null", b"true", b"[{}]", b"-0", b"1e999"))
    if op == "not-utf8":
        return op, b'{"cmd":"\xff\xfe"}'
    if op == "literals":
        return op, rng.choice((b'{"cmd":"set_tolerance","value":NaN}', b'{"cmd":"set_sensitivity","value":Infinity}',
                               b'{"cmd":"set_extremum_threshold","value":-Infinity}', b'{"performer_id":NaN}'))
    if op == "brackets-in-strings":
        return op, b'{"cmd":"stats","s":"' + b"[" * 5000 + b'\\"' + b"{" * 100 + b'"}'
    if op == "unterminated":
        return op, b'{"cmd":"stats","s":"' + b"[" * 100
    if op == "keys":
        return op, b"{" + b",".join(b'"k%d":%d' % (i, i) for i in range(5000)) + b"}"
    return op, b""


# =========================================================================== wire

def _wire_fields(msg: bytes) -> list[tuple[int, int, str]]:
    """Integer fields of a message worth inflating: header fields, and the counts and lengths
    at the start of the payload and at random places in it."""
    off = msg.find(b"\x00") + 1
    head = [(off + 4, 1, "<"), (off + 5, 1, "<"), (off + 6, 1, "<"), (off + 7, 1, "<"), (off + 8, 2, "<"),
            (off + 10, 2, "<"), (off + 12, 8, "<"), (off + 20, 8, "<"), (off + 28, 8, "<"), (off + 36, 4, "<")]
    p = off + 40
    body = [(p, 2, "<"), (p, 4, "<"), (p + 2, 2, "<")]
    rng = random.Random(len(msg))
    body += [(p + rng.randrange(max(1, len(msg) - p)), rng.choice((1, 2, 4)), "<") for _ in range(6)]
    return head + body


def _fix_length(msg: bytes) -> bytes:
    """The message with its header's payload length set to what it carries."""
    off = msg.find(b"\x00") + 1
    if off <= 0 or len(msg) < off + 40:
        return msg
    b = bytearray(msg)
    b[off + 36:off + 40] = struct.pack("<I", len(msg) - off - 40)
    return bytes(b)


def mutate_message(msg: bytes, rng: random.Random) -> tuple[str, bytes]:
    """One mutation of one wire message (see the module docstring)."""
    from coach_live import wire

    off = msg.find(b"\x00") + 1
    op = rng.choice(("bytes", "bytes", "bytes", "json", "topic", "version", "type", "flags", "count"))
    b = bytearray(msg)
    if op == "bytes":
        how, out = mutate_bytes(msg, rng, _wire_fields(msg))
        return f"bytes[{how}]", _fix_length(out) if rng.random() < 0.7 else out
    if op == "json":
        how, text = hostile_json(rng)
        return f"json[{how}]", _fix_length(bytes(b[:off + 40]) + text)
    if op == "topic":
        topic = rng.choice((b"", b"frame/", b"frame", b"feedback/p1", b"hello/p1", b"status/engine",
                            b"frame/" + b"x" * 200, b"frame/\xff\xfe", b"frame/p1/extra", b"event/p1",
                            b"frame/" + "ä".encode() * 40, rng.randbytes(8).replace(b"\x00", b"")))
        return f"topic={topic[:12]!r}", topic + (b"\x00" if rng.random() < 0.9 else b"") + bytes(b[off:])
    if len(b) < off + 40:
        return "short", bytes(b)
    if op == "version":
        b[off + 4:off + 6] = bytes(rng.choice(((1, 0), (1, 1), (1, 2), (1, 3), (1, 255), (0, 9), (2, 0))))
    elif op == "type":
        b[off + 6] = rng.choice((*wire.MESSAGE_TYPES.values(), 0, max(wire.MESSAGE_TYPES.values()) + 1, 255))
    elif op == "flags":
        flags = rng.choice((0, 1, 2, 3, 4, 6, 7, 0xFFFF)) ^ (b[off + 8] if rng.random() < 0.5 else 0)
        b[off + 8:off + 10] = struct.pack("<H", flags)
    else:
        b[off + 10:off + 12] = struct.pack("<H", rng.choice((0, 1, 20, 21, 22, 32, 255, 0xFFFF)))
    return op, bytes(b)


@lru_cache(maxsize=1)
def wire_seeds() -> tuple[tuple[str, bytes], ...]:
    """Messages of every type from the encoder, and control requests."""
    from coach_live import wire
    from coach_live.model import JOINTS, Arrow, ArrowSet, Feedback, Frame, RepetitionEvent

    rng = np.random.default_rng(3)

    def frame(pid, joints, estimated=False, source="optical"):
        n = len(joints)
        valid = rng.random(n) > 0.2
        pos = rng.normal(size=(n, 3))
        pos[~valid] = np.nan
        return Frame(pid, int(rng.integers(0, 10**6)), float(rng.random() * 100), int(rng.integers(1, 2**62)),
                     tuple(joints), pos, valid, source=source, estimated=(rng.random(n) > 0.5) if estimated else None)

    def feedback(joints, arrows, events, level="joint"):
        n = len(joints)
        a = lambda *s: rng.normal(size=s)  # noqa: E731
        return Feedback("p1", 42, 40, 0.4, 555, 37, tuple(joints), a(n, 3), a(n, 3), a(n, 3), a(n, 3),
                        np.abs(a(n)), a(n), rng.integers(-1, 2, n), rng.random(n) > 0.3, rep_id=3, progress=0.6,
                        score=0.8, level=level, sensitivity=0.03, arrows=arrows, directive="raise the right knee",
                        events=events, cue="1.2 m back to the start", body_tempo=1.1, body_timing=1)

    ev = [RepetitionEvent("p1", 3, "end", 2.5, 1.25, end_s=2.5, distance=None, score=0.875),
          RepetitionEvent("p1", 4, "start", 2.6, 2.6)]
    names = ("r_knee", "pelvis", "l_knee", "custom joint")
    arrows = [Arrow("r_forearm", np.ones(3), np.zeros(3), True), Arrow("l_shank", np.zeros(3), np.ones(3), False)]
    aset = ArrowSet(["a", "bb", "ccc"], rng.normal(size=(3, 3)), rng.normal(size=(3, 3)), np.array([True, False, True]))
    seeds = [("frame-all", wire.encode_frame(frame("p1", JOINTS), send_ns=1)),
             ("frame-subset-est", wire.encode_frame(frame("athlete-2", JOINTS[::3], True, "inertial"), send_ns=2)),
             ("frame-names", wire.encode_frame(frame("läufer", names), send_ns=3)),
             ("feedback-arrows", wire.encode_feedback(feedback(JOINTS[:8], arrows, ev[:1]), send_ns=4)),
             ("feedback-set", wire.encode_feedback(feedback(names, aset, ev, "segment"), send_ns=5)),
             ("feedback-empty", wire.encode_feedback(feedback(JOINTS[:2], [], []), send_ns=6)),
             ("event", wire.encode_event(ev[0], seq=7, send_ns=7)),
             ("status", wire.encode_status("engine", {"fps": 120.0, "performers": {"p1": {"frames": 10, "late": 0}},
                                                      "notices": ["x"], "latency_p99_ms": None}, send_ns=8)),
             ("hello", wire.encode_hello("p1", JOINTS, rate_hz=120.0, source="optical", extra={"session": "ab12"},
                                         send_ns=9)),
             ("end-frame", wire.encode_end("p1", send_ns=10)),
             ("end-feedback", wire.encode_end("p2", "feedback", send_ns=11))]
    return tuple(seeds)


def wire_inputs(count: int, seed: int) -> Iterator[tuple[str, bytes]]:
    """``count`` mutated messages and control requests (every sixth input as it is).  Layout:
    u8 kind (0: a bus message, 1: a control request), then the bytes."""
    rng = random.Random(seed)
    seeds = wire_seeds()
    requests = control_seeds()
    for k in range(count):
        if k % 5 == 4:
            name, req = requests[k % len(requests)]
            how, out = ("as-is", req) if k % 6 == 0 else mutate_request(req, rng)
            yield f"control-{name}:{how}", bytes([CONTROL]) + out
            continue
        name, msg = seeds[k % len(seeds)]
        how, out = ("as-is", msg) if k % 6 == 0 else mutate_message(msg, rng)
        if rng.random() < 0.15:  # a second mutation on top
            how2, out = mutate_message(out, rng)
            how += "+" + how2
        yield f"{name}:{how}", bytes([BUS]) + out


def _check_decoded(data: bytes, msg) -> None:
    """What a decoded message must satisfy."""
    from coach_live import wire
    from coach_live.model import Feedback, Frame

    if wire.peek(data) != (msg.topic, msg.kind, msg.seq, msg.flags):
        raise AssertionError(f"peek {wire.peek(data)} disagrees with decode")
    if wire.timestamps(data) != (msg.capture_ns, msg.send_ns):
        raise AssertionError("timestamps() disagrees with decode")
    body = msg.body
    if isinstance(body, Frame):
        n = len(body.joints)
        if body.positions.shape != (n, 3) or body.valid.shape != (n,) or (
                body.estimated is not None and body.estimated.shape != (n,)):
            raise AssertionError(f"frame of {n} joints has arrays {body.positions.shape}, {body.valid.shape}")
        again = wire.decode(wire.encode_frame(body, send_ns=msg.send_ns))
        if again.body.joints != body.joints or again.body.positions.tobytes() != body.positions.tobytes():
            raise AssertionError("a decoded frame does not survive encoding again")
    elif isinstance(body, Feedback):
        n = len(body.joints)
        for name in ("learner", "expert", "expert_velocity", "diff"):
            if getattr(body, name).shape != (n, 3):
                raise AssertionError(f"feedback {name} has shape {getattr(body, name).shape} for {n} joints")
        again = wire.decode(wire.encode_feedback(body, send_ns=msg.send_ns))
        if again.body.joints != body.joints or len(again.body.events) != len(body.events):
            raise AssertionError("a decoded feedback does not survive encoding again")
    elif msg.kind in ("status", "hello") and not isinstance(body, dict):
        raise AssertionError(f"{msg.kind} body is a {type(body).__name__}")


def wire_setup() -> None:
    """Import what decoding uses (the engine's control limit comes with the engine's imports)."""
    from coach_live.runtime import engine_proc  # noqa: F401


def _wire(data: bytes) -> tuple[str, str]:
    from coach_live import wire
    from coach_live.runtime.engine_proc import CONTROL_MAX_BYTES

    kind, body = data[0], data[1:]
    if kind == CONTROL:
        wire.load_json(body, "control request", max_bytes=CONTROL_MAX_BYTES)
        return "ok", ""
    _check_decoded(body, wire.decode(body))
    return "ok", ""


wire_run = guarded(_wire, (DecodeError,))


# =========================================================================== control requests

_PERFORMERS = ("p1", "p2", "p3", "p4", "p5", "p6", "ghost", "", "x" * 300, "p1\n", "ä")


@lru_cache(maxsize=1)
def control_seeds() -> tuple[tuple[str, bytes], ...]:
    """One valid request per command (the engine's documented ones)."""
    table = [[1.0, 0.5, 0.0, 0.0], [0.5, 1.0, 0.5, 0.0], [0.0, 0.5, 1.0, 0.5], [0.0, 0.0, 0.5, 1.0]]
    reqs = [{"cmd": "stats"}, {"cmd": "hello"},
            {"cmd": "set_sensitivity", "value": 0.05}, {"cmd": "set_sensitivity", "value": 0.02, "performer": "p1"},
            {"cmd": "set_level", "value": "segment"}, {"cmd": "set_level", "value": "limb", "performer": "p2"},
            {"cmd": "set_tolerance", "value": 0.2}, {"cmd": "set_event_weights", "value": table},
            {"cmd": "set_extremum_threshold", "value": 0.08, "performer": "p1"},
            {"cmd": "set_joint", "joint": "r_knee", "enabled": False},
            {"cmd": "set_joint", "joint": "l_wrist", "enabled": True, "performer": "p1"},
            {"cmd": "reset_repetition"}, {"cmd": "reset_repetition", "performer": "p1"},
            {"cmd": "load_expert", "expert": "cmu"}, {"cmd": "load_expert", "expert": "cmu", "performer": "p2"},
            {"cmd": "load_expert", "expert": "@ALLOWED@/other.npz", "performer": "p1"},
            {"cmd": "load_expert", "expert": "@ALLOWED@/corrupt.npz"},
            {"cmd": "load_expert", "expert": "/etc/passwd"}]
    return tuple((r["cmd"], json.dumps(r).encode()) for r in reqs)


_ODD_VALUES = (None, True, False, 0, -1, 1e308, -1e-300, "x", "", [], {}, [[1, 2], [3]], {"a": 1}, "NaN",
               2**63, -2**63, [[1.0] * 4] * 4, [[float("1e308")] * 4] * 4, [[-1.0] * 4] * 4, "joint", "segment")


def mutate_request(req: bytes, rng: random.Random) -> tuple[str, bytes]:
    """A control request with a key's value of the wrong type or range, a key dropped or
    added, another command or performer, or replaced by hostile JSON or mutated bytes."""
    op = rng.choice(("value", "value", "key", "cmd", "performer", "hostile", "bytes"))
    if op == "hostile":
        how, text = hostile_json(rng)
        return f"hostile[{how}]", text
    try:
        d = json.loads(req)
    except ValueError:  # mutated before: not JSON any more
        op = "bytes"
    if op == "bytes" or not isinstance(d, dict):
        return mutate_bytes(req, rng)
    if op == "value":
        key = rng.choice([k for k in d if k != "cmd"] or ["value"])
        d[key] = rng.choice(_ODD_VALUES)
        op = f"{key}={d[key]!r}"[:40]
    elif op == "key":
        if len(d) > 1 and rng.random() < 0.5:
            del d[rng.choice([k for k in d if k != "cmd"])]
        else:
            d[rng.choice(("value", "joint", "enabled", "performer", "expert", "extra"))] = rng.choice(_ODD_VALUES)
    elif op == "cmd":
        d["cmd"] = rng.choice(("STATS", "", None, 1, ["stats"], "load_expert", "set_joint", "shutdown", "stats\n"))
    else:
        d["performer"] = rng.choice(_PERFORMERS + (1, None, ["p1"]))
    text = json.dumps(d, allow_nan=True)
    return op, text.encode()


# =========================================================================== engine sessions

@lru_cache(maxsize=1)
def _motion():
    from coach_live.io import load_motion
    from coach_live.paths import bundled_data_dir

    return load_motion(bundled_data_dir() / "cmu_02_05.c3d").slice_time(None, 3.0)


def _frames(pid: str, first: int, n: int, *, source: str = "optical", t_offset: float = 0.0, seq0: int | None = None,
            estimated: bool = False) -> list[bytes]:
    from coach_live import wire
    from coach_live.model import Frame

    m = _motion()
    out = []
    for k in range(first, first + n):
        f = Frame(pid, (seq0 if seq0 is not None else first) + k - first, float(m.times[k]) + t_offset,
                  1_000_000_000 + k * 8_333_333, m.joints, m.positions[k], m.valid[k], source=source,
                  estimated=np.zeros(len(m.joints), bool) if estimated else None)
        out.append(bytes([BUS]) + wire.encode_frame(f, send_ns=0))
    return out


def _hello(pid: str, session: str, source: str = "optical") -> bytes:
    from coach_live import wire
    return bytes([BUS]) + wire.encode_hello(pid, _motion().joints, rate_hz=120.0, source=source,
                                            extra={"session": session}, send_ns=0)


def _end(pid: str) -> bytes:
    from coach_live import wire
    return bytes([BUS]) + wire.encode_end(pid, send_ns=0)


def _control(req: dict | bytes) -> bytes:
    return bytes([CONTROL]) + (req if isinstance(req, bytes) else json.dumps(req).encode())


@lru_cache(maxsize=1)
def engine_seeds() -> tuple[tuple[str, tuple[bytes, ...]], ...]:
    """Sessions as a driver and an operator produce them (each record: u8 kind, bytes)."""
    reqs = dict(control_seeds())
    reqs = list(reqs.values())
    two = [r for pair in zip(_frames("p1", 0, 7), _frames("p2", 40, 7)) for r in pair]
    seeds = [  # the calibration window is 6 frames: sessions of 8-14 frames reach the feedback
        ("optical", [_hello("p1", "s1"), *_frames("p1", 0, 12), _end("p1")]),
        ("inertial", [_hello("p1", "s1", "inertial"), *_frames("p1", 10, 12, source="inertial", estimated=True)]),
        ("two-performers", [_hello("p1", "a"), _hello("p2", "b"), *two]),
        ("control-a", [_hello("p1", "s1"), *_frames("p1", 0, 8), *(_control(r) for r in reqs[:9]),
                       *_frames("p1", 8, 3)]),
        ("control-b", [*_frames("p1", 0, 8), *(_control(r) for r in reqs[9:]), *_frames("p1", 8, 3)]),
        ("driver-restart", [_hello("p1", "s1"), *_frames("p1", 0, 8), _hello("p1", "s2"),
                            *_frames("p1", 30, 6, seq0=0)]),
        ("clock-reset", [*_frames("p1", 0, 8), *_frames("p1", 0, 4, seq0=8),
                         *_frames("p1", 12, 4, t_offset=600.0, seq0=12)]),
        ("flood", [r for k in range(1, 9) for r in _frames(f"p{k}", 5 * k, 2)]),
    ]
    return tuple((name, tuple(s)) for name, s in seeds)


def _mutate_frame_semantics(rec: bytes, rng: random.Random) -> tuple[str, bytes]:
    """A frame decoded, one of its values made odd, and encoded again."""
    from coach_live import wire

    try:
        msg = wire.decode(rec[1:])
    except DecodeError:
        return mutate_bytes(rec, rng)
    f = msg.body
    if msg.kind != "frame" or not f.joints:
        return "same", rec
    op = rng.choice(("seq", "time", "positions", "joints", "performer", "source", "valid"))
    if op == "seq":
        f.seq = rng.choice((0, -1, 2**31 - 1, 2**63 - 1, -2**63, f.seq + 10**6, f.seq - 1, f.seq))
    elif op == "time":
        f.time_s = rng.choice((math.nan, math.inf, -math.inf, -1e9, 1e12, f.time_s + 3600, f.time_s - 5, 0.0))
    elif op == "positions":
        pos = f.positions.copy()
        pos[rng.randrange(len(pos))] = rng.choice((math.nan, math.inf, 1e300, -1e300, 0.0))
        if rng.random() < 0.2:
            pos[:] = rng.choice((math.nan, 1e300))
        f.positions = pos
    elif op == "joints":
        js = list(f.joints)
        choice = rng.random()
        if choice < 0.3:
            keep = sorted(rng.sample(range(len(js)), rng.randint(0, len(js))))
            f.joints, f.positions, f.valid = tuple(js[i] for i in keep), f.positions[keep], f.valid[keep]
        elif choice < 0.6:
            js[rng.randrange(len(js))] = rng.choice(("nose", "", "r_knee", "x" * 40))
            f.joints = tuple(js)
        else:
            order = list(range(len(js)))
            rng.shuffle(order)
            f.joints, f.positions, f.valid = tuple(js[i] for i in order), f.positions[order], f.valid[order]
        f.estimated = None
    elif op == "performer":
        f.performer_id = rng.choice(_PERFORMERS[:7] + ("p%d" % rng.randrange(1000),))
    elif op == "source":
        f.source = rng.choice(("inertial", "optical", "unknown", "simulated"))
    else:
        f.valid = np.zeros_like(f.valid) if rng.random() < 0.5 else ~f.valid
    try:
        return f"frame-{op}", bytes([BUS]) + wire.encode_frame(f, send_ns=msg.send_ns)
    except (ValueError, TypeError):
        return f"frame-{op}-unencodable", rec


def _mutate_engine_record(rec: bytes, rng: random.Random) -> tuple[str, bytes]:
    if rec[:1] == bytes([CONTROL]):
        how, out = mutate_request(rec[1:], rng)
        return f"control[{how}]", bytes([CONTROL]) + out
    if rng.random() < 0.5:
        return _mutate_frame_semantics(rec, rng)
    how, out = mutate_message(rec[1:], rng)
    return f"wire[{how}]", bytes([BUS]) + out


def engine_inputs(count: int, seed: int) -> Iterator[tuple[str, bytes]]:
    """``count`` mutated sessions (every sixth one as it is).  Layout: u8 flags (bit 0: the
    engine has no default expert, only ``p1`` is mapped), then the records (:func:`_fuzz_util.pack`)."""
    rng = random.Random(seed)
    seeds = engine_seeds()
    others = [list(s) for _, s in seeds]
    for k in range(count):
        name, session = seeds[k % len(seeds)]
        if k % 6 == 0:
            how, out = "as-is", list(session)
        else:
            how, out = mutate_records(list(session), rng, _mutate_engine_record, others)
        flags = int(rng.random() < 0.2)
        yield f"{name}:{how}" + (":no-default" if flags & 1 else ""), bytes([flags]) + pack(out)


class _Engine:
    """The process's engine, its control client, and its state as it was after start-up."""

    engine = None
    req = None
    base: dict = {}
    contained: list[str] = []


def _control_sockets() -> None:
    import zmq

    from coach_live.runtime.bus import context, open_socket
    from coach_live.runtime.engine_proc import _SOCKET_MAX_BYTES

    e = _Engine.engine
    if _Engine.req is not None:
        _Engine.req.close(0)
        e.rep.close(0)
        e.rep = open_socket(zmq.REP, f"inproc://fuzz-control-{os.getpid()}", bind=True, keys=None,
                            options=[(zmq.LINGER, 0), (zmq.MAXMSGSIZE, _SOCKET_MAX_BYTES)])
    _Engine.req = context().socket(zmq.REQ)
    _Engine.req.setsockopt(zmq.LINGER, 0)
    _Engine.req.connect(f"inproc://fuzz-control-{os.getpid()}")


def engine_setup() -> None:
    """Build the expert (bundled C3D) and the engine; once per process."""
    from coach_live.engine import expert as expert_mod
    from coach_live.engine.config import EngineConfig
    from coach_live.engine.expert import Expert
    from coach_live.runtime import engine_proc
    from coach_live.runtime.limits import EngineLimits

    home = _Scratch.file("-home")
    home.mkdir(exist_ok=True)
    os.environ["COACH_LIVE_HOME"] = str(home)  # stored experts: ours, never the user's
    allowed = _Scratch.file("-allowed")
    allowed.mkdir(exist_ok=True)
    expert = Expert.build(_motion(), "cmu")
    expert_mod.store(expert, overwrite=True)
    Expert.build(_motion().slice_time(None, 2.0), "other").save(allowed / "other.npz")
    (allowed / "corrupt.npz").write_bytes(b"PK\x03\x04" + bytes(range(256)) * 4)
    global _ALLOWED
    _ALLOWED = str(allowed)
    pid = os.getpid()
    config = EngineConfig(calibration_s=0.05)
    engine = engine_proc.EngineProcess(
        "cmu", performers={"p1": "cmu"}, config=config, frames=f"inproc://fuzz-frames-{pid}",
        feedback=f"inproc://fuzz-feedback-{pid}", control=f"inproc://fuzz-control-{pid}",
        limits=EngineLimits(max_performers=4), expert_dirs=[allowed])
    _install_comparator_copies(engine_proc)
    record = engine._error

    def note(perf, exc):  # a comparator exception the engine caught: a bug behind its net
        if not isinstance(exc, CoachLiveError):
            from _fuzz_util import uncaught
            _Engine.contained.append(uncaught(exc))
        record(perf, exc)
    engine._error = note
    _Engine.engine = engine
    _Engine.base = {k: copy.copy(v) for k, v in vars(engine).items()
                    if k not in ("sub", "pub", "rep", "_commands", "_experts", "_error")}
    _control_sockets()


_ALLOWED = ""


def _install_comparator_copies(engine_proc) -> None:
    """Let the engine's ``Comparator(expert, config=...)`` return a copy of one made once per
    expert and configuration (module docstring): the template is pickled once (the expert and
    configuration by reference, so every copy shares them as a new comparator would) and each
    call unpickles it, about 1 ms against 25 ms for building one."""
    import io
    import pickle

    made: dict = {}
    real = engine_proc.Comparator

    def comparator(expert, config=None):
        shared = {"expert": expert, "config": config, "motion": expert.motion}
        key = (id(expert), repr(config))
        if key not in made:
            tags = {id(v): k for k, v in shared.items() if v is not None}
            buf = io.BytesIO()
            pickler = pickle.Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL)
            pickler.persistent_id = lambda obj: tags.get(id(obj))
            pickler.dump(real(expert, config=config))
            made[key] = buf.getvalue()
        unpickler = pickle.Unpickler(io.BytesIO(made[key]))
        unpickler.persistent_load = shared.__getitem__
        return unpickler.load()
    engine_proc.Comparator = comparator


#: Engine attributes that are settings (immutable), not state.
_SHARED_STATE = ("config", "limits")


def _reset(flags: int) -> None:
    """The engine as it was after start-up (its loaded experts kept: a cache)."""
    e = _Engine.engine
    for k, v in _Engine.base.items():
        if isinstance(v, (dict, list, set)):
            v = copy.copy(v)
        elif k not in _SHARED_STATE and not isinstance(v, (int, float, str, bytes, tuple, type(None), Path)):
            v = copy.deepcopy(v)  # counters, rate meters, latency windows
        setattr(e, k, v)
    if flags & 1:
        e.default_expert = None
    e.pub._seq.clear()
    _Engine.contained.clear()


def _counted(e) -> int:
    perfs = e.performers.values()
    return (e.malformed + e.unassigned + e.refused + e.control_errors + sum(p.errors for p in perfs)
            + sum(p.seq.late + p.seq.jumps for p in perfs))


def _engine(data: bytes) -> tuple[str, str]:
    from coach_live import wire

    if _Engine.engine is None:
        engine_setup()
    e = _Engine.engine
    _reset(data[0] if data else 0)
    answered_error = ""
    for rec in unpack(data[1:]):
        if not rec:
            continue
        if rec[0] == CONTROL:
            req = _Engine.req
            req.send(rec[1:].replace(b"@ALLOWED@", _ALLOWED.encode()))
            if not e.rep.poll(5000):
                raise AssertionError("a control request never reached the engine")
            try:
                e._serve_control()
            except BaseException:
                _control_sockets()  # the REQ/REP pair is mid-exchange: start it afresh
                raise
            reply = json.loads(req.recv())
            if not isinstance(reply, dict) or not isinstance(reply.get("ok"), bool):
                raise AssertionError(f"control reply {str(reply)[:80]} is not an object with a boolean 'ok'")
            if not reply["ok"]:
                if not isinstance(reply.get("error"), str):
                    raise AssertionError(f"control error reply without an error text: {str(reply)[:80]}")
                answered_error = answered_error or reply["error"]
        else:
            e.handle(rec[1:])
    status = e.stats()
    wire.decode(wire.encode_status("engine", status))  # a viewer must accept it (size, nesting)
    if _Engine.contained:
        return "refused", f"contained: {_Engine.contained[0]}"
    if _counted(e) or answered_error:
        return "refused", answered_error or e.last_error
    return "ok", ""


def _engine_guarded(data: bytes) -> tuple[str, str]:
    try:
        return _engine(data)
    except DecodeError as exc:  # only the final status check decodes: a refused status is a bug
        from _fuzz_util import uncaught
        return "uncaught", uncaught(exc)


engine_run = guarded(_engine_guarded, ())
