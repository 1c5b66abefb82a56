"""The message codec that joins coach_live processes (documented byte by byte in ``docs/protocol.md``).

One message is one ZeroMQ frame, so a viewer can subscribe with ``ZMQ_CONFLATE`` (which keeps only
one part of a multipart message).  Layout::

    topic (ASCII/UTF-8, e.g. b"frame/p1")  b"\\x00"  header (40 bytes, little-endian)  payload

The topic comes first so ZeroMQ's prefix subscriptions filter on it; the NUL ends it, so a
subscription to ``b"frame/p1\\x00"`` does not also match ``frame/p10``.  Arrays travel as raw
float64 (bit-exact: what the engine computed is what the viewer gets).  Joint sets are a 32-bit
mask over :data:`coach_live.model.JOINTS` (canonical order); names and units travel in a ``hello``
message.  Decoding is stateless: every message can be decoded alone.

Everything that can go wrong with received bytes raises :class:`~coach_live.errors.DecodeError`;
long-running processes count it and drop the message.
"""

from __future__ import annotations

import json
import math
import re
import struct
import time
from dataclasses import dataclass, fields
from types import ModuleType
from typing import Any, Sequence

import numpy as np

from .errors import DecodeError
from .model import (GROUP_LEVELS, JOINTS, SOURCE_KINDS, TIMING_NAMES, Arrow, ArrowSet, Feedback, Frame,
                    RepetitionEvent)

MAGIC = b"CLWM"
VERSION_MAJOR = 1
#: 1.1 appended the feedback ``cue`` after the events, 1.2 the whole-body tempo and timing after
#: it; older payloads still decode (empty cue, tempo 1.0 / ok)
VERSION_MINOR = 2

#: Message types (header byte 6).
MESSAGE_TYPES: dict[str, int] = {"frame": 1, "feedback": 2, "status": 3, "event": 4, "hello": 5, "end": 6,
                                  "command": 7}
_TYPE_NAMES = {v: k for k, v in MESSAGE_TYPES.items()}

#: Header flags.
FLAG_END_OF_STREAM = 0x0001  #: the stream named by the topic ends here (replay/file end)
FLAG_JOINT_NAMES = 0x0002    #: joints are spelled out as names, not a mask over JOINTS
FLAG_ESTIMATED = 0x0004      #: a frame carries a per-joint "estimated" mask

_HEADER = struct.Struct("<4sBBBBHHqqqI")
HEADER_SIZE = _HEADER.size
_CAPTURE_AT, _SEND_AT = 20, 28  # byte offsets of the timestamps inside the header
_TIMES = struct.Struct("<qq")
_SOURCE_NAMES = {v: k for k, v in SOURCE_KINDS.items()}
_JOINT_BIT = {name: 1 << i for i, name in enumerate(JOINTS)}
_FB_SCALARS = struct.Struct("<qdqqdddB")
_FB_BODY = struct.Struct("<db")          # body_tempo, body_timing (since 1.2)
_EVENT = struct.Struct("<qBddBddd")
_EVENT_KINDS = {"start": 0, "end": 1}
_EVENT_KIND_NAMES = {v: k for k, v in _EVENT_KINDS.items()}
_ARROW = struct.Struct("<6dB")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_F64 = struct.Struct("<d")
#: the wire's array types: little-endian float64, int8 and bytes (on a little-endian host "<f8" is
#: numpy's float64 itself, so native arrays pass :func:`_checked` without a copy)
_F8, _I1, _U1, _BOOL = np.dtype("<f8"), np.dtype(np.int8), np.dtype(np.uint8), np.dtype(np.bool_)
_LEVEL_CODES = {name: i for i, name in enumerate(GROUP_LEVELS)}
_ARROW_BYTES = np.arange(_ARROW.size)
_ARROW_LAYOUTS: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray]] = {}
_JOINT_BLOCKS: dict[tuple[str, ...], tuple[bytes, int]] = {}
_MASK_JOINTS: dict[int, tuple[str, ...]] = {}
_MAX_LAYOUTS = 64  #: bound of each codec cache (joint sets, joint masks, arrow name lists)
_ARROW_NAMES: dict[bytes, str] = {}  #: arrow group names as decoded, by their UTF-8 bytes
_MAX_ARROW_NAMES = 1024
_MAX_TOPIC = 128
_TOPICS: dict[tuple[str, str], bytes] = {}  #: encoded topics by (family, name)
_MAX_TOPICS = 4096  #: bound of that cache (a team's performers, their families, and process names)
#: Largest message :func:`decode` reads (1 MiB; a 21-joint frame is about 600 bytes, a feedback 3 kB).
MAX_MESSAGE_BYTES = 1 << 20
#: Largest JSON text (status, hello, control requests) and deepest nesting of arrays/objects a
#: receiver parses: JSON nested thousands deep would otherwise overflow the parser's recursion.
MAX_JSON_BYTES = 256 * 1024
MAX_JSON_DEPTH = 32
_JSON_STRINGS = re.compile(rb'"(?:[^"\\]|\\.)*"')
_JSON_BRACKETS = re.compile(rb"[\[\]{}]")
#: Appended to decode errors of messages that have the right header but a body we cannot read.
_FORMAT_HINT = "; the sender and receiver disagree on the format: run the same coach_live version everywhere"
#: Operations a ``command/<performer_id>`` message may ask of that performer's driver, with the
#: arguments each takes (all optional): ``reset_heading`` re-zeroes the heading (of the whole
#: body, or of the named sensor segments), ``recalibrate`` restarts the calibration pose.
COMMAND_OPS: dict[str, tuple[str, ...]] = {"reset_heading": ("segments",), "recalibrate": ()}
#: Most segments one ``reset_heading`` may name (a full suit has 17).
MAX_COMMAND_SEGMENTS = 32
_SEGMENT_NAME = re.compile(r"[a-z][a-z0-9_]{0,31}")


@dataclass
class Message:
    """A decoded message: what it is (``kind``), where it travelled (``topic``) and its ``body``.

    ``body`` is a :class:`Frame` (``frame``), :class:`Feedback` (``feedback``), ``dict``
    (``status``, ``hello``, ``command``), :class:`RepetitionEvent` (``event``) or ``None`` (``end``).
    """

    kind: str
    topic: str
    body: Any
    seq: int
    capture_ns: int
    send_ns: int
    source: str
    flags: int
    version: tuple[int, int]
    size: int

    @property
    def name(self) -> str:
        """The part of the topic after the family: performer id, or process name for status."""
        return self.topic.partition("/")[2]

    @property
    def end_of_stream(self) -> bool:
        return bool(self.flags & FLAG_END_OF_STREAM)


# --------------------------------------------------------------------------- encoding

def _topic(family: str, name: str) -> bytes:
    """``family/name`` and its NUL, as the message starts (remembered: a stream keeps its name)."""
    cacheable = type(name) is str
    topic = _TOPICS.get((family, name)) if cacheable else None
    if topic is None:
        raw = f"{family}/{name}".encode()
        if not name or b"\x00" in raw or len(raw) > _MAX_TOPIC:
            raise ValueError(f"bad topic name {name!r}: use 1–{_MAX_TOPIC - len(family) - 1} "
                             "characters without NUL, e.g. 'p1'")
        topic = raw + b"\x00"
        if cacheable and len(_TOPICS) < _MAX_TOPICS:
            _TOPICS[(family, name)] = topic
    return topic


def _joints_block(joints: Sequence[str]) -> tuple[bytes, int]:
    """Mask over JOINTS when ``joints`` is a canonical-order subset, else the names spelled out.

    A stream keeps its joint set, so blocks are remembered per joint tuple (a bounded cache).
    """
    key = joints if isinstance(joints, tuple) else tuple(joints)
    block = _JOINT_BLOCKS.get(key)
    if block is None:
        block = _joints_block_uncached(key)
        if len(_JOINT_BLOCKS) < _MAX_LAYOUTS:
            _JOINT_BLOCKS[key] = block
    return block


def _joints_block_uncached(joints: tuple[str, ...]) -> tuple[bytes, int]:
    mask, last = 0, -1
    for j in joints:
        bit = _JOINT_BIT.get(j)
        if bit is None or bit.bit_length() - 1 <= last:
            names = ",".join(joints).encode()
            return struct.pack("<H", len(names)) + names, FLAG_JOINT_NAMES
        last = bit.bit_length() - 1
        mask |= bit
    return _U32.pack(mask), 0


def _arrow_layout(names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Byte template of the arrows block for one tuple of arrow names, and where its numbers go.

    Returns (template bytes as u1 with count, name lengths and names filled in; the byte offset
    of each arrow's 6 float64, its visible byte right after them).  An aggregation level has a
    fixed list of arrow names, so the engine builds a handful of these per session and each
    message then costs one array copy and one compiled fill instead of a struct call per arrow.
    """
    layout = _ARROW_LAYOUTS.get(names)
    if layout is not None:
        return layout
    parts, starts, pos = [_U16.pack(len(names))], [], _U16.size
    for name in names:
        raw = name.encode()
        if len(raw) > 255:
            raise ValueError(f"arrow name {name!r} is longer than 255 bytes; use a shorter group name")
        parts.append(bytes((len(raw),)) + raw + bytes(_ARROW.size))
        pos += 1 + len(raw)
        starts.append(pos)
        pos += _ARROW.size
    layout = (np.frombuffer(b"".join(parts), dtype=np.uint8), np.array(starts, np.intp))
    if len(_ARROW_LAYOUTS) < _MAX_LAYOUTS:  # bounded: arbitrary names from a caller cannot grow it
        _ARROW_LAYOUTS[names] = layout
    return layout


def _arrows_block(arrows: Sequence[Arrow]) -> bytes:
    """u16 count, then per arrow: u8 name length, name, origin and vector (6 × f64), u8 visible."""
    if not arrows:
        return _U16.pack(0)
    if isinstance(arrows, ArrowSet):                 # the engine's arrays, no Arrow objects
        names, shown = tuple(arrows.names), arrows.visible
        origins, vectors = _rows3(arrows.origins), _rows3(arrows.vectors)
        size = origins.size + vectors.size
    else:
        names, shown = tuple([a.name for a in arrows]), np.array([bool(a.visible) for a in arrows])
        values = np.concatenate([x for a in arrows for x in (a.origin, a.vector)], dtype=_F8)
        size = values.size
        origins = vectors = values                   # reshaped below once the size is right
        if size == 6 * len(names):
            origins, vectors = values.reshape(-1, 2, 3).transpose(1, 0, 2)
    if size != 6 * len(names) or origins.shape != (len(names), 3) or vectors.shape != (len(names), 3):
        raise ValueError(f"{len(names)} arrows carry {size} coordinates, expected 3 for each origin and 3 "
                         "for each vector")
    shown = _flags(shown, len(names), "arrow")
    template, starts = _arrow_layout(names)
    return _kernels().arrow_rows(template, starts, origins, vectors, shown).tobytes()


def _rows3(a: Any) -> np.ndarray:
    """``a`` as float64 rows of three (a flat array of 3k numbers is k rows)."""
    if type(a) is not np.ndarray or (a.dtype is not _F8 and a.dtype != _F8) or a.ndim != 2:
        a = np.asarray(a, dtype=_F8).reshape(-1, 3)
    return a


def _checked(a: Any, shape: tuple[int, ...], dtype: np.dtype, per: str = "joint") -> np.ndarray:
    """``a`` as an array of ``dtype`` (as it is when it already is one: the compiled writers read
    any strides; otherwise converted as numpy casts, a scalar becoming one value), ValueError
    unless of ``shape`` (one row or value ``per`` joint or arrow)."""
    if type(a) is not np.ndarray or (a.dtype is not dtype and a.dtype != dtype) or not a.ndim:
        a = np.ascontiguousarray(a, dtype=dtype)
    if a.shape != shape:
        raise ValueError(f"array has shape {a.shape}, expected {shape}; give one "
                         f"{'row' if len(shape) > 1 else 'value'} per {per} of the message")
    return a


def _flags(a: Any, n: int, per: str = "joint") -> np.ndarray:
    """Flag bytes (enabled, visible): a bool array as it is (0 or 1 on the wire), anything else
    cast to u8 as numpy casts it."""
    if type(a) is np.ndarray and a.dtype is _BOOL and a.shape == (n,):
        return a
    return _checked(a, (n,), _U1, per)


_WIRE_KERNELS: ModuleType | None = None


def _kernels() -> ModuleType:
    """:mod:`coach_live.wire_kernels`, imported on first use (only encoders of feedback need numba)."""
    global _WIRE_KERNELS
    if _WIRE_KERNELS is None:
        from . import wire_kernels

        _WIRE_KERNELS = wire_kernels
    return _WIRE_KERNELS


def _pack(kind: str, topic: bytes, payload: bytes, *, seq: int, capture_ns: int, send_ns: int | None,
          source: str, flags: int, joints: int) -> bytes:
    header = _HEADER.pack(MAGIC, VERSION_MAJOR, VERSION_MINOR, MESSAGE_TYPES[kind],
                          SOURCE_KINDS.get(source, 0), flags, joints, seq, capture_ns,
                          time.monotonic_ns() if send_ns is None else send_ns, len(payload))
    return b"".join((topic, header, payload))


def _text(s: str) -> bytes:
    raw = s.encode()
    return struct.pack("<H", len(raw)) + raw


def _opt(x: float | None) -> float:
    return float("nan") if x is None else float(x)


def _event_record(ev: RepetitionEvent) -> bytes:
    if ev.kind not in _EVENT_KINDS:
        raise ValueError(f"event kind {ev.kind!r}: use 'start' or 'end'")
    present = (ev.end_s is not None) | (ev.distance is not None) << 1 | (ev.score is not None) << 2
    return _EVENT.pack(ev.rep_id, _EVENT_KINDS[ev.kind], ev.time_s, ev.start_s, present,
                       _opt(ev.end_s), _opt(ev.distance), _opt(ev.score))


def encode_frame(frame: Frame, *, send_ns: int | None = None) -> bytes:
    """``frame/<performer_id>``: one sample of joint centres."""
    n = len(frame.joints)
    block, flags = _joints_block(frame.joints)
    parts = [block, _F64.pack(frame.time_s), _checked(frame.positions, (n, 3), _F8).tobytes(),
             _flags(frame.valid, n).tobytes()]
    if frame.estimated is not None:
        flags |= FLAG_ESTIMATED
        parts.append(_flags(frame.estimated, n).tobytes())
    return _pack("frame", _topic("frame", frame.performer_id), b"".join(parts), seq=frame.seq,
                 capture_ns=frame.capture_ns, send_ns=send_ns, source=frame.source, flags=flags,
                 joints=n)


def encode_feedback(fb: Feedback, *, send_ns: int | None = None, source: str = "unknown") -> bytes:
    """``feedback/<performer_id>``: the engine's verdict for one output frame."""
    n = len(fb.joints)
    block, flags = _joints_block(fb.joints)
    level = _LEVEL_CODES.get(fb.level) if isinstance(fb.level, str) else None
    if level is None:
        raise ValueError(f"feedback level {fb.level!r}: use one of {', '.join(GROUP_LEVELS)}")
    arrays = (_checked(fb.learner, (n, 3), _F8), _checked(fb.expert, (n, 3), _F8),
              _checked(fb.expert_velocity, (n, 3), _F8), _checked(fb.diff, (n, 3), _F8),
              _checked(fb.distance, (n,), _F8), _checked(fb.tempo, (n,), _F8), _checked(fb.timing, (n,), _I1),
              _flags(fb.enabled, n))
    rows = _kernels().joint_rows(*arrays)
    parts = [block,
             _FB_SCALARS.pack(fb.frame, fb.time_s, fb.expert_frame, fb.rep_id, fb.progress, fb.score,
                              fb.sensitivity, level),
             rows.tobytes(), _text(fb.directive), _arrows_block(fb.arrows), _U16.pack(len(fb.events))]
    parts += [_event_record(ev) for ev in fb.events]
    parts.append(_text(fb.cue))  # since 1.1
    parts.append(_FB_BODY.pack(float(fb.body_tempo), int(fb.body_timing)))  # since 1.2
    return _pack("feedback", _topic("feedback", fb.performer_id), b"".join(parts), seq=fb.seq,
                 capture_ns=fb.capture_ns, send_ns=send_ns, source=source, flags=flags, joints=n)


def encode_event(ev: RepetitionEvent, *, seq: int = 0, send_ns: int | None = None) -> bytes:
    """``event/<performer_id>``: a repetition started or ended."""
    return _pack("event", _topic("event", ev.performer_id), _event_record(ev), seq=seq, capture_ns=0,
                 send_ns=send_ns, source="unknown", flags=0, joints=0)


def _json(d: dict) -> bytes:
    def default(x: Any) -> Any:
        if isinstance(x, np.generic):
            return x.item()
        if isinstance(x, np.ndarray):
            return x.tolist()
        return str(x)
    return json.dumps(d, default=default, separators=(",", ":")).encode()


#: The process name of a session's one engine (``status/engine``); each of several engines (the
#: session config's ``[[engines]]``) is ``engine-<name>`` (``status/engine-a``).
ENGINE_PROCESS = "engine"


def engine_process(name: str = ENGINE_PROCESS) -> str:
    """The process name (``status/<process>``) of the engine called ``name``."""
    return ENGINE_PROCESS if name == ENGINE_PROCESS else f"{ENGINE_PROCESS}-{name}"


def is_engine_process(process: str) -> bool:
    """Whether ``status/<process>`` is an engine's status (the only one, or one of several)."""
    return process == ENGINE_PROCESS or process.startswith(ENGINE_PROCESS + "-")


def encode_status(process: str, status: dict, *, seq: int = 0, send_ns: int | None = None) -> bytes:
    """``status/<process>``: a health summary (JSON object), sent once a second."""
    return _pack("status", _topic("status", process), _json(status), seq=seq, capture_ns=0,
                 send_ns=send_ns, source="unknown", flags=0, joints=0)


def encode_hello(performer_id: str, joints: Sequence[str], *, units: str = "m",
                 rate_hz: float | None = None, source: str = "unknown", seq: int = 0,
                 extra: dict | None = None, send_ns: int | None = None) -> bytes:
    """``hello/<performer_id>``: joint names and units of a stream (sent at start and on request)."""
    body = {"performer_id": performer_id, "joints": list(joints), "units": units,
            "rate_hz": rate_hz, "source": source, **(extra or {})}
    return _pack("hello", _topic("hello", performer_id), _json(body), seq=seq, capture_ns=0,
                 send_ns=send_ns, source=source, flags=0, joints=len(joints))


def encode_end(performer_id: str, stream: str = "frame", *, seq: int = 0,
               send_ns: int | None = None) -> bytes:
    """End of a performer's stream, on ``<stream>/<performer_id>`` with :data:`FLAG_END_OF_STREAM`.

    A replay sends it after the last frame so the engine flushes (``Comparator.finish``) and live
    output equals offline output row for row; the engine forwards one on ``feedback/<id>``.
    """
    if stream not in ("frame", "feedback"):
        raise ValueError(f"end-of-stream on {stream!r}: use 'frame' or 'feedback'")
    return _pack("end", _topic(stream, performer_id), b"", seq=seq, capture_ns=0, send_ns=send_ns,
                 source="unknown", flags=FLAG_END_OF_STREAM, joints=0)


def check_command(request: Any) -> dict:
    """A driver command (``{"op": ..., ...}``, :data:`COMMAND_OPS`) checked strictly: a JSON
    object with a known ``op`` and only that op's arguments; ``segments`` (optional) a non-empty
    list of distinct lower-case segment names.  Returns a copy; ValueError (one line) otherwise.
    The engine checks before it forwards and the driver before it acts, so neither trusts the other."""
    if not isinstance(request, dict):
        raise ValueError(f"a driver command must be a JSON object like {{\"op\": \"reset_heading\"}}, "
                         f"not {type(request).__name__}")
    op = request.get("op")
    if not isinstance(op, str) or op not in COMMAND_OPS:
        raise ValueError(f"unknown driver command op {op!r:.40}; use one of {', '.join(COMMAND_OPS)}")
    extra = sorted(map(str, set(request) - {"op", *COMMAND_OPS[op]}))
    if extra:
        allowed = f"only {', '.join(COMMAND_OPS[op])}" if COMMAND_OPS[op] else "no arguments"
        raise ValueError(f"{op} takes {allowed}, not {', '.join(map(repr, extra)):.80}")
    out = {"op": op}
    if request.get("segments") is not None:
        out["segments"] = _check_segments(request["segments"])
    return out


def _check_segments(segments: Any) -> list[str]:
    """``segments`` of a heading reset: 1 to :data:`MAX_COMMAND_SEGMENTS` distinct names."""
    if not isinstance(segments, list) or not segments or len(segments) > MAX_COMMAND_SEGMENTS:
        raise ValueError(f"segments must be a list of 1 to {MAX_COMMAND_SEGMENTS} segment names "
                         f"(e.g. [\"r_thigh\", \"l_thigh\"]), or left out for the whole body; got {segments!r:.80}")
    for name in segments:
        if not isinstance(name, str) or not _SEGMENT_NAME.fullmatch(name):
            raise ValueError(f"segment {name!r:.40} is not a segment name (lower case, e.g. 'r_thigh')")
    if len(set(segments)) != len(segments):
        raise ValueError(f"segments {segments!r:.80} name a segment twice; name each once")
    return list(segments)


def command_topic(performer_id: str) -> bytes:
    """The exact subscription of one performer's commands: ``command/<id>`` and its NUL, so a
    driver of ``p1`` does not also get ``p10``'s."""
    return _topic("command", performer_id)


def encode_command(performer_id: str, request: dict, *, seq: int = 0, send_ns: int | None = None) -> bytes:
    """``command/<performer_id>``: a driver command (:func:`check_command`), as a JSON object,
    from the engine to that performer's driver."""
    return _pack("command", command_topic(performer_id), _json(check_command(request)), seq=seq,
                 capture_ns=0, send_ns=send_ns, source="unknown", flags=0, joints=0)


# --------------------------------------------------------------------------- decoding

class _Reader:
    """Bounds-checked cursor over a payload: a short payload is a DecodeError, never an IndexError."""

    def __init__(self, buf: memoryview, what: str) -> None:
        self.buf, self.pos, self.what = buf, 0, what

    def take(self, n: int) -> memoryview:
        if n < 0 or self.pos + n > len(self.buf):
            raise DecodeError(f"{self.what} payload is truncated (needs {self.pos + n} bytes, has "
                              f"{len(self.buf)}); the sender and receiver disagree on the format")
        out = self.buf[self.pos:self.pos + n]
        self.pos += n
        return out

    def unpack(self, st: struct.Struct) -> tuple:
        return st.unpack(self.take(st.size))

    def f64(self, *shape: int) -> np.ndarray:
        return np.frombuffer(self.take(8 * math.prod(shape)), dtype="<f8").reshape(shape).astype(np.float64)

    def array(self, n: int, dtype: str) -> np.ndarray:
        return np.frombuffer(self.take(n), dtype=dtype).copy()

    def text(self, width: str = "<H") -> str:
        (length,) = struct.unpack(width, self.take(struct.calcsize(width)))
        try:
            return str(self.take(length), "utf-8")
        except UnicodeDecodeError:
            raise DecodeError(f"{self.what} holds text that is not UTF-8{_FORMAT_HINT}") from None

    def done(self) -> None:
        if self.pos != len(self.buf):
            raise DecodeError(f"{self.what} payload has {len(self.buf) - self.pos} unexpected trailing "
                              f"bytes{_FORMAT_HINT}")


def _read_joints(r: _Reader, flags: int, count: int) -> tuple[str, ...]:
    if flags & FLAG_JOINT_NAMES:
        text = r.text()
        joints = tuple(text.split(",")) if text else ()
    else:
        (mask,) = _U32.unpack(r.take(4))
        if mask >> len(JOINTS):
            raise DecodeError(f"{r.what} joint mask {mask:#x} names joints beyond the {len(JOINTS)} "
                              f"known{_FORMAT_HINT}")
        joints = _MASK_JOINTS.get(mask)
        if joints is None:
            joints = tuple(j for j in JOINTS if mask & _JOINT_BIT[j])
            if len(_MASK_JOINTS) < _MAX_LAYOUTS:
                _MASK_JOINTS[mask] = joints
    if len(joints) != count:
        raise DecodeError(f"{r.what} lists {len(joints)} joints but its header says {count}{_FORMAT_HINT}")
    return joints


def _frame_body(buf: bytes | memoryview, at: int, name: str, seq: int, capture_ns: int,
                joints: tuple[str, ...], source: str, estimated: int) -> Frame:
    """The Frame whose time, positions, valid (and, when ``estimated``, estimated) flags start at
    byte ``at`` of ``buf`` (the caller has checked that they are all there)."""
    n = len(joints)
    # positional, in _FRAME_FIELDS order (every frame: keywords cost 0.4 µs more)
    return Frame(name, seq, _F64.unpack_from(buf, at)[0], capture_ns, joints,
                 np.frombuffer(buf, _F8, 3 * n, at + 8).reshape(n, 3).astype(np.float64),
                 np.frombuffer(buf, _U1, n, at + 8 + 24 * n).astype(bool), source,
                 np.frombuffer(buf, _U1, n, at + 8 + 25 * n).astype(bool) if estimated else None)


#: The first fields of :class:`Frame` and those of :class:`Message`, in the order the decoder
#: passes them positionally: a change of either's field order must not go unnoticed.
_FRAME_FIELDS = ("performer_id", "seq", "time_s", "capture_ns", "joints", "positions", "valid", "source", "estimated")
_MESSAGE_FIELDS = ("kind", "topic", "body", "seq", "capture_ns", "send_ns", "source", "flags", "version", "size")
assert tuple(f.name for f in fields(Frame))[:len(_FRAME_FIELDS)] == _FRAME_FIELDS, "_frame_body relies on this order"
assert tuple(f.name for f in fields(Message)) == _MESSAGE_FIELDS, "decode's frame path relies on this order"


def _read_event(r: _Reader, performer_id: str) -> RepetitionEvent:
    rep_id, kind, time_s, start_s, present, end_s, distance, score = r.unpack(_EVENT)
    if kind not in _EVENT_KIND_NAMES:
        raise DecodeError(f"{r.what} has unknown repetition event kind {kind}{_FORMAT_HINT}")
    return RepetitionEvent(performer_id=performer_id, rep_id=rep_id, kind=_EVENT_KIND_NAMES[kind],
                           time_s=time_s, start_s=start_s, end_s=end_s if present & 1 else None,
                           distance=distance if present & 2 else None,
                           score=score if present & 4 else None)


def _read_arrows(r: _Reader) -> ArrowSet | list[Arrow]:
    """The arrows block: names one by one (they set the offsets), then all numbers in one gather.

    The names are read off the payload's bytes directly, each looked up in a bounded cache (a
    stream repeats its group names every message: one reader call per name cost most of a
    feedback's decode); a block that is cut short or holds a name that is not UTF-8 is read
    again by the bounds-checked reader, whose error names the problem."""
    (count,) = _U16.unpack(r.take(2))
    if not count:
        return []
    raw = r.buf[r.pos:].tobytes()
    size, end, p = _ARROW.size, len(raw), 0
    names, starts = [], []
    for _ in range(count):
        if p >= end:
            break
        q = p + 1 + raw[p]
        if q + size > end:
            break
        key = raw[p + 1:q]
        name = _ARROW_NAMES.get(key)
        if name is None:
            try:
                name = str(key, "utf-8")
            except UnicodeDecodeError:
                break
            if len(_ARROW_NAMES) < _MAX_ARROW_NAMES:
                _ARROW_NAMES[key] = name
        names.append(name)
        starts.append(q)
        p = q + size
    else:
        r.pos += p
        block = np.frombuffer(raw, dtype=np.uint8)[np.add.outer(np.array(starts), _ARROW_BYTES)]  # (count, 49)
        values = block[:, :-1].copy().view("<f8").reshape(count, 2, 3)  # origin, vector per arrow
        return ArrowSet(names, values[:, 0], values[:, 1], block[:, -1].astype(bool))
    for _ in range(count):  # not a whole block: the reader raises, naming what is wrong
        r.text("<B")
        r.take(size)
    raise DecodeError(f"{r.what} has an arrows block that cannot be read{_FORMAT_HINT}")  # not reached


def load_json(raw: bytes, what: str, *, max_bytes: int = MAX_JSON_BYTES,
              max_depth: int = MAX_JSON_DEPTH) -> Any:
    """Parse UTF-8 JSON text received from a peer; DecodeError (one line) when it is not JSON,
    longer than ``max_bytes`` or nested deeper than ``max_depth`` (checked before parsing, so a
    ``[[[[...]]]]`` thousands deep never reaches the recursive parser).  A number Python will
    not convert (an integer of more than ``sys.get_int_max_str_digits()`` digits raises a
    plain ValueError inside the parser) is refused the same way."""
    if len(raw) > max_bytes:
        raise DecodeError(f"{what} is {len(raw)} bytes of JSON, more than the {max_bytes} accepted")
    depth = deepest = 0
    for bracket in _JSON_BRACKETS.findall(_JSON_STRINGS.sub(b"", raw)):
        depth += 1 if bracket in b"[{" else -1
        deepest = max(deepest, depth)
    if deepest > max_depth:
        raise DecodeError(f"{what} nests JSON {deepest} levels deep, more than the {max_depth} accepted")
    try:
        return json.loads(str(raw, "utf-8"))
    except ValueError as exc:  # not UTF-8, not JSON, or an integer of more than 4300 digits
        raise DecodeError(f"{what} is not JSON ({(str(exc).splitlines() or [''])[0][:200]})") from None


def _read_json(r: _Reader) -> dict:
    body = load_json(bytes(r.take(len(r.buf))), f"{r.what} payload")
    if not isinstance(body, dict):
        raise DecodeError(f"{r.what} payload is JSON but not an object")
    return body


def split(data: bytes) -> tuple[str, int]:
    """(topic, offset of the header) of a message, without decoding the rest."""
    end = data.find(b"\x00", 0, _MAX_TOPIC + 1)
    if end <= 0:
        raise DecodeError("message has no topic (expected e.g. b'frame/p1\\x00' before the header); "
                          "is the sender a coach_live process?")
    try:
        return data[:end].decode(), end + 1
    except UnicodeDecodeError:
        raise DecodeError("message topic is not UTF-8; is the sender a coach_live process?") from None


def _header_at(data: bytes) -> tuple[str, int]:
    """Like :func:`split`, and a DecodeError when the message is too short to hold its header."""
    topic, off = split(data)
    if len(data) < off + HEADER_SIZE:
        raise DecodeError(f"message on '{topic}' is {len(data)} bytes, shorter than its "
                          f"{HEADER_SIZE}-byte header; is the sender a coach_live process?")
    return topic, off


def peek(data: bytes) -> tuple[str, str, int, int]:
    """(topic, kind, seq, flags) from the header alone: cheap routing without decoding the payload."""
    topic, off = _header_at(data)
    magic, major, _minor, mtype, _source, flags, _count, seq = struct.unpack_from("<4sBBBBHHq", data, off)
    if magic != MAGIC or major != VERSION_MAJOR or mtype not in _TYPE_NAMES:
        raise DecodeError(f"message on '{topic}' is not a coach_live {VERSION_MAJOR}.x message; is the "
                          "sender a coach_live process of the same version?")
    return topic, _TYPE_NAMES[mtype], seq, flags


def timestamps(data: bytes) -> tuple[int, int]:
    """(capture_ns, send_ns) from the header alone: latency without decoding the payload."""
    _, off = _header_at(data)
    return _TIMES.unpack_from(data, off + _CAPTURE_AT)


def restamp(data: bytes, *, capture_ns: int | None = None, send_ns: int | None = None) -> bytes:
    """The same message with new capture/send timestamps (a replay stamps with this host's clock)."""
    _, off = _header_at(data)
    buf = bytearray(data)
    if capture_ns is not None:
        struct.pack_into("<q", buf, off + _CAPTURE_AT, capture_ns)
    if send_ns is not None:
        struct.pack_into("<q", buf, off + _SEND_AT, send_ns)
    return bytes(buf)


def decode(data: bytes) -> Message:
    """Decode one message; any problem raises DecodeError naming it."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise DecodeError(f"cannot decode a {type(data).__name__}; expected bytes")
    data = bytes(data)
    topic, off = _header_at(data)
    if len(data) > MAX_MESSAGE_BYTES:
        raise DecodeError(f"message on '{topic}' is {len(data)} bytes, more than the {MAX_MESSAGE_BYTES} "
                          "a coach_live receiver accepts")
    magic, major, minor, mtype, source, flags, count, seq, capture_ns, send_ns, length = \
        _HEADER.unpack_from(data, off)
    if magic != MAGIC:
        raise DecodeError(f"message on '{topic}' has magic {magic!r}, not {MAGIC!r}; "
                          "is the sender a coach_live process?")
    if major != VERSION_MAJOR:
        raise DecodeError(f"message on '{topic}' uses protocol version {major}.{minor}, but this "
                          f"coach_live speaks {VERSION_MAJOR}.x; run the same coach_live version "
                          "on every machine")
    kind = _TYPE_NAMES.get(mtype)
    if kind is None:
        raise DecodeError(f"message on '{topic}' has unknown type {mtype}{_FORMAT_HINT}")
    family, _, name = topic.partition("/")
    # a message travels under the family of its own kind; an end closes a frame or feedback stream
    expected = ("frame", "feedback") if kind == "end" else (kind,)
    if family not in expected or not name:
        raise DecodeError(f"{kind} message on topic '{topic}'; expected '{expected[0]}/<name>'")
    source_name = _SOURCE_NAMES.get(source, "unknown")
    start, estimated = off + HEADER_SIZE, flags & FLAG_ESTIMATED
    if (kind == "frame" and not flags & FLAG_JOINT_NAMES and len(data) - start == length
            and length == 12 + (26 if estimated else 25) * count):
        # a stream's usual frame: joints as a mask seen before, every size as the header says; read
        # in place (5.2 against 8.2 µs through the reader, 21 joints, 2-core VM); anything else
        # takes the reader, which names what is wrong
        joints = _MASK_JOINTS.get(_U32.unpack_from(data, start)[0])
        if joints is not None and len(joints) == count:
            body = _frame_body(data, start + 4, name, seq, capture_ns, joints, source_name, estimated)
            # positional, in _MESSAGE_FIELDS order
            return Message(kind, topic, body, seq, capture_ns, send_ns, source_name, flags, (major, minor), len(data))
    payload = memoryview(data)[start:]
    if len(payload) != length:
        raise DecodeError(f"message on '{topic}' has {len(payload)} payload bytes, header says {length}")
    r = _Reader(payload, f"{kind} message on '{topic}'")
    body: Any
    if kind == "frame":
        joints = _read_joints(r, flags, count)
        n = len(joints)
        rest = r.take(8 + 25 * n + (n if estimated else 0))  # time, positions, valid (, estimated): one check
        body = _frame_body(rest, 0, name, seq, capture_ns, joints, source_name, estimated)
    elif kind == "feedback":
        joints = _read_joints(r, flags, count)
        n = len(joints)
        frame, time_s, expert_frame, rep_id, progress, score, sensitivity, level = r.unpack(_FB_SCALARS)
        if level >= len(GROUP_LEVELS):
            raise DecodeError(f"{r.what} has unknown aggregation level code {level}")
        if r.pos + 112 * n <= len(r.buf):  # learner, expert, velocity, diff (J, 3), distance, tempo (J,): one copy
            a = np.frombuffer(r.take(112 * n), _F8).astype(np.float64)
            learner, expert, velocity, diff = (a[3 * n * i:3 * n * (i + 1)].reshape(n, 3) for i in range(4))
            distance, tempo = a[12 * n:13 * n], a[13 * n:]
        else:  # cut short: read array by array, so the error says which
            learner, expert, velocity, diff = (r.f64(n, 3) for _ in range(4))
            distance, tempo = r.f64(n), r.f64(n)
        timing, enabled = r.array(n, "i1"), r.array(n, "u1").astype(bool)
        directive = r.text()
        arrows = _read_arrows(r)
        events = [_read_event(r, name) for _ in range(struct.unpack("<H", r.take(2))[0])]
        cue = r.text() if minor >= 1 else ""  # a 1.0 sender has no cue
        body_tempo, body_timing = r.unpack(_FB_BODY) if minor >= 2 else (1.0, 0)   # nor a 1.1 one these
        if body_timing not in TIMING_NAMES:
            raise DecodeError(f"{r.what} has unknown whole-body timing code {body_timing}")
        body = Feedback(performer_id=name, seq=seq, frame=frame, time_s=time_s, capture_ns=capture_ns,
                        expert_frame=expert_frame, joints=joints, learner=learner, expert=expert,
                        expert_velocity=velocity, diff=diff, distance=distance, tempo=tempo,
                        timing=timing, enabled=enabled, rep_id=rep_id, progress=progress, score=score,
                        level=GROUP_LEVELS[level], sensitivity=sensitivity, arrows=arrows,
                        directive=directive, events=events, cue=cue, body_tempo=body_tempo,
                        body_timing=body_timing)
    elif kind == "event":
        body = _read_event(r, name)
    elif kind in ("status", "hello", "command"):
        body = _read_json(r)
    else:
        body = None
    r.done()
    return Message(kind=kind, topic=topic, body=body, seq=seq, capture_ns=capture_ns, send_ns=send_ns,
                   source=source_name, flags=flags, version=(major, minor), size=len(data))
