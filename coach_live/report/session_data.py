"""One pass over a session file: what the report needs of each performer, in compact form.

A session holds every message as it travelled (:mod:`coach_live.io.session`).  For each
performer this keeps the learner frames' count and times, and per feedback frame only the
numbers the report reads (time, output and expert frame, per-joint distance, timing and tempo,
arrow lengths, directive, cue) plus the record's index, so a ten-minute session fits in memory
and the few frames drawn as key frames are decoded again from their records
(:func:`feedback_at`).  Repetitions are the engine's ``end`` events, from the ``event/`` topic
and from the feedback that carries them (the same event seen twice counts once).

Feedback frames come in *stream segments*, one per comparator (a stream that ended, a clock
reset, a restarted driver or engine starts the next), numbered by
:class:`~coach_live.engine.capture.StreamSegments` exactly as ``coach-live expert add
--from-session --segment K`` numbers them.  An event belongs to the segment being received when
it arrives (the engine publishes a frame's events right after that frame's feedback).

Per row this also keeps which joints the viewer would *not* tint "too slow" there: the viewer's
own rule (:func:`coach_live.viewer.scene.waiting_joints`, a learner standing still after the
expert has finished), with the learner's speed taken as the viewer takes it
(:class:`coach_live.viewer.recent.Recent`) from the earlier feedback of the same segment.  And
an arrow's length counts only where the coach could see it: shown, or hidden only for being
under the sensitivity (a joint the coach switched off hides its arrow whatever its length).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import wire
from ..engine.capture import StreamSegments
from ..errors import DecodeError, FormatError
from ..io.session import SessionReader
from ..model import Feedback, RepetitionEvent
from ..viewer.recent import Recent
from ..viewer.scene import waiting_joints


@dataclass
class FeedbackRows:
    """Per feedback frame of one performer, in arrival order (lists while reading)."""

    record: list[int] = field(default_factory=list)      # index of the session record
    segment: list[int] = field(default_factory=list)     # the stream segment (StreamSegments)
    time_s: list[float] = field(default_factory=list)
    frame: list[int] = field(default_factory=list)
    expert_frame: list[int] = field(default_factory=list)
    cue: list[bool] = field(default_factory=list)
    joints: list[tuple[str, ...]] = field(default_factory=list)
    distance: list[np.ndarray] = field(default_factory=list)
    timing: list[np.ndarray] = field(default_factory=list)
    tempo: list[np.ndarray] = field(default_factory=list)
    arrow_names: list[tuple[str, ...]] = field(default_factory=list)
    arrow_lengths: list[np.ndarray] = field(default_factory=list)   # NaN: hidden, not by sensitivity
    directive: list[str] = field(default_factory=list)
    not_slow: list[np.ndarray | None] = field(default_factory=list)  # waiting_joints (None: unknown)

    def __len__(self) -> int:
        return len(self.record)

    def add(self, index: int, segment: int, fb: Feedback, not_slow: np.ndarray | None) -> None:
        self.record.append(index)
        self.segment.append(segment)
        self.time_s.append(float(fb.time_s))
        self.frame.append(int(fb.frame))
        self.expert_frame.append(int(fb.expert_frame))
        self.cue.append(bool(fb.cue))
        self.joints.append(tuple(fb.joints))
        self.distance.append(np.asarray(fb.distance, dtype=np.float64))
        self.timing.append(np.asarray(fb.timing, dtype=np.int8))
        self.tempo.append(np.asarray(fb.tempo, dtype=np.float64))
        names = getattr(fb.arrows, "names", None)
        if names is None:                           # a plain list of Arrow
            names = [a.name for a in fb.arrows]
            vectors = np.array([a.vector for a in fb.arrows], dtype=np.float64).reshape(-1, 3)
            visible = np.array([a.visible for a in fb.arrows], dtype=bool)
        else:
            vectors = np.asarray(fb.arrows.vectors, dtype=np.float64).reshape(-1, 3)
            visible = np.asarray(fb.arrows.visible, dtype=bool)
        lengths = np.linalg.norm(vectors, axis=1)
        self.arrow_names.append(tuple(names))
        self.arrow_lengths.append(np.where(visible | (lengths < fb.sensitivity), lengths, np.nan))
        self.directive.append(fb.directive)
        self.not_slow.append(not_slow)


@dataclass
class Repetition:
    """One repetition the engine reported (its ``end`` event) and where it sits in the rows."""

    event: RepetitionEvent
    segment: int          # its stream segment
    record: int           # the event's own record index


@dataclass
class PerformerData:
    """What one performer's part of the session holds."""

    pid: str
    frames: int = 0
    frame_times: list[float] = field(default_factory=list)
    hello_rate_hz: float | None = None
    experts: list[str] = field(default_factory=list)
    rows: FeedbackRows = field(default_factory=FeedbackRows)
    reps: list[Repetition] = field(default_factory=list)
    segments: StreamSegments = field(default_factory=StreamSegments)
    _recent: Recent | None = None                   # the viewer's memory of the current segment
    _recent_segment: int = -1
    _seen_ends: set = field(default_factory=set)

    def frame(self, time_s: float) -> None:
        """A learner frame (the engine's republished one)."""
        self.frames += 1
        self.frame_times.append(time_s)
        self.segments.frame()

    def feedback(self, index: int, fb: Feedback) -> None:
        segment = self.segments.feedback(fb.frame)
        if self._recent is None or self._recent_segment != segment:
            self._recent, self._recent_segment = Recent(), segment
        recent = self._recent
        recent.observe(fb)
        self.rows.add(index, segment, fb, waiting_joints(fb, recent.learner_speed(fb)))

    def end_of_feedback(self) -> None:
        """The engine ended this performer's feedback stream: the next frame opens a new segment."""
        self.segments.end()

    def event(self, index: int, ev: RepetitionEvent) -> None:
        segment = self.segments.current
        key = (segment, ev.rep_id)
        if ev.kind != "end" or key in self._seen_ends:
            return
        self._seen_ends.add(key)
        self.reps.append(Repetition(ev, segment, index))

    def add_expert(self, name: object) -> None:
        if isinstance(name, str) and name and name not in self.experts:
            self.experts.append(name)


@dataclass
class SessionData:
    """The whole session as the report reads it."""

    path: Path
    files: list[Path]                # the session's files (its first and any later file segments)
    meta: dict
    performers: dict[str, PerformerData]
    records: int
    first_ns: int | None
    last_ns: int | None
    decode_errors: int
    truncated: bool
    ignored_bytes: int
    corrupt: str                     # why reading stopped early inside a chunk ('' if it did not)
    engine_status: dict              # the engines' last status (counters, summed over engines), {} if none

    @property
    def duration_s(self) -> float:
        if self.first_ns is None or self.last_ns is None:
            return 0.0
        return (self.last_ns - self.first_ns) / 1e9


def read_session(path: str | Path) -> SessionData:
    """Read ``path`` once (and its later segments, as :class:`SessionReader` does); a missing or
    not-a-session file raises :class:`~coach_live.errors.FormatError`, a truncated or corrupt
    tail ends the reading there (said in the result, what came before is kept)."""
    reader = SessionReader.open(path)
    performers: dict[str, PerformerData] = {}
    errors, count, first, last, corrupt, status = 0, 0, None, None, "", {}

    def who(pid: str) -> PerformerData:
        return performers.setdefault(pid, PerformerData(pid))

    try:
        for index, (recv_ns, data) in enumerate(reader.records()):
            count += 1
            first = recv_ns if first is None else first
            last = recv_ns
            try:
                msg = wire.decode(data)
            except DecodeError:
                errors += 1
                continue
            _take(msg, index, who, status)
    except FormatError as exc:
        corrupt = str(exc)
    return SessionData(Path(path), list(reader.segments), dict(reader.meta), performers, count, first, last, errors,
                       reader.truncated or bool(corrupt), reader.ignored_bytes, corrupt, _merged(status))


def _merged(statuses: dict[str, dict]) -> dict:
    """One status for the session: the engine's last, or with several engines (``[[engines]]``)
    the whole-number counters of each one's last status summed."""
    if len(statuses) <= 1:
        return next(iter(statuses.values()), {})
    out: dict = {}
    for body in statuses.values():
        for key, value in body.items():
            if isinstance(value, int) and not isinstance(value, bool):
                out[key] = out.get(key, 0) + value
    return out


def _take(msg: wire.Message, index: int, who, status: dict) -> None:
    """File one decoded message under its performer (or, by process, an engine's status)."""
    if msg.kind == "frame":
        who(msg.name).frame(msg.body.time_s)
    elif msg.kind == "feedback":
        who(msg.name).feedback(index, msg.body)
        for ev in msg.body.events:
            who(msg.name).event(index, ev)
    elif msg.kind == "event":
        who(msg.name).event(index, msg.body)
    elif msg.kind == "end" and msg.topic.startswith("feedback/"):
        who(msg.name).end_of_feedback()
    elif msg.kind == "hello" and isinstance(msg.body.get("rate_hz"), (int, float)):
        who(msg.name).hello_rate_hz = float(msg.body["rate_hz"])
    elif msg.kind == "status" and wire.is_engine_process(msg.name) and isinstance(msg.body, dict):
        status[msg.name] = msg.body
        perfs = msg.body.get("performers")
        for pid, info in (perfs.items() if isinstance(perfs, dict) else ()):
            if isinstance(info, dict):
                who(str(pid)).add_expert(info.get("expert"))


def feedback_at(path: str | Path, records: set[int]) -> dict[int, Feedback]:
    """The feedback of the session records numbered ``records`` (decoded again: key frames)."""
    out: dict[int, Feedback] = {}
    if not records:
        return out
    stop = max(records)
    try:
        for index, (_, data) in enumerate(SessionReader.open(path).records()):
            if index in records:
                out[index] = wire.decode(data).body
            if index >= stop:
                break
    except FormatError:
        pass  # the first pass already said where the file stops being readable
    return out
