"""The engine process: frames in over ZeroMQ, one Comparator per performer, feedback out.

Sockets (endpoints from flags or the session config):

- frames: SUB on ``frame/``, ``hello/`` and ``status/drive-`` (bound by default; drivers connect),
- output: PUB of ``feedback/<id>``, ``event/<id>``, ``status/engine`` (``status/engine-<name>``
  for one of several engines) and ``command/<id>``
  (bound by default); it also republishes every frame/hello/end and driver status it received,
  so a recorder connected here has the whole session in one place, and a viewer or tap sees the
  drivers' health,
- control: REP, JSON requests ``{"cmd": ..., ...}`` answered ``{"ok": true, ...}`` or
  ``{"ok": false, "error": "..."}`` (see :meth:`EngineProcess.control`).

Never blocks on a consumer (publishers drop at the high-water mark), never crashes on input:
undecodable messages, late (reordered) frames and comparator errors are counted, reported in
``status/engine`` once a second, and dropped.  An end-of-stream message on ``frame/<id>``
flushes that performer's comparator (``finish()``), forwards an end on ``feedback/<id>`` and
starts the performer afresh, so a replayed file gives exactly the offline comparison.

Several engines (a team; the session config's ``[[engines]]``): an engine given ``serves``
subscribes to exactly those performers' frames and hellos, so behind a broker each frame reaches
the one engine serving its performer; it publishes its status as ``status/engine-<name>``
(``name``), refuses (counted) any other performer and answers control requests for its own only.

Peers are not trusted to behave (:mod:`.limits`): at most ``limits.max_performers`` performer
ids are served (the rest are refused and counted); a frame whose ``time_s`` goes back (a device
clock reset, a looping simulator) or jumps forward past ``limits.max_time_gap_s`` ends that
performer's stream segment as an end-of-stream message would, and starts the next one with it;
a hello with a new ``session`` (a restarted driver, numbering from 0 again) does the same and
also forgets the sequence position.  Control requests are size- and depth-checked JSON.

Rigid placement per performer (docs/placement.md): an inertial suit pins the pelvis and does not
know where the body is in the room, so a placement fitted to its frames would turn the learner's
travel into false arrows (about 14 cm on a drop jump).  A performer whose stream starts with a
frame of source ``"inertial"`` therefore gets ``placement="per_frame"`` when the engine config
says ``"repetition"`` (its default) or ``"once"``; ``placements`` (from ``[performers.<id>]
placement`` in the session config) pins a performer's placement whatever its source.  The choice is in each performer's status summary
and, once, in ``notices`` of the next ``status/engine``.

Stale feedback (docs/protocol.md, *Limits*): an output whose learner frame was captured more than
``stale_after_s`` (:data:`STALE_AFTER_S`) before it would be published (on the engine's clock:
a driver on another host stamps ``capture_ns`` on its own monotonic clock, so each performer's
capture stamps are shifted by the least receive − capture seen) describes a pose the athlete
left long ago, so it is dropped and counted (``stale``); its events still go out.  This
is what happens to most of the normaliser's calibration window, which a new comparator releases
in one burst once it has seen ``calibration_s`` of frames.  That first release of each stream
segment is the warm-up: its oldest age is reported per performer (``warmup_ms``) and kept out of
``latency_p50_ms``/``latency_p99_ms``, which describe the steady state only.

Driver commands (``reset_heading``, ``recalibrate``): the engine's control socket is the one place
an operator asks a driver for something.  The engine checks the request, then publishes it as
``command/<id>`` on its output socket, to which the driver processes subscribe; it answers at
once (forwarded, and whether a driver of that performer is subscribed), and the driver's outcome
appears in its own status, which the engine relays.  A recalibration also restarts that
performer's comparator (its calibration window: the learner's size and placement), because the
joint centres change with the body's calibration; the driver marks the point itself, with an
``end`` in its frame stream right where the new calibration begins, so no frame of the old
calibration reaches the new window (restarting when the request is forwarded would race the
frames still on their way, and would restart a performer whose driver never recalibrated).

``load_expert`` reads only what the operator allowed: a stored expert by name
(:func:`~coach_live.engine.expert.experts_dir`), an expert the engine was started with, or a
file inside one of ``expert_dirs`` (``--expert-dir``, ``[engine] expert_dirs``).  Anything else
gets one answer, :data:`NOT_ALLOWED`, whether or not the file exists, so the control socket does
not tell which paths exist on the engine's machine.

Capturing an expert live (``capture_expert``, docs/protocol.md): each performer's current stream
segment is kept as a :class:`~coach_live.engine.capture.Take`, its raw frames as they arrived
(before normalisation and placement) in a preallocated ring of ``capture_s`` seconds (default
:data:`~coach_live.engine.capture.CAPTURE_S`, 120 s, at most 600 s; 7.7 MB per performer at
120 Hz with 21 joints, 15 MB at 240 Hz, never more than 64 MB: a stream of many joints gets
fewer frames, the ``capture_frames_held`` of its status: :class:`~coach_live.engine.capture.FrameRing`)
and the repetition events its comparator published.  The buffer is kept apart from the
comparison: a fault there is counted (``capture_errors``) and the feedback goes on.  Status
carries the engine's ``settings`` (its EngineConfig), so that ``coach-live expert add
--from-session`` builds a recorded repetition as this engine would have.  The command cuts a completed repetition (or a marked span)
with :func:`~coach_live.engine.capture.cut_expert`, the function ``coach-live expert add
--from-session`` uses on a recording, stores it like ``coach-live expert add`` and can load it for
other performers through the ``load_expert`` path.  The cut and the build run on the engine's
thread (tens of milliseconds for a few seconds of frames); frames wait in the socket meanwhile.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import zmq

from .. import wire
from ..engine.capture import CAPTURE_S, Take, check_capture_seconds, cut_expert, ring_capacity
from ..engine.comparator import Comparator
from ..engine.config import EngineConfig
from ..engine.events import event_weights
from ..engine.expert import Expert, check_name, resolve_expert, store, stored_path
from ..engine.warmup import warm_up
from ..errors import CoachLiveError, DecodeError
from ..inertial.body import SEGMENTS
from ..model import GROUP_LEVELS, JOINTS, Feedback, Frame
from .bus import CONTROL_ENDPOINT, FEEDBACK_ENDPOINT, FRAMES_ENDPOINT, Publisher, Subscriber, open_socket
from .limits import CLOCK_RESET, TIME_JUMP, EngineLimits, StreamTime
from .security import CurveKeys
from .stats import LatencyWindow, RateMeter, SequenceTracker

_BATCH = 256  # frames handled before the control socket is looked at again
#: ``ZMQ_EVENTS`` and ``POLLIN`` as plain ints: pyzmq's enum members make each readiness test
#: an ``IntFlag`` operation in Python (3.5 µs against 2.6 with ints on the 2-core VM)
_EVENTS, _POLLIN = int(zmq.EVENTS), int(zmq.POLLIN)
#: Largest control request read (JSON); a longer one is answered with an error.
CONTROL_MAX_BYTES = 64 * 1024
#: ZeroMQ drops a peer that sends a single message longer than this (memory stays bounded even
#: before the codec's own checks, which count what is longer than ``wire.MAX_MESSAGE_BYTES``).
_SOCKET_MAX_BYTES = 4 * wire.MAX_MESSAGE_BYTES
#: Default age (capture → publish) beyond which an output is stale: dropped and counted.  A
#: quarter second is several movement phases of a jump; a cue that late misleads more than it helps.
STALE_AFTER_S = 0.25
#: The one answer to a ``load_expert`` the engine may not (or cannot) serve.
NOT_ALLOWED = ("expert {spec!r} is not a stored expert nor a file in an allowed folder; store it "
               "with 'coach-live expert add FILE --name NAME', or start the engine with "
               "--expert-dir FOLDER ([engine] expert_dirs in the session config)")
#: Driver status topics, relayed to the output (a driver's command outcomes are in its status).
DRIVER_STATUS = "status/drive-"


@dataclass
class _Performer:
    """One athlete's comparator and counters."""

    pid: str
    expert: str
    time: StreamTime
    take: Take                #: the current segment's raw frames and repetition events (capture_expert)
    comparator: Comparator | None = None
    seq: SequenceTracker = field(default_factory=SequenceTracker)
    hello: dict = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)
    frames: int = 0
    feedback: int = 0
    errors: int = 0
    streams: int = 0
    clock_resets: int = 0     #: segments ended because time_s went back
    time_jumps: int = 0       #: segments ended because time_s jumped forward past the limit
    driver_restarts: int = 0  #: hellos with a new driver session
    capture_errors: int = 0   #: frames the capture buffer could not keep (their feedback still went out)
    placement: str = ""       #: rigid placement of the current (or last) comparator
    noted: str = ""           #: the placement choice last announced in status
    stale: int = 0            #: outputs dropped because their frame was older than stale_after_s
    warmup_ms: float | None = None  #: oldest output age in the current segment's first release
    warm: bool = False        #: the current comparator has released its first outputs
    #: least (engine receive time − capture_ns) seen: the sender's clock on the engine's (another
    #: host's monotonic clock has another origin), so a frame's age is measured on one clock
    clock_offset_ns: int | None = None

    def summary(self) -> dict:
        return {"expert": self.expert, "frames": self.frames, "feedback": self.feedback,
                "lost": self.seq.lost, "late": self.seq.late, "seq_jumps": self.seq.jumps,
                "errors": self.errors, "streams_ended": self.streams, "clock_resets": self.clock_resets,
                "time_jumps": self.time_jumps, "driver_restarts": self.driver_restarts,
                "placement": self.placement, "stale": self.stale, "warmup_ms": self.warmup_ms,
                # what the capture buffer holds: frames asked for, and at most (its byte cap)
                "capture_frames": self.take.frames.capacity, "capture_frames_held": self.take.frames.frames_held_max,
                "capture_errors": self.capture_errors}


class EngineProcess:
    """The engine's sockets and state; :meth:`run` serves until its stop event is set."""

    def __init__(self, expert: str | None = None, *, performers: dict[str, str] | None = None,
                 config: EngineConfig | None = None, frames: str = FRAMES_ENDPOINT,
                 feedback: str = FEEDBACK_ENDPOINT, control: str = CONTROL_ENDPOINT,
                 frames_bind: bool = True, feedback_bind: bool = True,
                 server_keys: CurveKeys | None = None, client_keys: CurveKeys | None = None,
                 mirror_frames: bool = True, status_period_s: float = 1.0,
                 placements: Mapping[str, str] | None = None, limits: EngineLimits | None = None,
                 expert_dirs: Sequence[str | Path] = (), stale_after_s: float | None = STALE_AFTER_S,
                 capture_s: float = CAPTURE_S, name: str = wire.ENGINE_PROCESS,
                 serves: Sequence[str] | None = None) -> None:
        #: ``status/<process>``: "engine", or "engine-<name>" for one of several engines
        self.process = wire.engine_process(name)
        #: the performers this engine serves (None: every one that streams to it)
        self.serves = None if serves is None else frozenset(serves)
        self.default_expert = expert
        self.capture_s = check_capture_seconds(capture_s)
        #: folders ``load_expert`` may read files from (resolved: a symlink out of one is refused)
        self.expert_dirs = tuple(Path(d).resolve() for d in expert_dirs)
        if stale_after_s is not None and not 0 < stale_after_s < math.inf:
            raise CoachLiveError(f"stale limit {stale_after_s!r} s is invalid; use a positive number "
                                 "of seconds (e.g. 0.25), or none to publish every output")
        self._stale_ns = None if stale_after_s is None else int(stale_after_s * 1e9)
        self.mapping = dict(performers or {})
        self.limits = limits or EngineLimits()
        if len(self.mapping) > self.limits.max_performers:
            raise CoachLiveError(f"the session config maps {len(self.mapping)} performers, more than "
                                 f"max_performers = {self.limits.max_performers}; raise it in [engine.limits]")
        self.config = config
        self.placements = dict(placements or {})
        for placement in self.placements.values():
            EngineConfig(placement=placement)  # a bad value fails now, naming the valid ones
        self.notices: list[str] = []  # one-time messages for the next status/engine
        self._experts: dict[str, Expert] = {}
        for spec in {s for s in (expert, *self.mapping.values()) if s}:
            self._expert(spec)  # a bad name fails now, with the store's message, not mid-session
        if not self._experts:
            raise CoachLiveError("the engine needs an expert: pass --expert NAME|FILE or map "
                                 "performers to experts in the session config ([performers.<id>])")
        def keys_for(bind: bool) -> CurveKeys | None:
            return server_keys if bind else client_keys
        self.sub = Subscriber(frames, _subscriptions(self.serves), bind=frames_bind,
                              keys=keys_for(frames_bind), hwm=100_000, max_message_bytes=_SOCKET_MAX_BYTES)
        self.pub = Publisher(feedback, bind=feedback_bind, keys=keys_for(feedback_bind), hwm=10_000)
        self.rep = open_socket(zmq.REP, control, bind=True, keys=server_keys,
                               options=[(zmq.LINGER, 0), (zmq.MAXMSGSIZE, _SOCKET_MAX_BYTES)])
        self.mirror = mirror_frames
        self.status_period_s = status_period_s
        self.performers: dict[str, _Performer] = {}
        self.settings: dict[str, Any] = {}
        self.latency = LatencyWindow()
        self.frame_rate, self.feedback_rate = RateMeter(), RateMeter()
        self.malformed = 0
        self.unassigned = 0
        self.refused = 0  #: messages for performers beyond limits.max_performers
        self.control_errors = 0
        self.last_error = ""
        self._command_seq: dict[str, int] = {}  #: per performer: the last command/<id> sequence number
        self._started = time.monotonic()
        self._commands: dict[str, Callable[[dict], dict]] = {
            "stats": lambda req: {"stats": self.stats()},
            "hello": self._cmd_hello,
            "load_expert": self._cmd_load_expert,
            "set_sensitivity": lambda req: self._cmd_set(req, "sensitivity", float),
            "set_level": lambda req: self._cmd_set(req, "level", str),
            "set_tolerance": lambda req: self._cmd_set(req, "tolerance", float),
            "set_event_weights": lambda req: self._cmd_set(req, "event_weights", _weight_table),
            "set_extremum_threshold": lambda req: self._cmd_set(req, "extremum_threshold_s", float),
            "set_joint": self._cmd_set_joint,
            "reset_repetition": self._cmd_reset_repetition,
            "capture_expert": self._cmd_capture_expert,
            "reset_heading": lambda req: self._cmd_driver(req, "reset_heading"),
            "recalibrate": lambda req: self._cmd_driver(req, "recalibrate"),
        }

    def endpoints(self) -> dict[str, str]:
        """The endpoints in use (real ports when bound to port 0)."""
        return {"frames": self.sub.endpoint, "feedback": self.pub.endpoint,
                "control": self.rep.getsockopt_string(zmq.LAST_ENDPOINT)}

    # ------------------------------------------------------------------ experts and comparators

    def _expert(self, spec: str, source: str | Path | None = None) -> Expert:
        """The expert ``spec`` names, loaded (from ``source`` when given) and warmed up once."""
        if spec not in self._experts:
            expert = resolve_expert(source or spec)
            warm_up(expert, self.config)  # compiled kernels ready before this expert's first live frame
            self._experts[spec] = expert
        return self._experts[spec]

    def _performer(self, pid: str) -> _Performer | None:
        """The performer ``pid``, created on first use; None (counted, in ``last_error``) when it
        has no expert or would exceed ``limits.max_performers``."""
        perf = self.performers.get(pid)
        if perf is None:
            if self.serves is not None and pid not in self.serves:
                self.refused += 1
                self.last_error = (f"performer '{pid}' is not served by {self.process} (it serves "
                                   f"{', '.join(sorted(self.serves))}; [[engines]] in the session config)")
                return None
            spec = self.mapping.get(pid, self.default_expert)
            if spec is None:
                self.unassigned += 1
                self.last_error = (f"no expert for performer '{pid}'; map it in the session config "
                                   f"([performers.{pid}] expert = ...) or pass --expert")
                return None
            # the session config's performers always have their place (the config is bounded by
            # the same limit): a flood of other ids cannot lock them out
            unmapped = sum(1 for p in self.performers if p not in self.mapping)
            if pid not in self.mapping and unmapped + len(self.mapping) >= self.limits.max_performers:
                self.refused += 1
                self.last_error = self._refusal(pid)
                return None
            perf = self.performers[pid] = _Performer(pid, spec, StreamTime(
                self.limits.clock_back_tolerance_s, self.limits.max_time_gap_s), Take(ring_capacity(self.capture_s)))
        return perf

    def _refusal(self, pid: str) -> str:
        return (f"performer '{pid}' refused: the engine already serves max_performers = "
                f"{self.limits.max_performers} ([engine.limits] in the session config)")

    def _placement(self, perf: _Performer, first: Frame) -> tuple[str, str]:
        """The rigid placement for a performer whose stream starts with ``first``, and why."""
        configured = (self.config or EngineConfig()).placement
        if perf.pid in self.placements:
            return self.placements[perf.pid], "set for this performer in the session config"
        if first.source == "inertial" and configured in ("repetition", "once"):
            return "per_frame", ("inertial source: the suit does not measure where the body is in "
                                 "the room, so every frame is placed on the expert")
        return configured, "engine config"

    def _comparator(self, perf: _Performer, first: Frame) -> Comparator:
        if perf.comparator is None:
            placement, why = self._placement(perf, first)
            config = self.config
            if placement != (config or EngineConfig()).placement:
                config = dataclasses.replace(config or EngineConfig(), placement=placement)
            comp = Comparator(self._expert(perf.expert), config=config)
            for key, value in {**self.settings, **perf.settings}.items():
                _apply(comp, key, value)
            perf.comparator, perf.placement, perf.warm = comp, placement, False
            note = f"performer '{perf.pid}' ({first.source}): placement {placement} ({why})"
            if note != perf.noted:  # once per performer, again only if the choice changes
                perf.noted = note
                self.notices.append(note)
        return perf.comparator

    def _restart(self, perf: _Performer) -> None:
        """Forget a performer's comparator and sequence position, closing its feedback stream."""
        self._new_segment(perf)
        perf.seq.reset()
        perf.time.reset()
        perf.clock_offset_ns = None

    def _new_segment(self, perf: _Performer) -> None:
        """Close the performer's feedback stream; its next frame starts a new comparator."""
        if perf.comparator is not None:
            self.pub.send_end(perf.pid, "feedback")
        perf.comparator = None

    def _finish(self, perf: _Performer) -> None:
        """Flush the performer's comparator (its stream ended), publishing what it still held."""
        if perf.comparator is None:
            return
        try:
            self._publish(perf, perf.comparator.finish())
        except Exception as exc:  # noqa: BLE001 - a comparator bug must not stop the engine
            self._error(perf, exc)
        perf.streams += 1

    # ------------------------------------------------------------------ frames

    def _error(self, perf: _Performer, exc: Exception) -> None:
        """Count a comparator failure against ``perf`` and keep its message for status."""
        perf.errors += 1
        self.last_error = f"{type(exc).__name__}: {exc}" if not isinstance(exc, CoachLiveError) else str(exc)

    def _publish(self, perf: _Performer, outputs: list[Feedback]) -> None:
        """Publish ``outputs`` but the stale ones (counted, see :data:`STALE_AFTER_S`).  Latency is
        each published output's age once sent (then − its ``capture_ns``, as a viewer measures
        it); the segment's first release is the warm-up, kept out of the steady-state window.
        Each output is judged stale at its own turn in the loop, not at the loop's start: one
        counted in the latency was at most the limit old when judged, however long the release
        (or a preempted engine) took before it."""
        if not outputs:
            return
        start = time.monotonic_ns()
        warmup, perf.warm = not perf.warm, True
        limit, sent, ages = self._stale_ns, 0, []
        offset = perf.clock_offset_ns or 0
        for fb in outputs:
            if limit is not None and fb.capture_ns > 0 and time.monotonic_ns() - fb.capture_ns - offset > limit:
                perf.stale += 1
            else:
                self.pub.send_raw(wire.encode_feedback(fb))
                sent += 1
                if fb.capture_ns > 0:
                    ages.append(time.monotonic_ns() - fb.capture_ns)
            for ev in fb.events:  # a repetition's start, end and score are news however late
                self.pub.send_event(ev)
                perf.take.note(ev)
        perf.feedback += sent
        self.feedback_rate.tick(sent)
        if warmup:
            oldest = min((fb.capture_ns for fb in outputs if fb.capture_ns > 0), default=0)
            perf.warmup_ms = round((start - oldest) / 1e6, 3) if oldest else None
            return
        for age in ages:
            self.latency.add(age)

    def handle(self, data: bytes) -> None:
        """Process one received message (public so tests and benchmarks can drive it directly)."""
        try:
            msg = wire.decode(data)
        except DecodeError as exc:
            self.malformed += 1
            self.last_error = str(exc)
            return
        if msg.kind == "status" and msg.topic.startswith(DRIVER_STATUS):
            # a driver's health and command outcomes, for viewers, taps, recorders: relayed for the
            # performers this engine serves only, so a flood of made-up names is not amplified
            performer = msg.body.get("performer") if isinstance(msg.body, dict) else None
            if isinstance(performer, str) and performer in self.performers:
                if self.mirror:
                    self.pub.send_raw(data)
            else:
                self.refused += 1
            return
        if msg.kind not in ("frame", "end", "hello"):
            self.malformed += 1
            self.last_error = (f"unexpected {msg.kind} message on '{msg.topic}' at the frame socket; only "
                               "drivers and replay (frame/, hello/) may publish there: point other "
                               "publishers at another endpoint")
            return
        perf = self._performer(msg.name)
        if perf is None:
            # counted by _performer; one without an expert is still mirrored (a recorder records
            # the whole session), a refused one is not (a flood of ids is not amplified)
            if self.mirror and self.mapping.get(msg.name, self.default_expert) is None:
                self.pub.send_raw(data)
            return
        if msg.kind == "frame":
            self._frame(perf, msg)
            if self.mirror:  # after the feedback it caused: the verdict does not wait for the copy
                self.pub.send_raw(data)
            return
        if self.mirror:
            self.pub.send_raw(data)
        if msg.kind == "hello":
            self._hello(perf, msg.body)
        elif msg.kind == "end":
            self._finish(perf)
            self._restart(perf)

    def _hello(self, perf: _Performer, hello: dict) -> None:
        """Keep a stream's hello; one from another driver session (a restarted driver) ends the
        old stream and forgets its sequence position, so frames numbered from 0 again are served."""
        session, before = hello.get("session"), perf.hello.get("session")
        perf.hello = hello
        # the first hello may come after frames (it was lost, or the engine started after the
        # driver: hellos repeat with the driver's status); only a different session is a restart
        if session is not None and before is not None and session != before and perf.seq.last is not None:
            perf.driver_restarts += 1
            self._finish(perf)
            self._restart(perf)

    def _frame(self, perf: _Performer, msg: wire.Message) -> None:
        self.frame_rate.tick()
        if not perf.seq.observe(msg.seq):
            return  # late, duplicate or implausible: counted in perf.seq.late / perf.seq.jumps
        if msg.capture_ns > 0:
            offset = time.monotonic_ns() - msg.capture_ns
            if perf.clock_offset_ns is None or offset < perf.clock_offset_ns:
                perf.clock_offset_ns = offset
        verdict = perf.time.observe(msg.body.time_s)
        if verdict is not None:  # the device clock restarted or time jumped: a new segment
            setattr(perf, verdict, getattr(perf, verdict) + 1)
            self._finish(perf)
            self._new_segment(perf)
        perf.frames += 1
        try:  # the capture buffer on its own: a fault there costs a capture, never the feedback
            if perf.comparator is None:  # a new segment: the take starts again with it
                perf.take.begin(ring_capacity(self.capture_s, perf.hello.get("rate_hz")))
            perf.take.frames.push(msg.body)
        except Exception as exc:  # noqa: BLE001 - counted and reported, the session goes on
            perf.capture_errors += 1
            self.last_error = f"capture buffer of performer '{perf.pid}': {type(exc).__name__}: {exc}"
        try:
            outputs = self._comparator(perf, msg.body).update(msg.body)
        except Exception as exc:  # noqa: BLE001 - counted and reported, the session goes on
            self._error(perf, exc)
            return
        self._publish(perf, outputs)

    # ------------------------------------------------------------------ control

    def control(self, request: dict) -> dict:
        """Answer one control request.  Commands:

        ``stats``; ``hello`` (joint names and units per performer); ``load_expert`` {expert,
        performer?}; ``set_sensitivity`` {value (m), performer?}; ``set_level`` {value:
        joint|segment|limb, performer?}; ``set_tolerance`` {value, performer?};
        ``set_event_weights`` {value: 4×4 type weights, rows/columns V, P, S, E, performer?};
        ``set_extremum_threshold`` {value (s), performer?}; ``set_joint`` {joint, enabled,
        performer?}; ``reset_repetition`` {performer?}; ``reset_heading`` {segments?,
        performer?} and ``recalibrate`` {performer?}, forwarded to the performers' drivers;
        ``capture_expert`` {performer, name, rep? | start_s, end_s, overwrite?, load?}.
        """
        cmd = request.get("cmd") if isinstance(request, dict) else None
        handler = self._commands.get(cmd) if isinstance(cmd, str) else None
        if handler is None:
            return {"ok": False, "error": f"unknown command {cmd!r}; use one of "
                                          f"{', '.join(sorted(self._commands))}"}
        try:
            return {"ok": True, **handler(request)}
        except (CoachLiveError, ValueError, TypeError, KeyError, ArithmeticError) as exc:
            # ArithmeticError: float() of an integer too large for a float (OverflowError)
            return {"ok": False, "error": str(exc)}

    def _targets(self, req: dict) -> list[_Performer]:
        pid = req.get("performer")
        if pid is None:
            return list(self.performers.values())
        perf = self._performer(str(pid))
        if perf is None and self.serves is not None and str(pid) not in self.serves:
            raise CoachLiveError(self.last_error)
        if perf is None and self.mapping.get(str(pid), self.default_expert) is not None:
            raise CoachLiveError(self._refusal(str(pid)))
        if perf is None:
            raise CoachLiveError(f"unknown performer '{pid}' and no default expert; load one for it "
                                 f"first ({{\"cmd\": \"load_expert\", \"expert\": NAME, \"performer\": \"{pid}\"}}) "
                                 "or start the engine with --expert")
        return [perf]

    def _cmd_hello(self, req: dict) -> dict:
        return {"performers": {p.pid: {"joints": p.hello.get("joints", list(self._expert(p.expert).joints)),
                                       "units": p.hello.get("units", "m"), "expert": p.expert,
                                       "expert_joints": list(self._expert(p.expert).joints)}
                               for p in self.performers.values()}}

    def _allowed_source(self, spec: str) -> str | Path:
        """What ``load_expert`` may read for ``spec``: an expert already loaded (the operator's
        start-up choice), a stored expert's file, or a file inside ``expert_dirs``; else
        :data:`NOT_ALLOWED`, the same for a file that exists and one that does not."""
        if spec in self._experts:
            return spec
        try:
            stored = stored_path(check_name(spec))
            if stored.is_file():
                return stored
        except CoachLiveError:  # not a valid name: perhaps a file
            pass
        try:
            path = Path(spec).resolve()  # symlinks and '..' resolved before the folder check
            if path.is_file() and any(path.is_relative_to(d) for d in self.expert_dirs):
                return path
        except (OSError, ValueError, RuntimeError):  # a NUL byte, a symlink loop, an unreadable folder
            pass
        raise CoachLiveError(NOT_ALLOWED.format(spec=spec))

    def _cmd_load_expert(self, req: dict) -> dict:
        spec = req["expert"]
        if not isinstance(spec, str):
            raise CoachLiveError(f"'expert' must be a string (a stored expert's name or a file), not {spec!r}")
        expert = self._expert(spec, self._allowed_source(spec))
        pid = req.get("performer")
        if pid is not None and str(pid) not in self.performers and len(self.performers) >= self.limits.max_performers:
            raise CoachLiveError(self._refusal(str(pid)))
        if pid is None:
            self.default_expert = spec
            self.mapping = {k: spec for k in self.mapping}
        else:
            self.mapping[str(pid)] = spec
        for perf in self._targets(req):
            perf.expert = spec
            self._restart(perf)
        return {"expert": expert.name, "joints": list(expert.joints)}

    def _store(self, req: dict, key: str, value: Any) -> None:
        if req.get("performer") is None:
            self.settings[key] = value
        for perf in self._targets(req):
            if req.get("performer") is not None:
                perf.settings[key] = value
            if perf.comparator is not None:
                _apply(perf.comparator, key, value)

    def _cmd_set(self, req: dict, key: str, cast: Callable[[Any], Any]) -> dict:
        value = cast(req["value"])
        if key == "level" and value not in GROUP_LEVELS:
            raise ValueError(f"level {value!r} is unknown; use one of {', '.join(GROUP_LEVELS)}")
        if key == "sensitivity" and not 0 <= value < math.inf:
            raise ValueError(f"sensitivity {value!r} m is invalid; use zero or more metres")
        if key == "tolerance" and not 0 < value < math.inf:
            raise ValueError(f"tolerance {value!r} is invalid; use a positive number (e.g. 0.15)")
        if key == "extremum_threshold_s" and not 0 < value < math.inf:
            raise ValueError(f"extremum threshold {value!r} s is invalid; use a positive number of seconds (e.g. 0.05)")
        self._store(req, key, value)
        return {key: value}

    def _cmd_set_joint(self, req: dict) -> dict:
        joint, enabled = str(req["joint"]), bool(req["enabled"])
        if joint not in JOINTS:
            raise ValueError(f"joint {joint!r} is unknown; use one of {', '.join(JOINTS)}")
        self._store(req, f"joint:{joint}", enabled)
        return {"joint": joint, "enabled": enabled}

    def _cmd_reset_repetition(self, req: dict) -> dict:
        done = []
        for perf in self._targets(req):
            if perf.comparator is not None:
                perf.comparator.reset_repetition()
                done.append(perf.pid)
        return {"reset": done}

    def _cmd_capture_expert(self, req: dict) -> dict:
        """Store repetition ``rep`` (-1, the default: the last completed) of ``performer``'s
        current segment, or its span ``start_s``..``end_s`` (s, on the feedback's clock), as
        stored expert ``name`` (``overwrite`` replaces one); ``load`` (performer ids, or "all")
        then loads it as ``load_expert`` does: those performers restart with it."""
        pid, name = req.get("performer"), check_name(req.get("name"))
        perf = self.performers.get(pid) if isinstance(pid, str) else None
        if perf is None:
            raise CoachLiveError(f"no performer {pid!r} streams to this engine; name one of "
                                 f"{', '.join(self.performers) or 'none yet'} as 'performer'")
        overwrite, load = req.get("overwrite", False), req.get("load", [])
        if not isinstance(overwrite, bool):
            raise ValueError(f"'overwrite' must be true or false, not {overwrite!r:.40}")
        if load != "all" and not (isinstance(load, list) and all(isinstance(p, str) for p in load)):
            raise ValueError(f"'load' must be a list of performer ids or \"all\", not {load!r:.60}")
        unknown = [p for p in (load if isinstance(load, list) else []) if p not in self.performers
                   and p not in self.mapping]
        if unknown:
            raise CoachLiveError(f"cannot load the new expert for {', '.join(map(repr, unknown))}: no such performer "
                                 f"streams or is in the session config; known: "
                                 f"{', '.join(dict.fromkeys([*self.performers, *self.mapping])) or 'none'}")
        if not overwrite and stored_path(name).exists():
            raise CoachLiveError(f"an expert named '{name}' already exists; choose another name or send "
                                 '"overwrite": true')
        span = None
        if "start_s" in req or "end_s" in req:
            if not ("start_s" in req and "end_s" in req):
                raise ValueError("a marked span needs both start_s and end_s (s, as the feedback's time_s)")
            span = (float(req["start_s"]), float(req["end_s"]))
        rep = req.get("rep", -1)
        if not isinstance(rep, int) or isinstance(rep, bool) or rep < -1:
            raise ValueError(f"'rep' must be a repetition id (0, 1, ...) or -1 for the last, not {rep!r:.40}")
        cut = cut_expert(perf.take, name, rep=rep, span=span, config=self.config,
                         source=f"live capture of performer '{pid}'", streaming=perf.comparator is not None)
        path = store(cut.expert, overwrite=overwrite)
        self._experts.pop(name, None)  # an expert it replaces is not served again
        if load == "all":
            self._cmd_load_expert({"expert": name})      # every performer, and the default for new ones
            load = list(self.performers)
        else:
            for target in load:
                self._cmd_load_expert({"expert": name, "performer": target})
        return {"expert": name, "path": str(path), "frames": cut.expert.source.n_frames,
                "rate_hz": cut.expert.rate_hz, "start_s": cut.start_s, "end_s": cut.end_s,
                "rep": cut.rep_id, "loaded": load}

    def _cmd_driver(self, req: dict, op: str) -> dict:
        """Forward driver command ``op`` (its arguments from ``req``) to the drivers of the target
        performers, as ``command/<id>`` on the output socket.

        The command is checked first (``wire.check_command``, segment names against the body
        model's); a performer whose driver said in its hello which ops it carries out, and not
        this one, is left out (an error when that leaves none).  The answer lists the performers
        ``forwarded`` to and those of them a driver ``listening`` for commands (subscribed to
        their ``command/<id>``): a command to a performer without one reaches nobody.
        """
        command = wire.check_command({**{k: v for k, v in req.items() if k not in ("cmd", "performer")}, "op": op})
        unknown = [s for s in command.get("segments", ()) if s not in SEGMENTS]
        if unknown:
            raise ValueError(f"unknown segment(s) {', '.join(map(repr, unknown))}; use one of {', '.join(SEGMENTS)}")
        pid = req.get("performer")
        if pid is not None and not isinstance(pid, str):
            raise ValueError(f"performer must be a performer id such as 'p1', not {pid!r:.40}")
        if pid is not None:
            wire.command_topic(pid)  # a name the topic can carry, before a performer is made for it
        targets = list(self.performers.values()) if pid is None else \
            [self.performers[pid]] if pid in self.performers else []
        if not targets:  # a driver command never makes a performer (a typo would linger as one)
            raise CoachLiveError(f"no performer {'streams' if pid is None else repr(pid) + ' streams'} to this "
                                 f"engine yet; start its driver first, then send {op}")
        unsupported = [p.pid for p in targets if not _supports(p.hello, op)]
        if len(unsupported) == len(targets):
            perf = targets[0]
            raise CoachLiveError(f"the driver of performer '{perf.pid}' ({perf.hello.get('source', 'unknown')} "
                                 f"source) does not support {op}; it supports "
                                 f"{', '.join(map(str, perf.hello['commands'])) or 'no commands'}")
        subscribed = self.pub.poll_subscriptions()
        forwarded = [p.pid for p in targets if p.pid not in unsupported]
        messages = [wire.encode_command(target, command, seq=self._command_seq.get(target, -1) + 1)
                    for target in forwarded]          # every topic checked before anything goes out
        for target, message in zip(forwarded, messages):
            self._command_seq[target] = self._command_seq.get(target, -1) + 1
            self.pub.send_raw(message)
        return {"op": op, "forwarded": forwarded, "unsupported": unsupported,
                "listening": [target for target in forwarded if wire.command_topic(target) in subscribed]}

    def _serve_control(self) -> None:
        parts = self.rep.recv_multipart()
        try:
            if len(parts) != 1:
                raise DecodeError(f"control request has {len(parts)} message parts, expected one")
            request = wire.load_json(parts[0], "control request", max_bytes=CONTROL_MAX_BYTES)
        except DecodeError as exc:
            self.control_errors += 1
            reply = {"ok": False, "error": f"{exc}; send one JSON object, e.g. " '{"cmd": "stats"}'}
        else:
            reply = self.control(request)
            if not reply["ok"]:
                self.control_errors += 1
        self.rep.send(json.dumps(reply, default=str).encode())

    # ------------------------------------------------------------------ status and loop

    def stats(self) -> dict:
        p50, p99 = self.latency.percentiles_ms()
        perfs = {p.pid: p.summary() for p in self.performers.values()}
        late = sum(p.seq.late for p in self.performers.values())
        jumps = sum(p.seq.jumps for p in self.performers.values())
        errors = sum(p.errors for p in self.performers.values())
        return {"process": self.process, "uptime_s": round(time.monotonic() - self._started, 3),
                "fps": round(self.frame_rate.rate, 2), "feedback_fps": round(self.feedback_rate.rate, 2),
                "latency_p50_ms": p50, "latency_p99_ms": p99,
                "frames": sum(p.frames for p in self.performers.values()),
                "feedback": sum(p.feedback for p in self.performers.values()),
                "lost": sum(p.seq.lost for p in self.performers.values()), "late": late,
                "seq_jumps": jumps,
                "dropped": late + jumps + errors + self.unassigned + self.refused + self.pub.dropped,
                "malformed": self.malformed, "errors": errors, "unassigned": self.unassigned,
                "refused": self.refused, "max_performers": self.limits.max_performers,
                "stale": sum(p.stale for p in self.performers.values()),
                "stale_after_ms": None if self._stale_ns is None else self._stale_ns / 1e6,
                **{key: sum(getattr(p, key) for p in self.performers.values())
                   for key in (CLOCK_RESET, TIME_JUMP, "driver_restarts")},
                "control_errors": self.control_errors, "last_error": self.last_error,
                # the settings experts are built with (capture_expert; expert add --from-session reads them)
                "settings": (self.config or EngineConfig()).to_dict(),
                "performers": perfs}

    def run(self, stop: threading.Event) -> None:
        """Serve frames and control until ``stop`` is set; status every ``status_period_s``.

        Each wake-up drains every frame already queued (up to ``_BATCH``, so control requests are
        still answered under overload) before it looks at control and status: the engine never
        lets a queue build while it publishes status.  Readiness is read from ``ZMQ_EVENTS``
        instead of catching ``zmq.Again`` after the last message (an exception per wake-up).
        """
        frames, rep = self.sub.socket, self.rep
        poller = zmq.Poller()
        poller.register(frames, zmq.POLLIN)
        poller.register(rep, zmq.POLLIN)
        next_status = time.monotonic()
        # Start-up leaves ~75 000 long-lived objects (modules, experts); a full collection walks
        # them all (~50 ms on the 2-core VM), a latency spike of dozens of frames.  Frozen, they
        # are never scanned again; per-frame objects are acyclic and freed by reference counting.
        gc.collect()
        gc.freeze()
        try:
            while not stop.is_set():
                poller.poll(max(0, min(math.ceil((next_status - time.monotonic()) * 1000), 100)))
                for _ in range(_BATCH):
                    if not frames.get(_EVENTS) & _POLLIN:
                        break
                    self.handle(frames.recv(zmq.NOBLOCK))
                if rep.get(_EVENTS) & _POLLIN:
                    self._serve_control()
                if time.monotonic() >= next_status:
                    status = self.stats()
                    if self.notices:
                        status["notices"], self.notices = self.notices, []
                    self.pub.send_status(self.process, status)
                    next_status = time.monotonic() + self.status_period_s
        finally:
            self.close()

    def close(self) -> None:
        self.sub.close()
        self.pub.close(100)
        self.rep.close(0)


def _subscriptions(serves: frozenset[str] | None) -> list[str]:
    """The frame socket's topic prefixes: every stream, or exactly the served performers' (the
    NUL that ends a topic keeps ``frame/p1`` from matching ``frame/p10``), and driver status."""
    if serves is None:
        return ["frame/", "hello/", DRIVER_STATUS]
    return [*(f"{family}/{pid}\x00" for pid in sorted(serves) for family in ("frame", "hello")), DRIVER_STATUS]


def _apply(comp: Comparator, key: str, value: Any) -> None:
    """Apply one stored run-time setting to a comparator."""
    if key == "sensitivity":
        comp.set_sensitivity(value)
    elif key == "level":
        comp.set_level(value)
    elif key == "tolerance":
        comp.set_tolerance(value)
    elif key == "event_weights":
        comp.set_event_weights(value)
    elif key == "extremum_threshold_s":
        comp.set_extremum_threshold(value)
    elif key.startswith("joint:"):
        comp.set_joint_enabled(key[6:], value)
    else:
        raise ValueError(f"unknown engine setting {key!r}")


def _supports(hello: dict, op: str) -> bool:
    """Whether a performer's driver carries out ``op``, as far as its hello says: a hello that
    lists no ``commands`` (an older driver, a replay, none yet) is given the benefit of the doubt."""
    ops = hello.get("commands")
    return not isinstance(ops, list) or op in ops


def _weight_table(value: Any) -> list[list[float]]:
    """A ``set_event_weights`` value as a checked 4×4 table of plain floats (JSON in the reply)."""
    return event_weights(value).tolist()
