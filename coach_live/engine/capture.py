"""Capturing an expert from a stream: a performer's recent raw frames, and the cut of one
repetition (or a marked span) of them into a stored :class:`~.expert.Expert`.

Two ways in, one cut.  Live, the engine keeps a :class:`Take` per performer: the frames of its
current stream segment exactly as they arrived (before normalisation and placement) in a
bounded, preallocated :class:`FrameRing`, and the repetition events its comparator published.
Afterwards, :func:`session_takes` rebuilds the same takes from a recorded session (the frames
and events the engine republished, in its order), pushing the frames through the same ring.
Both then call :func:`cut_expert`, so the same frames give the same expert, array for array.

Times.  A comparator counts time from its segment's first frame: ``Feedback.time_s``, and a
:class:`~coach_live.model.RepetitionEvent`'s ``time_s``/``start_s``/``end_s``, are 0 there, while
``Frame.time_s`` is the device's own clock.  Spans here (a repetition's, or one marked by hand)
are on the feedback's clock, the one viewers and events show; :attr:`Take.origin_s` (the raw time
of the segment's first frame) turns them into frame times.

Margins.  A repetition's reported start is where the learner leaves rest (after at least
``rest_s`` of it; :mod:`.reps`), its end SPRING's match end.  A cut from ``--from``/``--to`` by
hand starts a little before the movement, in the still pose, and stops a little after it: the
cut here starts :data:`LEAD_S` (0.3 s = the 0.2 s ``rest_s`` of rest that precedes a start, plus
a little) before the start, so the expert begins in its start pose with the approach to the
movement, and ends :data:`TRAIL_S` (0.2 s) after the end.  In continuous motion (no rest between
repetitions) the margins hold the neighbours' ends and starts, as a cut by hand would; they must:
an expert cut exactly at its match's ends is matched worse by a replay of its own frames (on
CMU 02_05, with no lead-in 99.7 instead of 100, and with a lead-out cut at the next repetition's
start 96 instead of 100: the tracker, seeing the learner turn back towards the start pose at
the expert's very end, reports the match early).  The margins stop at the first and last frame
of the stream segment; while the segment still streams, a lead-out not received yet is an error
("send again in a moment"), so that a live capture and the same cut of the recording agree.
A marked span is cut as marked.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .. import wire
from ..errors import CoachLiveError, DecodeError, ExpertError, FormatError
from ..io.rate import rate_from_times
from ..io.session import SessionReader
from ..model import Frame, Motion, RepetitionEvent
from .config import EngineConfig
from .expert import Expert

#: Default length (s) of the live buffer of raw frames per performer.
CAPTURE_S = 120.0
#: The longest buffer (s) a config or the command line may ask for (ten minutes).
MAX_CAPTURE_S = 600.0
#: The most memory (bytes) one performer's buffer takes: a peer's joint count or rate does not
#: size the engine's memory beyond it (a buffer of many joints holds fewer seconds).
MAX_RING_BYTES = 64 * 2**20
#: Rate assumed for the buffer's size when a stream's hello does not say its rate.
DEFAULT_RATE_HZ = 240.0
#: The most a hello's rate sizes a buffer for (a peer's word does not size the engine's memory
#: beyond 64 MB per performer at 120 s; a faster stream's buffer holds fewer seconds).
MAX_RATE_HZ = 1000.0
#: Seconds cut before a repetition's start and after its end (see the module docstring).
LEAD_S, TRAIL_S = 0.3, 0.2
#: Repetition events kept per take (a two-minute buffer holds far fewer repetitions).
MAX_EVENTS = 1024
#: A cut's frames may be apart by at most this many frame periods (dropped frames are refused).
MAX_GAP_PERIODS = 4.0


def check_capture_seconds(seconds: object, where: str = "capture buffer") -> float:
    """``seconds`` as the length of a capture buffer: a number in (0, :data:`MAX_CAPTURE_S`],
    else a one-line :class:`ExpertError` naming ``where``."""
    ok = isinstance(seconds, (int, float)) and not isinstance(seconds, bool) and 0 < seconds <= MAX_CAPTURE_S
    if not ok:
        raise ExpertError(f"{where} {seconds!r} s is invalid; use a positive number of seconds up to "
                          f"{MAX_CAPTURE_S:g} (default {CAPTURE_S:g})")
    return float(seconds)


def ring_capacity(seconds: float, rate_hz: float | None = None) -> int:
    """Frames a buffer of ``seconds`` holds at ``rate_hz`` (:data:`DEFAULT_RATE_HZ` when the rate
    is unknown or not a positive number, at most :data:`MAX_RATE_HZ`)."""
    ok = isinstance(rate_hz, (int, float)) and not isinstance(rate_hz, bool) and 0 < rate_hz < math.inf
    return max(8, math.ceil(seconds * min(rate_hz if ok else DEFAULT_RATE_HZ, MAX_RATE_HZ)))


class FrameRing:
    """The last ``capacity`` raw frames of one stream, in preallocated arrays.

    Memory: ``capacity × (25 J + 8)`` bytes for J joints (float64 positions, a valid flag, the
    time), allocated at the first frame and again only when the joints change: at 120 Hz for
    120 s with 21 joints 7.7 MB, at 240 Hz 15 MB, at 1000 Hz 64 MB.  At most
    :data:`MAX_RING_BYTES` (``budget``): with more joints the ring holds fewer frames
    (:attr:`frames_held_max`).  A frame whose time is not finite, or not after the newest one's
    (a late or repeated frame), is left out, so the times are finite and always increase.
    :meth:`push` runs for every frame the engine receives: three array rows written, 1.5 µs on
    their own and about 3 µs with the call on the loaded 2-core VM, of the 180 µs ``handle`` takes.
    """

    def __init__(self, capacity: int, budget: int = MAX_RING_BYTES) -> None:
        if capacity < 1:
            raise ValueError(f"a frame ring holds at least one frame, not {capacity}")
        self.capacity = int(capacity)     #: frames asked for
        self.budget = int(budget)
        self.frames_held_max = self.capacity   #: frames the arrays hold (the budget may cap it)
        self._joints: tuple[str, ...] | None = None
        self._times = np.empty(0)
        self._pos = np.empty((0, 0, 3))
        self._valid = np.empty((0, 0), dtype=bool)
        self.clear()

    def clear(self) -> None:
        """Forget every frame (the arrays stay)."""
        self._pushed = 0            # frames kept since the arrays were made or cleared
        self._newest = -math.inf
        self.origin_s: float | None = None    #: the time of the first frame kept since clear()

    def push(self, frame: Frame) -> None:
        """Keep ``frame`` (copied), the oldest one giving way when full."""
        t = frame.time_s
        if not (t > self._newest and t < math.inf):   # NaN fails both
            return
        if frame.joints is not self._joints and frame.joints != self._joints:
            self._allocate(tuple(frame.joints))
        i = self._pushed % self.frames_held_max
        self._times[i] = t
        self._pos[i] = frame.positions
        self._valid[i] = frame.valid
        self._pushed += 1
        self._newest = t
        if self.origin_s is None:
            self.origin_s = t

    def _allocate(self, joints: tuple[str, ...]) -> None:
        """Arrays for ``joints``, within the byte budget (the frames of other joints are dropped;
        the origin stays).  The joints are taken on only once the arrays exist, so a failed
        allocation is tried again at the next frame instead of leaving arrays of the wrong size."""
        n = max(1, min(self.capacity, self.budget // (25 * len(joints) + 8)))
        self._times = np.empty(n)
        self._pos = np.empty((n, len(joints), 3))
        self._valid = np.empty((n, len(joints)), dtype=bool)
        self.frames_held_max, self._pushed, self._joints = n, 0, joints

    def __len__(self) -> int:
        return min(self._pushed, self.frames_held_max)

    def _rows(self) -> np.ndarray:
        """The rows held, oldest first."""
        n = len(self)
        return (np.arange(n) + (self._pushed - n)) % self.frames_held_max

    def span(self) -> tuple[float, float] | None:
        """Times (s, the frames' own clock) of the oldest and newest frame held; None when empty."""
        if not self._pushed:
            return None
        return float(self._times[self._rows()[0]]), self._newest

    def motion(self, start: float, stop: float) -> Motion:
        """The frames with ``start <= time <= stop`` (the frames' clock), oldest first; its rate
        is read off their times."""
        rows = self._rows()
        times = self._times[rows]
        rows = rows[(times >= start - 1e-9) & (times <= stop + 1e-9)]
        times = self._times[rows]
        return Motion(times=times, positions=self._pos[rows], valid=self._valid[rows],
                      joints=self._joints or (), rate_hz=rate_from_times(times, DEFAULT_RATE_HZ))


class Take:
    """One performer's stream segment as the engine compared it: its raw frames (:attr:`frames`,
    whose first one's time is the segment's time origin) and repetition events.  :meth:`begin`
    starts the next segment (a new comparator: its time starts again)."""

    def __init__(self, capacity: int, budget: int = MAX_RING_BYTES) -> None:
        self.frames = FrameRing(capacity, budget)
        self.events: deque[RepetitionEvent] = deque(maxlen=MAX_EVENTS)
        self.aligned = True    #: False: a recorded take whose first frame was not its comparator's

    def begin(self, capacity: int | None = None) -> None:
        """A new segment: frames and events forgotten (the ring is resized to ``capacity``)."""
        if capacity is not None and capacity != self.frames.capacity:
            self.frames = FrameRing(capacity, self.frames.budget)
        self.frames.clear()
        self.events.clear()

    @property
    def origin_s(self) -> float | None:
        """Frame time of the segment's first frame: 0 s on the feedback's clock."""
        return self.frames.origin_s

    def note(self, event: RepetitionEvent) -> None:
        """Keep one repetition event of this segment."""
        self.events.append(event)

    def completed(self) -> list[int]:
        """Ids of the repetitions that ended, in order."""
        return [ev.rep_id for ev in self.events if ev.kind == "end"]


@dataclass
class Capture:
    """A cut: the expert built, the span it was cut from (s, on the feedback's clock) and the
    repetition it holds (None for a marked span)."""

    expert: Expert
    start_s: float
    end_s: float
    rep_id: int | None


def repetition_span(events: Iterable[RepetitionEvent], rep: int = -1, *, lead_s: float = LEAD_S,
                    trail_s: float = TRAIL_S) -> tuple[float, float, RepetitionEvent]:
    """The span (s, feedback clock) to cut for repetition ``rep`` (-1: the last completed) with
    its margins; and the repetition's end event."""
    events = list(events)
    ends = [ev for ev in events if ev.kind == "end" and ev.end_s is not None]
    if not ends:
        raise ExpertError("no repetition has been completed yet; capture after one ends, or mark a span "
                          "with start_s and end_s")
    chosen = [ev for ev in ends if rep == -1 or ev.rep_id == rep]
    if not chosen:
        raise ExpertError(f"no completed repetition {rep}; completed: {', '.join(str(ev.rep_id) for ev in ends)}")
    ev = chosen[-1]
    return ev.start_s - lead_s, float(ev.end_s) + trail_s, ev


def cut_expert(take: Take, name: str, *, rep: int = -1, span: tuple[float, float] | None = None,
               config: EngineConfig | None = None, source: str = "", streaming: bool = False) -> Capture:
    """Expert ``name`` built from ``take``'s raw frames of repetition ``rep`` (-1: the last
    completed) with the margins of :func:`repetition_span`, or of ``span`` (start, end in s on
    the feedback's clock) as given.  The repetition itself, or the span, must lie within the
    frames held; the margins stop where they end, but while the take is ``streaming`` (its
    segment goes on) a lead-out still to come is an ExpertError.  ``source`` goes into the
    expert's meta."""
    held = take.frames.span()
    if held is None or take.origin_s is None:
        raise ExpertError("no frames of this performer yet; capture once it streams")
    origin = take.origin_s
    first, last = held[0] - origin, held[1] - origin
    if span is None:
        start, end, ev = repetition_span(take.events, rep)
        inner, rep_id = (ev.start_s, float(ev.end_s)), ev.rep_id
        what = f"repetition {rep_id}"
        if streaming and inner[1] <= last + 1e-9 < end:
            raise ExpertError(f"repetition {rep_id} has just ended; its {TRAIL_S:g} s lead-out is still "
                              f"arriving: send the capture again in {end - last:.2f} s")
    else:
        start, end = (float(x) for x in span)
        if not (math.isfinite(start) and math.isfinite(end) and start < end):
            raise ExpertError(f"span {start:g}..{end:g} s is empty or not a number; give start_s < end_s")
        inner, rep_id, what = (start, end), None, "the span"
    if inner[0] < first - 1e-9 or inner[1] > last + 1e-9:
        raise ExpertError(f"{what} ({inner[0]:.3f}-{inner[1]:.3f} s) is outside the frames held "
                          f"({first:.3f}-{last:.3f} s of this stream segment)")
    start, end = max(start, first), min(end, last)
    motion = take.frames.motion(origin + start, origin + end)
    check_coverage(motion.times - origin, start, end, what)
    motion.meta["source"] = source
    expert = Expert.build(motion, name, config=config)
    expert.meta.update({"captured_from_s": start, "captured_to_s": end, "captured_rep": rep_id})
    return Capture(expert, start, end, rep_id)


def check_coverage(times: np.ndarray, start: float, end: float, what: str) -> None:
    """ExpertError unless ``times`` (s, the feedback's clock) cover ``start``..``end``: frames
    from within :data:`MAX_GAP_PERIODS` frame periods of both ends, and no gap between two of
    them longer than that (frames lost, or left out of the buffer, would make an expert with a
    hole the reply does not show)."""
    steps = np.diff(times)
    if len(times) < 2 or not np.median(steps) > 0:
        raise ExpertError(f"{what} ({start:.3f}-{end:.3f} s) holds {len(times)} frame(s) in the buffer; "
                          "too few for an expert")
    limit = MAX_GAP_PERIODS * float(np.median(steps))
    gaps = {"start": times[0] - start, "end": end - times[-1], "largest gap": float(steps.max())}
    bad = [f"{k} {v:.3f} s" for k, v in gaps.items() if v > limit + 1e-9]
    if bad:
        raise ExpertError(f"{what} ({start:.3f}-{end:.3f} s) is not covered by the frames held "
                          f"({len(times)} frames, {times[0]:.3f}-{times[-1]:.3f} s; {', '.join(bad)} "
                          f"against {MAX_GAP_PERIODS:g} frame periods, {limit:.3f} s): frames were lost")


class StreamSegments:
    """Numbers one performer's stream segments (one comparator each, counted from 0) in the
    engine's recorded output, the same way for the report and for :func:`session_takes`.

    A segment ends with the engine's ``end`` on ``feedback/<id>`` (a stream that ended, a clock
    reset, a restarted driver), and also where the feedback's output ``frame`` does not count up
    (an engine that restarted without saying so: its comparator numbers from 0 again).  Its
    ``frame`` and ``feedback`` records open a new segment after such an end; an event belongs to
    the segment open when it arrives (the engine publishes a frame's events after its feedback)."""

    def __init__(self) -> None:
        self.count = 0                      #: segments opened so far
        self._open = False
        self._last_frame = -1

    @property
    def current(self) -> int:
        """The segment being received (0 before any)."""
        return max(self.count - 1, 0)

    def _begin(self) -> None:
        self.count += 1
        self._open, self._last_frame = True, -1

    def frame(self) -> int:
        """A learner frame record: its segment."""
        if not self._open:
            self._begin()
        return self.current

    def feedback(self, frame: int) -> int:
        """A feedback record of output frame ``frame``: its segment."""
        if not self._open or frame <= self._last_frame:
            self._begin()
        self._last_frame = frame
        return self.current

    def end(self) -> None:
        """``end`` on ``feedback/<id>``: the next frame or feedback opens a new segment."""
        self._open = False


@dataclass
class RecordedTakes:
    """What :func:`session_takes` reads: the performer, its takes (one per stream segment,
    numbered as :class:`StreamSegments` numbers them) and the engine settings its status
    messages carried (None when the session has none: an older engine)."""

    performer: str
    takes: list[Take]
    settings: EngineConfig | None


def session_takes(path: str | Path, performer: str | None = None) -> RecordedTakes:
    """The takes of ``performer`` (default: the first with a frame) in a recorded session.

    The session must come from the engine's output (the recorder's default): there the engine
    republished each frame after the feedback it caused, and closed each stream segment as
    :class:`StreamSegments` says.  The frames go through a :class:`FrameRing` as live, the events
    kept are the ``event/<id>`` messages.  A take whose beginning was not recorded (the recorder
    started late, the engine restarted unseen) would put its repetitions at the wrong frames:
    :func:`check_origin` finds that out from its last feedback.  The settings are the last
    ``status/engine`` message's ``settings`` (the engine's :class:`EngineConfig`, the one its
    live ``capture_expert`` builds with).
    """
    reader = SessionReader.open(path)
    segments: list[tuple[list[Frame], list[RepetitionEvent], list[bytes]]] = []
    counter, pid, settings = StreamSegments(), performer, None

    def segment(k: int) -> tuple[list[Frame], list[RepetitionEvent], list[bytes]]:
        while len(segments) <= k:
            segments.append(([], [], []))
        return segments[k]

    for _, data in reader.records():
        try:
            topic, kind, _, _ = wire.peek(data)
            family, _, name = topic.partition("/")
            if family == "status" and wire.is_engine_process(name):   # the (or an) engine's settings
                body = wire.decode(data).body
                settings = body.get("settings", settings) if isinstance(body, dict) else settings
                continue
            if family not in ("frame", "feedback", "event") or (pid is None and family != "frame"):
                continue                      # nothing counts before the performer's first frame
            if pid is not None and name != pid:
                continue
            if kind == "feedback":   # only its frame number now; the take's last one decoded at the end
                segment(counter.feedback(wire.decode(data).body.frame))[2][:] = [data]
                continue
            msg = wire.decode(data)
        except DecodeError:
            continue
        if msg.kind == "frame" and pid is None:
            pid = name
        if name != pid:
            continue
        if msg.kind == "frame":
            segment(counter.frame())[0].append(msg.body)
        elif msg.kind == "end" and family == "feedback":
            counter.end()
        elif msg.kind == "event" and counter.count:
            segment(counter.current)[1].append(msg.body)
    if pid is None or not any(frames for frames, _, _ in segments):
        raise FormatError(f"session file '{path}' holds no frames of "
                          f"{'performer ' + repr(performer) if performer else 'any performer'}")
    takes = []
    for frames, events, last in segments:
        take = Take(max(len(frames), 1), budget=2**62)   # the recording's frames, all of them
        for frame in frames:
            take.frames.push(frame)
        for ev in events:
            take.note(ev)
        take.aligned = check_origin(frames, last)
        takes.append(take)
    return RecordedTakes(pid, takes, _settings(settings, path))


def _settings(table: object, path: str | Path) -> EngineConfig | None:
    """The engine settings of a session's status (None when absent or unreadable)."""
    if not isinstance(table, dict):
        return None
    try:
        return EngineConfig.from_dict(table, f"the engine settings recorded in '{path}'")
    except CoachLiveError:
        return None


#: Longest plausible delay (s) from a learner frame to the feedback it completes (the spline's
#: look-ahead and the fixed lag take a few frames; 1 s is far more than any setting gives).
_FEEDBACK_DELAY_S = 1.0


def check_origin(frames: Sequence[Frame], last_feedback: Sequence[bytes]) -> bool:
    """Whether the take's first frame is its comparator's: the last feedback (at most one,
    undecoded) must lie, at the first frame's time plus its own ``time_s``, at or shortly before
    the frame whose ``seq`` it carries.  True without a feedback to judge by."""
    try:
        fb = wire.decode(last_feedback[0]).body if last_feedback else None
    except DecodeError:
        fb = None
    frame = next((f for f in reversed(frames) if fb is not None and f.seq == fb.seq), None)
    if fb is None or frame is None:
        return True
    delay = frame.time_s - (frames[0].time_s + fb.time_s)
    return -1e-6 <= delay <= _FEEDBACK_DELAY_S


@dataclass
class SessionCut:
    """:func:`cut_session`'s result: the capture, the performer and stream segment it was cut
    from, and which engine settings built it (``"recorded"``, ``"given"`` or ``"defaults"``)."""

    capture: Capture
    performer: str
    segment: int
    settings: str


def cut_session(path: str | Path, name: str, rep: int = -1, *, performer: str | None = None,
                segment: int | None = None, config: EngineConfig | None = None) -> SessionCut:
    """:func:`cut_expert` of repetition ``rep`` (-1: the last completed) of stream segment
    ``segment`` (counted from 0 as :class:`StreamSegments` counts; None: the one segment that
    has it, an ExpertError listing them when several do) of a recorded session.  The expert is
    built with ``config``, else with the engine settings the session recorded (as the live
    capture would have), else with the defaults."""
    rec = session_takes(path, performer)
    pid, takes = rec.performer, rec.takes
    if segment is not None and not 0 <= segment < len(takes):
        raise ExpertError(f"session '{path}' has stream segments 0-{len(takes) - 1} of performer '{pid}', "
                          f"not {segment}")
    having = [k for k, take in enumerate(takes) if (segment is None or k == segment)
              and ((rep == -1 and take.completed()) or rep in take.completed())]
    which = "repetition" if rep == -1 else f"repetition {rep}"
    if not having:
        done = "; ".join(f"{', '.join(map(str, t.completed()))} in segment {k}" for k, t in enumerate(takes)
                         if t.completed())
        where = "" if segment is None else f" in stream segment {segment}"
        raise ExpertError(f"session '{path}' has no completed {which} of performer '{pid}'{where}; "
                          f"completed: {done or 'none'}")
    if len(having) > 1:
        raise ExpertError(f"session '{path}': performer '{pid}' has a completed {which} in stream segments "
                          f"{', '.join(map(str, having))} (the engine numbers repetitions from 0 in each); "
                          "choose one with --segment K")
    k = having[0]
    if not takes[k].aligned:
        raise ExpertError(f"session '{path}': the recording of performer '{pid}' misses the start of "
                          f"stream segment {k} (recorded late, or the engine restarted), so its repetition "
                          "times do not line up with its frames; cut it with --from/--to instead")
    used = "given" if config is not None else "recorded" if rec.settings is not None else "defaults"
    cut = cut_expert(takes[k], name, rep=rep, config=config or rec.settings, source=f"{path} ({pid})")
    return SessionCut(cut, pid, k, used)
