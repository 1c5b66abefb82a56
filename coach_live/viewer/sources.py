"""Where the viewer's Feedback comes from: live (ZeroMQ), a recorded session, or an offline compare.

Every source offers the same small interface to the window loop and to headless snapshots:
``poll(now)`` returns the Feedback to show (or None), ``info`` is the HUD's view of the source
(connection state, latency, dropped frames), and recorded sources add a :class:`Timeline` for
pause, step, scrub and speed.  For the expert in its own time (``owntime.py``) each source also
gives the anchor of the shown feedback's repetition (``rep_anchor``) and the expert the engine
compared with (``expert_spec``).
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from ..errors import CoachLiveError
from ..model import Feedback, RepetitionEvent
from ..wire import COMMAND_OPS, is_engine_process
from .hud import LAST_SCORES, HudInfo

if TYPE_CHECKING:
    from ..runtime.security import CurveKeys
    from .implement import Implements

#: Seconds without feedback after which the picture is declared stale (and why).
STALE_S = 1.5
#: Seconds the answer to a driver command (heading reset, recalibration) stays on screen.
ANSWER_S = 4.0


class RepAnchors:
    """Follows repetition events to give the repetition under way its anchor ``(t0, f0)``: the
    time and aligned expert frame of its first feedback (see ``owntime.py``).

    Events come with the feedback that carries them (:meth:`feedback`) and, live, also alone
    from the event socket (:meth:`event`), which never conflates: a start seen only there
    anchors at the next feedback of that repetition, an end there closes the repetition even
    when the feedback that carried it was conflated away.
    """

    def __init__(self) -> None:
        self._anchor: tuple[int, float, int] | None = None   # (rep id, t0, f0)
        self._pending: int | None = None                     # started, no feedback of it seen yet

    def event(self, ev: RepetitionEvent, fb: Feedback | None = None) -> None:
        """One start or end event, with the feedback that carried it if any."""
        if ev.kind == "start" and fb is not None:
            self._anchor, self._pending = (ev.rep_id, fb.time_s, fb.expert_frame), None
        elif ev.kind == "start" and (self._anchor is None or self._anchor[0] != ev.rep_id):
            self._pending = ev.rep_id
        elif ev.kind == "end":
            if self._anchor is not None and self._anchor[0] == ev.rep_id:
                self._anchor = None
            if self._pending == ev.rep_id:
                self._pending = None

    def feedback(self, fb: Feedback) -> tuple[float, int] | None:
        """Take in one feedback (and its events); returns its repetition's anchor."""
        for ev in fb.events:
            self.event(ev, fb)
        if self._pending is not None and self._pending == fb.rep_id:
            self._anchor, self._pending = (fb.rep_id, fb.time_s, fb.expert_frame), None
        return self.anchor(fb)

    def anchor(self, fb: Feedback) -> tuple[float, int] | None:
        """The anchor of ``fb``'s repetition if it is the one under way, else None."""
        a = self._anchor
        return (a[1], a[2]) if a is not None and a[0] == fb.rep_id else None


class Timeline:
    """A recorded list of Feedback played against a clock: pause, step, scrub, speed.

    ``expert`` is the name (or file) of the expert the feedback was computed against, if known;
    ``implements`` the held implements of the recordings compared (``implement.Implements``).
    """

    def __init__(self, feedbacks: Sequence[Feedback], mode: str, expert: str | None = None,
                 implements: Implements | None = None):
        if not feedbacks:
            raise CoachLiveError(f"the {mode} holds no feedback frames; check the performer id or the input files")
        self.feedbacks = list(feedbacks)
        self.times = np.array([fb.time_s for fb in self.feedbacks], dtype=np.float64)
        self.start = float(self.times[0])
        self.duration = float(self.times[-1] - self.start)
        self.t = self.start
        self.speed = 1.0
        self.paused = False
        self.loop = True
        self.mode = mode
        self._last_wall: float | None = None
        #: (time, rep id, score) of every repetition end in the recording, in time order
        self.rep_ends = [(fb.time_s, ev.rep_id, ev.score) for fb in self.feedbacks for ev in fb.events
                         if ev.kind == "end"]
        #: (start, end, score) of every finished repetition, seconds from the recording's start
        self.rep_marks = [(ev.start_s - self.start, ev.end_s - self.start,
                           float(ev.score) if ev.score is not None else math.nan)
                          for fb in self.feedbacks for ev in fb.events if ev.kind == "end"]
        self.expert = expert
        self.implements = implements
        #: rep id → [index of the feedback carrying its start, of the one carrying its end or None]
        self._spans: dict[int, list[int | None]] = {}
        for i, fb in enumerate(self.feedbacks):
            for ev in fb.events:
                if ev.kind == "start":
                    self._spans.setdefault(ev.rep_id, [i, None])
                elif ev.kind == "end" and ev.rep_id in self._spans:
                    self._spans[ev.rep_id][1] = i
        anchors = RepAnchors()
        self._anchors = {id(fb): anchors.feedback(fb) for fb in self.feedbacks}

    @property
    def timeline(self) -> "Timeline":
        """The play controls (the window loop looks for this attribute)."""
        return self

    def index(self) -> int:
        return int(np.clip(np.searchsorted(self.times, self.t + 1e-9, side="right") - 1, 0, len(self.times) - 1))

    def advance(self, now: float) -> None:
        """Move the play head by the wall time since the last call (× speed) unless paused."""
        if self._last_wall is not None and not self.paused:
            self.t += (now - self._last_wall) * self.speed
            end = self.start + self.duration
            if self.t > end:
                self.t = self.start + ((self.t - self.start) % max(self.duration, 1e-9)) if self.loop else end
        self._last_wall = now

    def step(self, frames: int) -> None:
        self.paused = True
        self.t = float(self.times[int(np.clip(self.index() + frames, 0, len(self.times) - 1))])

    def scrub(self, seconds: float) -> None:
        """Jump to ``seconds`` from the start (clamped to the recording)."""
        self.t = self.start + float(np.clip(seconds, 0.0, self.duration))

    def faster(self, factor: float) -> None:
        self.speed = float(np.clip(self.speed * factor, 1 / 16, 16))

    def poll(self, now: float) -> Feedback:
        self.advance(now)
        return self.feedbacks[self.index()]

    def rep_anchor(self, fb: Feedback) -> tuple[float, int] | None:
        """The anchor of ``fb``'s repetition (None: none under way), from the whole recording."""
        return self._anchors.get(id(fb))

    def expert_spec(self) -> str | None:
        return self.expert

    def repetition_frames(self, fb: Feedback) -> list[Feedback]:
        """The compared frames (no cue) of the repetition under way at ``fb`` up to it, else of
        the last one finished before it; empty before the first repetition."""
        i = int(np.searchsorted(self.times, fb.time_s, side="right")) - 1
        now = [(a, i) for a, b in self._spans.values() if a <= i and (b is None or i <= b)]
        done = [(a, b) for a, b in self._spans.values() if b is not None and b < i]
        span = now[-1] if now else max(done, key=lambda s: s[1]) if done else None
        if span is None:
            return []
        return [f for f in self.feedbacks[span[0]:span[1] + 1] if not f.cue]

    def fill(self, info: HudInfo) -> None:
        info.mode, info.paused, info.speed = self.mode, self.paused, self.speed
        info.time_s, info.duration_s = self.t - self.start, self.duration
        info.connection = ""
        done = [(rep, score) for t, rep, score in self.rep_ends if t <= self.t]
        info.last_rep = done[-1] if done else None
        info.rep_scores = done
        info.rep_marks = self.rep_marks


def next_feedback(source, info: HudInfo, shown: Feedback | None, now: float) -> Feedback | None:
    """One frame's input, the same for the window and headless: poll ``source``, fill ``info``
    (connection, latency, directive, repetition, score) and return the Feedback to draw, which
    stays ``shown`` while a live view is paused."""
    fb = source.poll(now)
    if fb is not None and not (info.paused and shown is not None):
        shown = fb
    source.fill(info)
    if shown is not None:
        info.directive, info.rep_id, info.score = shown.directive, shown.rep_id, shown.score
        info.progress = shown.progress
    return shown


def read_session(path: str | Path, performer: str | None = None) -> tuple[list[Feedback], str | None]:
    """The feedback messages of a recorded session file (the first performer's, unless named),
    and the expert the engine compared that performer with (its last recorded status), if any."""
    from .. import wire
    from ..io.session import SessionReader

    out: list[Feedback] = []
    experts: dict[str, str] = {}
    for _t, data in SessionReader.open(path).records():
        try:
            msg = wire.decode(data)
        except CoachLiveError:
            continue
        if msg.kind == "status" and is_engine_process(msg.name) and isinstance(msg.body, dict):
            experts.update(_engine_experts(msg.body))
        if msg.kind != "feedback":
            continue
        if performer is None:
            performer = msg.name
        if msg.name == performer:
            out.append(msg.body)
    if not out:
        raise CoachLiveError(f"session '{path}' holds no feedback{f' for performer {performer!r}' if performer else ''}; "
                             "record the engine's feedback endpoint (coach-live record) or run 'coach-live compare'")
    return out, experts.get(performer or "")


def _engine_experts(status: dict) -> dict[str, str]:
    """Performer id → expert name or file, from an engine status message."""
    performers = status.get("performers")
    if not isinstance(performers, dict):
        return {}
    return {str(pid): str(p["expert"]) for pid, p in performers.items() if isinstance(p, dict) and p.get("expert")}


def capture_outcome(request: dict, reply: dict) -> str:
    """One line for the engine's answer to a ``capture_expert`` request: the stored name (the
    reply's, else the requested one) and what it holds, or why it was refused."""
    if not reply.get("ok"):
        return f"expert capture refused: {reply.get('error', 'no reason given')}"
    name = reply.get("name") or request.get("name")
    rep = reply.get("rep")
    detail = f" (repetition {rep})" if isinstance(rep, int) and rep >= 0 else ""
    return f"expert {name} captured{detail}"


#: How long (s) the viewer waits for the engine's answer to ``capture_expert`` (it builds an expert).
CAPTURE_TIMEOUT_S = 30.0


def _control_key(command: dict) -> tuple:
    """Commands with the same key supersede each other (the newest wins)."""
    return command.get("cmd"), command.get("joint"), command.get("performer")


class ControlClient:
    """Sends run-time controls (JSON) to the engine's REP socket from a background thread,
    so a slow or absent engine never stalls the picture.  ``state`` says how the last went
    (empty when it went well); :meth:`notice` adds, for a few seconds, the answer to a driver
    command, which the user waits to see whether it went well or not.

    The requests go through :class:`coach_live.runtime.control.ControlClient` with ``keys``
    (a session's client keys when the engine's control socket is a CURVE server).  A
    non-loopback endpoint without keys is refused here, at start, in one line.
    """

    def __init__(self, endpoint: str, timeout_s: float = 0.5, keys: CurveKeys | None = None) -> None:
        from ..runtime.control import ControlClient as RequestClient

        self.endpoint = endpoint
        self.timeout_s = timeout_s
        self.state = ""
        self.answer: tuple[str, float] = ("", -math.inf)  #: (driver command outcome, when it came)
        self._client = RequestClient(endpoint, keys=keys)  # used by the thread only from now on
        self._q: queue.Queue[dict | None] = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="viewer-control", daemon=True)
        self._thread.start()

    def send(self, command: dict) -> None:
        self._q.put(command)

    def _run(self) -> None:
        from ..runtime.control import ControlError, driver_command_outcome

        pending: dict[tuple, dict] = {}
        try:
            while True:
                if not pending:
                    first = self._q.get()
                    if first is None:
                        break
                    pending[_control_key(first)] = first
                stop = False
                while True:  # coalesce a burst (a slider drag) into the newest value per setting
                    try:
                        more = self._q.get_nowait()
                    except queue.Empty:
                        break
                    if more is None:
                        stop = True
                        break
                    pending.pop(_control_key(more), None)
                    pending[_control_key(more)] = more
                if stop:
                    break
                cmd = pending.pop(next(iter(pending)))
                try:  # a capture builds an expert in the engine: seconds, not a setting's instant
                    wait_s = CAPTURE_TIMEOUT_S if cmd.get("cmd") == "capture_expert" else self.timeout_s
                    reply = self._client.request(cmd, wait_s)
                except ControlError as exc:
                    # silence: the engine is down, or it does not admit this viewer's keys
                    self.state = (f"engine control {self.endpoint} not answering"
                                  if "no control reply" in str(exc) else str(exc))
                    continue
                if cmd.get("cmd") in COMMAND_OPS:  # answered: the outcome is news, not a lasting state
                    self.state = ""
                    self.answer = (driver_command_outcome(cmd["cmd"], reply)[1], time.monotonic())
                    continue
                if cmd.get("cmd") == "capture_expert":
                    self.state = ""
                    self.answer = (capture_outcome(cmd, reply), time.monotonic())
                    continue
                ok, why = bool(reply.get("ok", True)), str(reply.get("error", ""))
                self.state = "" if ok else f"engine refused {cmd.get('cmd')}: {why}"
        finally:
            self._client.close()

    def notice(self, now: float) -> str:
        """What the HUD should say about the controls now: the lasting state if there is one,
        else the last driver command's answer while it is younger than :data:`ANSWER_S`."""
        text, at = self.answer
        return self.state or (text if now - at < ANSWER_S else "")

    def close(self) -> None:
        self._q.put(None)
        self._thread.join(timeout=1.0)


class LiveSource:
    """Newest Feedback from the engine (a CONFLATE subscriber), plus status/events for the HUD.

    ``keys`` (a session's client keys) are used for both subscribers and the control client; a
    viewer without the keys of a keyed engine receives nothing and says it is waiting for data.
    """

    def __init__(self, endpoint: str, performer: str | None = None, control: str | None = None,
                 keys: CurveKeys | None = None) -> None:
        self.endpoint = endpoint
        self.performer = performer
        self.keys = keys
        topic = f"feedback/{performer}" if performer else "feedback/"
        self.feedback = self._subscriber((topic,), conflate=True)
        self.side = self._subscriber(("status/", "event/"), conflate=False)
        self.control = ControlClient(control, keys=keys) if control else None
        self.started = time.monotonic()
        self.last_fb_wall: float | None = None
        self.last_status_wall: float | None = None
        self.current: Feedback | None = None
        self.arrival_ns = 0
        self.latencies_ms: deque[float] = deque(maxlen=2000)
        self.skipped = 0
        self.received = 0
        self.engine_status: dict = {}
        self._engine_process: str | None = None  #: the engine whose status is shown
        self._last_seq: int | None = None
        self.last_rep: tuple[int, float] | None = None
        self.rep_scores: deque[tuple[int, float]] = deque(maxlen=LAST_SCORES)
        self.anchors = RepAnchors()
        self._control_notice = ""  # the control notice last put on the HUD
        self._poller = None  # over both subscribers; rebuilt when the feedback socket is reopened

    def _subscriber(self, topics: tuple[str, ...], conflate: bool):
        from ..runtime.bus import Subscriber

        return Subscriber(self.endpoint, topics, conflate=conflate, keys=self.keys)

    def poll(self, now: float | None = None) -> Feedback | None:
        now = time.monotonic() if now is None else now
        while (msg := self.side.recv(0.0)) is not None:
            if msg.kind == "status":
                self.last_status_wall = now
                if isinstance(msg.body, dict) and is_engine_process(msg.name) and self._serves_shown(msg):
                    self.engine_status = msg.body
            elif msg.kind == "event" and msg.name == (self.performer or msg.name):  # the performer shown
                self.anchors.event(msg.body)
                if msg.body.kind == "end":
                    self.last_rep = (msg.body.rep_id, msg.body.score if msg.body.score is not None else float("nan"))
                    self.rep_scores.append(self.last_rep)
        msg = self.feedback.recv(0.0)
        if msg is not None and msg.kind == "feedback":
            fb: Feedback = msg.body
            if self.performer is None:
                # lock onto the first performer seen, so that several performers on one conflating
                # socket do not flicker; a conflating socket ignores later subscription changes,
                # so it is opened afresh for that performer's topic
                self.performer = fb.performer_id
                self.feedback.close()
                self.feedback = self._subscriber((f"feedback/{self.performer}",), conflate=True)
                self._poller = None
            self.arrival_ns = time.monotonic_ns()
            if fb.capture_ns > 0:
                self.latencies_ms.append((self.arrival_ns - fb.capture_ns) / 1e6)
            if self._last_seq is not None and fb.seq > self._last_seq + 1:
                self.skipped += fb.seq - self._last_seq - 1
            self._last_seq = fb.seq
            self.anchors.feedback(fb)
            self.received += 1
            self.current, self.last_fb_wall = fb, now
        return self.current

    def wait(self, timeout_s: float) -> bool:
        """Block until a message is readable on the feedback or status socket, at most
        ``timeout_s``; True when one is.  The frame pacer waits here rather than on a clock, so
        the frame that shows a message starts as soon as the message is there."""
        import zmq

        if self._poller is None:
            self._poller = zmq.Poller()
            self._poller.register(self.feedback.socket, zmq.POLLIN)
            self._poller.register(self.side.socket, zmq.POLLIN)
        # whole milliseconds, rounded up: pyzmq truncates, and a 0 ms poll would spin
        return bool(self._poller.poll(max(0, math.ceil(timeout_s * 1000.0))))

    def rep_anchor(self, fb: Feedback) -> tuple[float, int] | None:
        """The anchor of ``fb``'s repetition while it is under way (None: between repetitions)."""
        return self.anchors.anchor(fb)

    def _serves_shown(self, msg) -> bool:
        """Whether an engine status is the one to show: from the engine serving the performer on
        screen (several engines each report their own performers), or the first seen."""
        listed = msg.body.get("performers")
        if isinstance(listed, dict) and self.performer in listed:
            self._engine_process = msg.name
        return msg.name == (self._engine_process or msg.name)

    def expert_spec(self) -> str | None:
        """The expert the engine compares this performer with (from its status), if known yet."""
        return _engine_experts(self.engine_status).get(self.performer or "")

    def connection_state(self, now: float) -> str:
        """'' when feedback is fresh, else a sentence saying why the picture is not moving."""
        if self.last_fb_wall is not None and now - self.last_fb_wall < STALE_S:
            return ""
        status_fresh = self.last_status_wall is not None and now - self.last_status_wall < 3.0
        if self.last_fb_wall is None:
            if status_fresh:
                return "engine running, waiting for learner frames (is a driver running?)"
            return f"waiting for data on {self.endpoint} (is 'coach-live engine' running?)"
        if status_fresh:
            return f"no feedback for {now - self.last_fb_wall:.0f} s: the learner stream stopped"
        return f"engine not running (nothing from it for {now - self.last_fb_wall:.0f} s)"

    def fill(self, info: HudInfo) -> None:
        now = time.monotonic()
        info.mode = "live"
        info.connection = self.connection_state(now)
        st = self.engine_status
        info.dropped = int(sum(st.get(k, 0) or 0 for k in ("lost", "dropped")))  # the engine's dropped includes late
        info.skipped = self.skipped
        info.last_rep = self.last_rep
        info.rep_scores = list(self.rep_scores)
        info.latency_ms = float(self.latencies_ms[-1]) if self.latencies_ms else float("nan")
        if self.control is not None:
            note = self.control.notice(now)
            if note or info.notice == self._control_notice:  # ours, or gone: a screenshot's stays
                info.notice = note
            self._control_notice = note

    def send_control(self, command: dict) -> None:
        if self.control is not None:
            self.control.send(command)

    def close(self) -> None:
        if self.control is not None:
            self.control.close()
        self.feedback.close()
        self.side.close()
