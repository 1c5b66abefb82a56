"""The session file: an append-only log of every live message, as the recorder received it.

Layout (little-endian; byte tables in ``docs/protocol.md``)::

    file header   magic b"CLSESS\\r\\n" | u16 major | u16 minor | u32 n | n bytes of JSON metadata
    chunk         magic b"CHNK" | u32 payload bytes | u32 records | u32 CRC-32 of payload | payload
    record        i64 receive time (monotonic ns) | u32 n | n bytes: one wire message, unchanged

Chunks are only ever appended; the recorder writes one at least every 100 ms, so a crash of any
process loses at most the chunk being filled.  A reader stops at the first incomplete or
corrupt chunk and reports the tail as truncated: everything before it stays readable.
Messages are stored exactly as they travelled (see :mod:`coach_live.wire`), so a replay
republishes the very bytes that were recorded.

A session may be split into *segments*: a recorder that is restarted (``coach-live session``
supervises it) never reopens a file, it starts the next segment, ``NAME.2.session``,
``NAME.3.session``, … beside ``NAME.session`` (:func:`next_segment`).  Opening ``NAME.session``
reads all of its segments in order as one session (:func:`segments`); each segment is a
complete session file of its own, in the same byte format.
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Generator, Iterator

import numpy as np

from .. import wire
from ..errors import DecodeError, FormatError
from ..model import JOINTS, Frame, Motion
from .files import open_regular
from .rate import check_rate, rate_from_times

SUFFIX = ".session"
MAGIC = b"CLSESS\r\n"
FORMAT_MAJOR, FORMAT_MINOR = 1, 0
_FILE_HEADER = struct.Struct("<8sHHI")
_CHUNK = struct.Struct("<4sIII")
_RECORD = struct.Struct("<qI")
CHUNK_MAGIC = b"CHNK"


class SessionWriter:
    """Appends records to a new session file; :meth:`flush` writes them as one chunk."""

    def __init__(self, path: str | Path, meta: dict | None = None) -> None:
        self.path = Path(path)
        try:
            self._fh: BinaryIO = self.path.open("xb")
        except FileExistsError:
            raise FormatError(f"session file '{self.path}' already exists; choose another name "
                              "or delete it first (sessions are never overwritten)") from None
        except OSError as exc:
            raise FormatError(f"cannot create session file '{self.path}': {exc.strerror}") from None
        body = json.dumps({"format": "coach_live session", "protocol": [wire.VERSION_MAJOR, wire.VERSION_MINOR],
                           **(meta or {})}).encode()
        self._fh.write(_FILE_HEADER.pack(MAGIC, FORMAT_MAJOR, FORMAT_MINOR, len(body)) + body)
        self._fh.flush()
        self._parts: list[bytes] = []
        self._pending = 0
        self.records = 0
        self.chunks = 0

    @property
    def pending(self) -> int:
        """Records buffered and not yet on disk."""
        return self._pending

    def write(self, recv_ns: int, data: bytes) -> None:
        self._parts.append(_RECORD.pack(recv_ns, len(data)))
        self._parts.append(data)
        self._pending += 1

    def flush(self) -> None:
        """Write the buffered records as one chunk and hand it to the OS (survives a process crash)."""
        if not self._pending:
            return
        payload = b"".join(self._parts)
        self._fh.write(_CHUNK.pack(CHUNK_MAGIC, len(payload), self._pending, zlib.crc32(payload)) + payload)
        self._fh.flush()
        self.records += self._pending
        self.chunks += 1
        self._parts, self._pending = [], 0

    def close(self) -> None:
        if not self._fh.closed:
            self.flush()
            self._fh.close()

    def __enter__(self) -> "SessionWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def segment_path(path: str | Path, number: int) -> Path:
    """Segment ``number`` (1, 2, …) of the session ``path``: 1 is ``path`` itself, then
    ``NAME.2.session``, ``NAME.3.session``, …"""
    p = Path(path)
    if number < 1:
        raise ValueError(f"segment numbers start at 1, not {number}")
    return p if number == 1 else p.with_name(f"{p.stem}.{number}{p.suffix}")


def segments(path: str | Path) -> list[Path]:
    """``path`` and the segments that follow it, in order, up to the first number missing."""
    out = [Path(path)]
    while (nxt := segment_path(path, len(out) + 1)).exists():
        out.append(nxt)
    return out


def next_segment(path: str | Path) -> Path:
    """The first segment of session ``path`` that does not exist yet: where a restarted recorder
    writes, so that no file is ever reopened and ``path`` still reads as the whole session."""
    number = 1
    while segment_path(path, number).exists():
        number += 1
    return segment_path(path, number)


@dataclass
class SessionReader:
    """Reads a session: :attr:`meta`, then :meth:`records` in the order they were received,
    through every segment (:attr:`segments`; the meta is the first segment's).

    After a full pass, :attr:`truncated` says whether a segment ended inside a chunk (a crash
    while recording; the records of the next segment still follow) and :attr:`ignored_bytes`
    how much was unreadable, in all.  A later segment without a whole header (a recorder
    killed before it wrote one) is truncation too: the session ends before it, its bytes are
    ignored (only the first segment's header must be sound).
    """

    path: Path
    meta: dict = field(default_factory=dict)
    truncated: bool = False
    ignored_bytes: int = 0
    #: the files read, in order: ``path`` and its further segments
    segments: list[Path] = field(default_factory=list)
    _starts: list[int] = field(default_factory=list)
    _cut_bytes: int | None = None   # the size of the unreadable segment the session ends before

    @classmethod
    def open(cls, path: str | Path) -> "SessionReader":
        p = Path(path)
        if not p.exists():
            raise FormatError(f"session file '{p}' does not exist; check the path")
        files = segments(p)
        heads, cut = [_read_header(p)], None
        for later in files[1:]:
            try:
                heads.append(_read_header(later))
            except _BadHeader:
                cut = later.stat().st_size
                break
        return cls(path=p, meta=heads[0][0], segments=files[:len(heads)], _starts=[start for _, start in heads],
                   _cut_bytes=cut)

    def records(self) -> Iterator[tuple[int, bytes]]:
        """(receive time ns, message bytes) for every record of every complete chunk, segment by segment."""
        truncated, ignored = self._cut_bytes is not None, self._cut_bytes or 0
        for path, start in zip(self.segments, self._starts):
            tail = yield from _segment_records(path, start)
            truncated, ignored = truncated or tail > 0, ignored + tail
        self.truncated, self.ignored_bytes = truncated, ignored


class _BadHeader(FormatError):
    """A session file's header is short, of another format or corrupt (not: of another version)."""


def _read_header(p: Path) -> tuple[dict, int]:
    """The metadata of session file ``p`` and where its first chunk begins."""
    try:
        with open_regular(p, max_bytes=None) as fh:  # read in chunks: no size limit
            head = fh.read(_FILE_HEADER.size)
            if len(head) < _FILE_HEADER.size or head[:8] != MAGIC:
                raise _BadHeader(f"'{p}' is not a coach_live session file (bad magic); "
                                  "record one with 'coach-live record -o FILE.session'")
            _, major, _minor, n = _FILE_HEADER.unpack(head)
            if major != FORMAT_MAJOR:
                raise FormatError(f"session file '{p}' has format version {major}, this "
                                  f"coach_live reads {FORMAT_MAJOR}.x; open it with the "
                                  "coach_live version that wrote it")
            meta = json.loads(fh.read(n))
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise _BadHeader(f"session file '{p}' has a corrupt header; it cannot be read") from None
    return meta, _FILE_HEADER.size + n


def _segment_records(path: Path, start: int) -> Generator[tuple[int, bytes], None, int]:
    """Yield the records of one session file's complete chunks from byte ``start``; return how
    many bytes at its end were unreadable (0: it ended on a chunk boundary)."""
    with path.open("rb") as fh:
        fh.seek(start)
        while True:
            at = fh.tell()
            head = fh.read(_CHUNK.size)
            if not head:
                return 0
            if len(head) == _CHUNK.size:
                magic, length, count, crc = _CHUNK.unpack(head)
                payload = fh.read(length) if magic == CHUNK_MAGIC else b""
                if magic == CHUNK_MAGIC and len(payload) == length and zlib.crc32(payload) == crc:
                    yield from _split_records(payload, count, path)
                    continue
            fh.seek(0, 2)
            return fh.tell() - at


def _split_records(payload: bytes, count: int, path: Path) -> Iterator[tuple[int, bytes]]:
    pos = 0
    for _ in range(count):
        recv_ns, n = _RECORD.unpack_from(payload, pos)
        pos += _RECORD.size
        yield recv_ns, payload[pos:pos + n]
        pos += n
    if pos != len(payload):
        raise FormatError(f"session file '{path}' has a chunk whose records do not fill it; "
                          "the file is corrupt")


def read_session_motion(path: str | Path, markerset: object = None, up: object = None,
                        performer: str | None = None) -> Motion:
    """A session's frames of one performer (default: the first seen) as a Motion.

    ``markerset``/``up`` are accepted for the :func:`coach_live.io.load_motion` signature and must
    be None: sessions already hold joint centres in metres, Y up.
    """
    if markerset is not None or up is not None:
        raise FormatError("session files hold joint centres (metres, Y up): do not pass a marker "
                          "set or up axis for them")
    reader = SessionReader.open(path)
    frames = []
    performers: list[str] = []
    for _, data in reader.records():
        try:
            topic, _ = wire.split(data)
        except DecodeError:
            continue
        if not topic.startswith("frame/"):
            continue
        try:
            msg = wire.decode(data)
        except DecodeError:
            continue
        if msg.kind != "frame":
            continue
        if msg.name not in performers:
            performers.append(msg.name)
        if msg.name == (performer or performers[0]):
            frames.append(msg.body)
    if not frames:
        who = f"performer '{performer}'" if performer else "any performer"
        raise FormatError(f"session file '{path}' holds no frames of {who}"
                          + (f"; it has {', '.join(performers)}" if performers else ""))
    joints = frames[0].joints
    if any(f.joints != joints for f in frames):
        raise FormatError(f"session file '{path}': the joints of '{frames[0].performer_id}' change "
                          "mid-session; split the session where the driver was reconfigured")
    frames, dropped = _in_time_order(frames, str(path))
    if not frames:
        raise FormatError(f"session file '{path}': no frame of '{performer or performers[0]}' has a valid time")
    times = np.array([f.time_s for f in frames])
    rate = rate_from_times(times)
    check_rate(rate, str(path))
    return Motion(times=times, positions=np.stack([f.positions for f in frames]),
                  valid=np.stack([f.valid for f in frames]), joints=joints, rate_hz=rate,
                  meta={"performer_id": frames[0].performer_id, "source": "session",
                        "performers": performers, "truncated": reader.truncated, "path": str(path),
                        "dropped_out_of_order": dropped})


#: A frame this far (s) behind the newest is a device clock that restarted, not a late datagram
#: (the engine's ``[engine.limits] clock_back_tolerance_s`` default).
CLOCK_BACK_TOLERANCE_S = 0.1


def _in_time_order(frames: list[Frame], where: str) -> tuple[list[Frame], int]:
    """The frames whose time is finite and later than every kept frame before them, and how many
    others were dropped: a live session records frames as they arrived, so a reordered datagram
    or a duplicate is there too, and the engine dropped it as late; a motion needs increasing
    times.  A clock that restarts (a looping replay, a rebooted device: the engine began a new
    segment there) cannot become one motion: FormatError naming the frame, nothing spliced."""
    kept: list[Frame] = []
    newest = -math.inf
    for k, f in enumerate(frames):
        if not math.isfinite(f.time_s):
            continue
        if f.time_s < newest - CLOCK_BACK_TOLERANCE_S:
            raise FormatError(f"session file '{where}': the clock of '{f.performer_id}' restarts at its "
                              f"frame {k + 1} ({newest:g} s, then {f.time_s:g} s), a new run of the stream; "
                              "one motion cannot hold both runs: record or replay them one at a time")
        if f.time_s > newest:
            kept.append(f)
            newest = f.time_s
    return kept, len(frames) - len(kept)


def write_motion_session(motion: Motion, path: str | Path, performer: str | None = None) -> None:
    """Write a Motion as a session holding its frames, as a driver at its rate would have sent them.

    Receive times are the motion's sample times, so ``coach-live replay`` plays the file with its
    own timing; a hello comes first and an end-of-stream marker last.
    """
    pid = performer or motion.performer_id
    joints = motion.joints
    if any(j not in JOINTS for j in joints):
        raise FormatError(f"cannot write joints {joints} to a session: only {', '.join(JOINTS)} travel")
    with SessionWriter(path, {"origin": "motion", "performers": [pid]}) as w:
        w.write(0, wire.encode_hello(pid, joints, rate_hz=motion.rate_hz, source="file", send_ns=0))
        last = 0
        for frame in motion.frames(pid):
            frame.source = "file"
            last = round(frame.time_s * 1e9)
            w.write(last, wire.encode_frame(frame, send_ns=last))
        w.write(last, wire.encode_end(pid, send_ns=last))


def _register() -> None:
    from . import register_reader, register_writer

    register_reader(SUFFIX, read_session_motion)
    register_writer(SUFFIX, write_motion_session)


_register()
