"""The Comparator: one learner's frames in, one :class:`~coach_live.model.Feedback` per output frame out.

It composes the stages in the order a frame travels:

1. ``Normalizer`` — the learner onto the expert's bone lengths (calibrated over the first
   ``calibration_s`` seconds, so the first outputs come after that window);
2. ``BSplineResampler`` — the canonical form at the expert's rate (output frame k), with the
   learner's raw leg length as one more channel (a calibrated stream's usual frame takes 1 and
   2 in one compiled call: ``_compiled_input``);
3. ``RepetitionPlacement`` (placement "repetition") — the body put where the expert's is,
   refitted at each repetition's start on its aligned frames, its path scaled to the
   expert's size (:mod:`.placement`);
4. ``RepetitionTracker`` — SPRING always armed, rest and start-pose cues; a new repetition
   (or, in continuous motion, a new attempt at the template) restarts 5 and 6;
5. ``OnlineAligner`` — incremental open-end DTW: the matched expert frame;
6. ``TemporalAnalyzer`` — tempo and fast/slow/ok per joint;
7. differences expert − learner, ``Aggregator`` arrows, directive text.

Between repetitions.  A stream begins between repetitions, and a repetition ends when the live
match reaches the expert's last frame (or the tracker starts the next one near that end, or
with the learner back in the start pose).  Until the learner is back at the expert's start
pose (see ``_back_at_start``), frames carry a ``cue`` ("0.8 m back and 0.3 m higher to the
start") with every arrow hidden, are compared with whichever of the expert's end and start
poses they are nearer (never with an expert frozen at its end while the learner moves on),
and read ``ok`` in time.  Back at the start pose the alignment restarts at the expert's start
and the placement is refitted.

Live and offline runs use this same object (offline compare streams a file through it), so
their outputs are identical.  The run-time controls change sensitivity, level, tolerance and
enabled joints between frames.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import fields
from typing import NamedTuple

import numpy as np

from ..jit import kernel
from ..model import ArrowSet, Feedback, Frame, RepetitionEvent
from ..normalize import Normalizer, normalize_one
from .aggregate import Aggregator
from .align import OnlineAligner
from .config import EngineConfig
from .directive import Directive
from .expert import Expert
from .placement import RepetitionPlacement, place_into
from .reps import RepetitionTracker, rep_score
from .spline import BSplineResampler, push_emit
from .temporal import TemporalAnalyzer


#: Expert frames a restarted alignment's first frame may match at least (the still lead-in, if
#: longer, is the range): a closest approach is seen a frame or two after it.
_START_SLACK = 3


class Segment(NamedTuple):
    """One alignment: from output ``frame`` on, its first frame matched to an expert frame in
    ``0..lead_in``."""

    frame: int
    lead_in: int


class Comparator:
    """Compare one performer's stream with ``expert``; see the module docstring for the stages."""

    def __init__(self, expert: Expert, config: EngineConfig | None = None) -> None:
        self.expert = expert
        self.config = cfg = config or EngineConfig()
        cfg.validate()
        self.joints = expert.joints
        j = len(self.joints)
        n = expert.n_frames
        self._expert_pos = np.nan_to_num(expert.positions)
        self._expert_vel = np.nan_to_num(expert.velocity)
        # each expert frame's pose and velocity, as the views a Feedback carries (made once, not per frame)
        self._expert_frames = list(zip(self._expert_pos, self._expert_vel))
        self.normalizer = Normalizer(expert.reference, calibration_s=cfg.calibration_s,
                                     placement=cfg.placement, retarget=cfg.retarget)
        self.spline = BSplineResampler(expert.rate_hz, 3 * j + 1)     # + the learner's leg length
        self._y, self._v = np.empty(3 * j + 1), np.empty(3 * j + 1, dtype=bool)   # its input (it copies)
        self._shaped = np.empty((j, 3))        # the compiled input step's normalised pose (_input_step)
        self._placed_ok = np.empty(j, dtype=bool)   # ... and its joints' validity
        self.placement = None if cfg.placement != "repetition" else RepetitionPlacement(
            self.joints, self._expert_pos, expert.size, fit_frames=round(cfg.placement_fit_s * expert.rate_hz))
        self.aligner = OnlineAligner(self._expert_pos, band=cfg.band, pattern=cfg.pattern, loss=cfg.loss,
                                     truncation_m=cfg.truncation_m, lag=cfg.lag,
                                     step_weights=cfg.step_weights)
        self.temporal = TemporalAnalyzer(self._expert_pos, expert.rate_hz, self.joints, profile=expert.profile,
                                         threshold_s=cfg.extremum_threshold_s, tolerance=cfg.tolerance,
                                         weights=np.array(cfg.event_weights), part_timing=cfg.part_timing,
                                         step_weights=cfg.step_weights)
        rep_w = None
        if cfg.rep_joints is not None:
            rep_w = np.array([1.0 if name in cfg.rep_joints else 0.0 for name in self.joints])
        self._all_joints = np.ones(j, dtype=bool)   # shared 'every joint valid' flags (never written)
        self._all_joints.flags.writeable = False
        self._no_joints = np.zeros(j, dtype=bool)   # ... and 'no joint valid'
        self._no_joints.flags.writeable = False
        # repetitions match poses less the root's (chest's) horizontal position: where in the room
        # a repetition happens does not matter, its vertical path (e.g. a jump) does
        self.reps = RepetitionTracker(self._expert_pos, expert.rate_hz, root=0,
                                      speed_mps=cfg.rest_speed_mps, rest_s=cfg.rest_s,
                                      accept_rms_m=cfg.rep_accept_rms_m, weights=rep_w,
                                      still_ratio=cfg.rep_still_ratio, near_ratio=cfg.rep_near_ratio)
        self.aggregator = Aggregator(self.joints, level=cfg.level, sensitivity_m=cfg.sensitivity_m,
                                     enabled=cfg.enabled)
        self.directive = Directive(self.joints)
        self._last = max(n - 1, 1)
        # the start pose a learner between repetitions goes back to, root's horizontal position apart
        self._start = min(max(expert.lead_in, 0), n - 1)
        self._start_rel = floor_relative(self._expert_pos[self._start])
        self._end_rel = floor_relative(self._expert_pos[n - 1])
        # the tracker may restart the alignment only once the match is this close to the expert's end
        self._end_zone = int(min(0.1 * n, 0.5 * expert.rate_hz)) + 2
        self._near_m = self.reps.near_m
        # an expert cut in mid-motion starts moving: its start pose counts only when passed its way
        start_speed = np.linalg.norm(self._expert_vel[self._start], axis=1).mean()
        self._start_moves = bool(start_speed >= cfg.rest_speed_mps)
        self._ones = np.ones(j)
        self._oks = np.zeros(j, dtype=np.int8)
        self.reset()

    # --- lifecycle ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the stream (a new performer session); run-time settings stay as they are."""
        for stage in (self.normalizer, self.spline, self.aligner, self.temporal, self.reps):
            stage.reset()
        if self.placement is not None:
            self.placement.reset()
        self.directive.reset()
        # before the first repetition and after each, until the learner is back at the start pose
        self._between = True
        self._between_frames = 0               # frames since the last repetition's end
        self._cue_rms = math.inf               # the last frame's RMS distance to the start pose
        # a stream's first repetition begins at the first closest approach to the start pose
        # (the learner has to begin somewhere); later ones once the tracker saw them begin
        self._cue_started = True
        self._was_rest = False                 # the tracker's rest flag of the last frame
        self._prev_placed: np.ndarray | None = None   # the last frame's placed pose
        self._segment_frames = 0               # learner frames since the alignment (re)started
        self._t_first: float | None = None
        # (k, seq, capture_ns, performer_id, time_s, pose, valid, size, placed pose, placement version)
        self._meta: deque = deque()
        self._events: list[RepetitionEvent] = []
        self._performer = "p1"
        self._last_time = 0.0
        self._flushed: list[Feedback] = []
        self._progress = 0.0
        self._rep_id = -1
        self._sq_sum, self._sq_n = 0.0, 0
        self.segments: list[Segment] = []          # one per alignment (re)start
        self.repetitions: list[RepetitionEvent] = []
        self._counts = {"frames_in": 0, "frames_out": 0, "bad_frames": 0}
        self._last_seq, self._last_capture = 0, 0

    def update(self, frame: Frame) -> list[Feedback]:
        """Consume one learner frame; return the feedback for the output frames it completes.

        A malformed frame (no joints, array shapes that do not match its joint names, no time) is counted
        in ``stats()['bad_frames']`` and dropped; it never raises.
        """
        self._counts["frames_in"] += 1
        if not _well_formed(frame):
            self._counts["bad_frames"] += 1
            return []
        self._performer = frame.performer_id
        out, self._flushed = self._flushed, []
        norm = self.normalizer
        norm_args = norm.compiled_args(frame)   # None: not calibrated, or not covered (not tried twice)
        if norm_args is not None:
            items = self._compiled_input(frame, norm_args)
            if items is not None:
                return out + self._resampled(items)
        # the stages one by one, as they would have run
        for nf, size in zip(norm.normalised(frame, norm_args), norm.sizes):
            out += self._resampled(self.spline.update(self._spline_item(nf, size)))
        return out

    def finish(self) -> list[Feedback]:
        """End of stream: flush the calibration buffer, the spline's last outputs and the lag."""
        out, self._flushed = self._flushed, []
        norm = self.normalizer
        for nf, size in zip(norm.finish(), norm.sizes):
            out += self._resampled(self.spline.update(self._spline_item(nf, size)))
        out += self._resampled(self.spline.finish())
        for ru in self.reps.finish():
            self._rep_events(ru, self._last_time)
        if not self._between:                  # between repetitions the lag was flushed already
            out += self._aligned(self.aligner.finish())
        if self._events and out:
            out[-1].events.extend(self._events)
            self._events = []
        return out

    # --- run-time controls --------------------------------------------------------------------
    def set_sensitivity(self, metres: float) -> None:
        """Hide arrows shorter than ``metres`` from the next output frame on."""
        self.aggregator.set_sensitivity(float(metres))

    def set_level(self, level: str) -> None:
        """Aggregate arrows per joint, segment or limb (ValueError naming the levels otherwise)."""
        self.aggregator.set_level(level)

    def set_tolerance(self, tolerance: float) -> None:
        """Tempo within 1 ± ``tolerance`` is 'ok' from the next output frame on."""
        if not tolerance > 0:
            raise ValueError(f"tolerance must be positive, got {tolerance!r}")
        self.temporal.set_tolerance(float(tolerance))

    def set_event_weights(self, weights: object) -> None:
        """Match extrema with type weight table ``weights`` (4×4, rows/columns V, P, S, E as the
        source design's Table 4.1) from the next learner event on; ValueError in one line for a
        table that is not 4×4, finite and ≥ 0."""
        self.temporal.set_event_weights(weights)

    def set_extremum_threshold(self, seconds: float) -> None:
        """Segment the signals at run length ``seconds`` (Algorithm 2's threshold, as a duration):
        finer below the default 0.05 s, coarser above.  The tempo analysis starts over from the
        next output frame, as at a new repetition; ValueError unless a positive duration."""
        if not 0 < float(seconds) < math.inf:
            raise ValueError(f"extremum threshold must be a positive number of seconds, got {seconds!r}")
        self.temporal.set_extremum_threshold(float(seconds))

    def set_joint_enabled(self, name: str, enabled: bool) -> None:
        """Show or hide joint ``name``'s arrow (a disabled joint leaves its group's average)."""
        self.aggregator.set_joint_enabled(name, enabled)

    def reset_repetition(self) -> None:
        """Start a new repetition now: the alignment and the tempo analysis begin again (frames
        still pending in the fixed lag come out with the next ``update``)."""
        self._flushed += self._restart(self._k_next())
        self._rep_id = self.reps.force_start()
        self._events.append(RepetitionEvent(self._performer, self._rep_id, "start", self._last_time,
                                            self._last_time))

    def stats(self) -> dict:
        """Counters and current settings, as the engine process reports them in its status."""
        return {**self._counts, "repetitions": len(self.repetitions), "rep_id": self._rep_id,
                "between_repetitions": self._between,
                "placement": None if self.placement is None else self.placement.state(),
                "calibrated": self.normalizer.calibration is not None, "spline_dropped": self.spline_dropped,
                "dtw_distance": self.aligner.distance, "progress": self._progress,
                "level": self.aggregator.level, "sensitivity_m": self.aggregator.sensitivity_m}

    @property
    def spline_dropped(self) -> int:
        """Learner frames the resampler dropped because their time did not increase."""
        return self.spline.dropped

    # --- the stages ---------------------------------------------------------------------------
    def _compiled_input(self, frame: Frame, norm_args: tuple) -> list | None:
        """The spline outputs of a calibrated stream's usual frame (``norm_args`` from
        :meth:`Normalizer.compiled_args`), normalised, packed and pushed in one compiled call
        (:func:`_input_step`) instead of three calls and a normalised Frame between them: the
        same numbers, about 6 µs (7%) of ``update`` less per frame (``handle_bench.py`` on the
        2-core VM).  None, nothing changed, for a frame that takes the stages one by one (the
        stream's first, a time not after the last, one ``normalize_one`` refuses)."""
        if self._t_first is None:
            return None
        t = float(frame.time_s)
        spline_args = self.spline.fused(t)
        if spline_args is None:
            return None
        got = _input_step(*norm_args, self._shaped, self._placed_ok, self._y, self._v, t, *spline_args)
        if got < 0:
            return None
        self._last_seq, self._last_capture = frame.seq, frame.capture_ns
        return self.spline.pushed(t, got, spline_args[-2], spline_args[-1])

    def _spline_item(self, nf: Frame, size: float) -> tuple[float, np.ndarray, np.ndarray]:
        """The spline's input: the pose's coordinates and the raw leg length ``size``; outputs it
        completes carry this frame's seq and capture time."""
        if self._t_first is None:
            self._t_first = float(nf.time_s)
            self._begin_placement()
        self._last_seq, self._last_capture = nf.seq, nf.capture_ns
        y, v = self._y, self._v
        _pack(nf.positions, nf.valid, float(size), y, v)
        return (float(nf.time_s), y, v)

    def _begin_placement(self) -> None:
        """The placement's first guess, from the normaliser's calibration (see :mod:`.placement`)."""
        cal = self.normalizer.calibration
        if self.placement is None or cal is None:
            return
        ref = self.normalizer.reference
        sizes = np.array(self.normalizer.sizes)
        sizes = sizes[np.isfinite(sizes)]
        expert_size = self.expert.size[np.isfinite(self.expert.size)]
        scale = float(np.median(expert_size) / np.median(sizes)) if len(sizes) and len(expert_size) else 1.0
        root = cal.rotation.T @ (ref.root_position - cal.translation)     # the learner's mean root there
        self.placement.begin(cal.rotation, cal.translation, scale, root)

    def _k_next(self) -> int:
        return self._counts["frames_out"] + len(self._meta)

    def _resampled(self, items: list) -> list[Feedback]:
        """The spline's outputs through placement, the tracker and the aligner; the feedback
        they complete."""
        out: list[Feedback] = []
        j = len(self.joints)
        placement = self.placement
        for k, t_k, y, v in items:
            pose = y[:-1].reshape(j, 3)
            if placement is None:
                placed = pose
                size, complete = _unpack(y, v)
            else:
                if k == 0:
                    placement.level(pose, self._expert_pos[self._start])
                placed = np.empty((j, 3))        # placement.apply(pose), in the same compiled call
                size, complete = _unpack_placed(y, v, placement.root, placement.rotation, placement.scale,
                                                placement.anchor, placement.translation, placed)
            valid = self._all_joints if complete else v[:-1].reshape(j, 3).all(axis=1)
            time_s = t_k - (self._t_first or 0.0)
            self._last_time = time_s
            if placement is not None and not complete and not valid[0]:
                valid = self._no_joints              # nothing is placed without its root
            version = -1 if placement is None else placement.version
            if self._prev_placed is None:
                self._prev_placed = placed
            ru = self.reps.update((placed, self._progress))[0]
            leaving = self._was_rest and not ru.at_rest
            self._was_rest = ru.at_rest
            if self._between:
                if self._back_at_start(placed, valid, ru.realign or ru.started or leaving):
                    self._restart(k)
            elif ru.realign and self._next_begins(placed, valid):
                out += self._end_repetition(started=True)   # the next one begins at the start pose
            if ru.started or ru.ended:
                self._rep_events(ru, time_s)
            self._prev_placed = placed
            if self._between:
                if self.placement is not None and self.placement.version != version:
                    placed = self.placement.apply(pose)     # the lag's flush just refitted it
                out.append(self._between_feedback(k, self._last_seq, self._last_capture, self._performer,
                                                  time_s, placed, valid))
                continue
            self._meta.append((k, self._last_seq, self._last_capture, self._performer, time_s, pose, valid, size,
                               placed, version))
            matches = self.aligner.update((placed, valid))
            if matches:
                out += self._aligned(matches)
            self._segment_frames += 1
            if self._segment_frames > 2 and self.aligner.live_frame >= self._last - 1:
                out += self._end_repetition(started=False)  # the expert's end is reached
        return out

    def _next_begins(self, placed: np.ndarray, valid: np.ndarray) -> bool:
        """Inside a repetition, the tracker saying a new attempt begins (``realign``): does the
        next one begin before the match reached the expert's end?  Near the end, or with the
        learner back in the start pose (a repetition cut short); never just after the alignment
        began."""
        live = self.aligner.live_frame
        if live - self.expert.lead_in <= self._end_zone:
            return False
        at_start = self._rms_start(placed, valid)
        if not (self._last - live <= self._end_zone or at_start <= self._near_m):
            return False
        # an expert that ends near where it began, or an occlusion that fooled the tracker: the
        # learner is still in this repetition while the match explains it far better (by half)
        # than the start pose would
        return 2.0 * _rms_to(placed, valid, floor_relative(self._expert_pos[live])) >= at_start

    def _end_repetition(self, started: bool) -> list[Feedback]:
        """This repetition's comparison is over: the frames still in the fixed lag come out
        (backtracked from where the match is now, before frames of another pose enter it), and
        the next ones are between repetitions until the learner is back at the start pose
        (``started``: the tracker saw the next repetition begin)."""
        out = self._aligned(self.aligner.finish())
        self._between = True
        self._cue_rms, self._cue_started, self._between_frames = math.inf, started, 0
        return out

    def _rms_start(self, pose: np.ndarray, valid: np.ndarray) -> float:
        return _rms_to(pose, valid, self._start_rel)

    def _back_at_start(self, placed: np.ndarray, valid: np.ndarray, starting: bool) -> bool:
        """Between repetitions: is the learner back at the expert's start pose?

        For an expert that starts still: once the RMS joint distance to it (root's horizontal
        position apart) is within the tracker's start-pose neighbourhood (the alignment's begin
        is open over the still lead-in), or, without a lead-in, at the closest approach there.
        For an expert cut in mid-motion (it moves at its start): at the closest approach to that
        pose (the RMS stops falling), within the neighbourhood, moving its way (positive dot
        product of the joint steps with the expert's velocity): a squat's start pose with the arms half raised is passed once
        rising, once lowering, and only the first begins a repetition, where it matches best.
        Once the learner has left rest or the tracker has seen the next repetition begin
        (``starting``), the closest approach while moving counts wherever it is (a learner
        whose own start pose differs from the expert's by more than the neighbourhood, or in
        continuous motion).  A stream begins between repetitions too ("get into the start
        position") and its first repetition at such a closest approach.
        """
        rms = self._rms_start(placed, valid)
        self._between_frames += 1
        if not math.isfinite(rms):              # no root this frame: nothing to judge by
            return False
        # the tracker may never see a start (continuous motion far from the expert's start pose):
        # after as long as the expert lasts, the closest approach begins the next repetition anyway
        self._cue_started = self._cue_started or starting or self._between_frames > self.expert.n_frames
        moving = self.reps.rest.speed >= self.config.rest_speed_mps
        closest = rms >= self._cue_rms
        if self._start_moves:                 # a start pose in mid-motion: its closest approach, passed its way
            step = np.where(valid[:, None], placed - self._prev_placed, 0.0)
            back = (closest and moving and (rms <= self._near_m or self._cue_started)
                    and float(np.nansum(step * self._expert_vel[self._start])) > 0.0)
        elif self.expert.lead_in == 0:        # a start without a still lead-in to begin in: its closest approach
            back = closest and (rms <= self._near_m or (self._cue_started and moving))
        else:                                 # a still start: anywhere in it (the alignment's begin is open)
            back = rms <= self._near_m or (self._cue_started and moving and closest)
        self._cue_rms = rms
        return back

    def _restart(self, k: int) -> list[Feedback]:
        """A new alignment from output frame ``k`` on (the frames still in the lag come out).
        Its first frame may match any frame of the expert's still lead-in, or of its first
        ``_START_SLACK`` frames (a closest approach is seen a frame or two after it); a stream
        whose very first frame is in the start pose begins with the expert's first frame."""
        lead = max(self.expert.lead_in, _START_SLACK) if k > 0 else 0
        out = [] if self._between else self._aligned(self.aligner.finish())
        self.aligner.restart(lead)
        self._progress = 0.0
        self.temporal.reset()
        if self.placement is not None:
            self.placement.restart()
        self._sq_sum, self._sq_n = 0.0, 0
        self._between = False
        self._segment_frames = 0
        self.segments.append(Segment(k, lead))
        return out

    def _rep_events(self, ru, time_s: float) -> None:
        """Events of one tracker update: the repetitions that ended, then the one that starts
        (called only for an update that has either)."""
        pid = self._performer
        rate = self.expert.rate_hz
        for rep, start, end, dist, score in ru.ended:
            ev = RepetitionEvent(pid, rep, "end", time_s, start / rate, end / rate, float(dist), float(score))
            self._events.append(ev)
            self.repetitions.append(ev)
            self._rep_id = max(self._rep_id, rep)
        if ru.started:
            self._rep_id = ru.rep_id
            self._events.append(RepetitionEvent(pid, ru.rep_id, "start", time_s, time_s))

    def _aligned(self, matches: list) -> list[Feedback]:
        """The feedback of the output frames the aligner's ``matches`` settle, oldest first."""
        out = []
        placement = self.placement
        for m in matches:
            k, seq, cap, pid, time_s, pose, valid, size, placed, version = self._meta.popleft()
            i = m.expert_frame
            if placement is not None:
                if placement.fitting:
                    placement.observe(pose, valid, size, i)
                # placed as it entered, unless the fit has moved since
                pose = placed if placement.version == version else placement.apply(pose)
            out.append(self._feedback(k, seq, cap, pid, time_s, pose, valid, i))
        return out

    def _between_feedback(self, k: int, seq: int, cap: int, pid: str, time_s: float, pose: np.ndarray,
                          valid: np.ndarray) -> Feedback:
        """A frame between repetitions (``pose`` already placed): compared with the nearer of the
        expert's end and start poses, no arrow shown (the set keeps its groups, all hidden),
        ``ok`` in time, and the cue toward the start pose."""
        self._counts["frames_out"] += 1
        at_end = _rms_to(pose, valid, self._end_rel) < self._rms_start(pose, valid)
        i = self._last if at_end else self._start
        e = self._expert_pos[i]
        j = len(self.joints)
        diff, dist = np.empty((j, 3)), np.empty(j)
        _differences(e, pose, valid, diff, dist)
        self._progress = 1.0 if self.segments else 0.0     # a repetition is over, or none began yet
        agg = self.aggregator
        events, self._events = self._events, []
        score = rep_score(self._sq_sum, self._sq_n, 1.0, self.reps.truncation_m) if self._sq_n else math.nan
        origin, vector, _, _ = agg.arrays(pose, diff)
        hidden = np.zeros(len(agg.names), dtype=bool)
        cue = start_cue(self.directive.axes(pose), self._expert_pos[self._start][0] - pose[0])
        # positional, in _FEEDBACK_FIELDS order
        return Feedback(pid, seq, k, time_s, cap, i, self.joints, pose, e, self._expert_vel[i], diff, dist,
                        self._ones.copy(), self._oks.copy(), agg.enabled.copy(), self._rep_id, self._progress,
                        score, agg.level, agg.sensitivity_m, ArrowSet(agg.names, origin, vector, hidden), "",
                        events, cue, 1.0, 0)

    def _feedback(self, k: int, seq: int, cap: int, pid: str, time_s: float, pose: np.ndarray,
                  valid: np.ndarray, i: int) -> Feedback:
        """The Feedback of output frame ``k`` (``pose`` placed) matched to expert frame ``i``."""
        self._counts["frames_out"] += 1
        e, ev = self._expert_frames[i]
        j = len(self.joints)
        diff, dist = np.empty((j, 3)), np.empty(j)
        sq_sum, n_valid = _differences(e, pose, valid, diff, dist)
        temporal = self.temporal
        tempo, timing = temporal.update((k, pose if n_valid == j else np.where(valid[:, None], pose, e), i))[0]
        self._progress = progress = i / self._last
        self._sq_sum += sq_sum
        self._sq_n += n_valid
        score = rep_score(self._sq_sum, self._sq_n, 1.0, self.reps.truncation_m) if self._sq_n else math.nan
        agg = self.aggregator
        origin, vector, visible, length = agg.arrays(pose, diff)
        text = self.directive.say(time_s, pose, ev, agg.matrix, agg.names, vector, length, visible,
                                  min_m=self.config.directive_min_m)
        events, self._events = self._events, []
        # positional, in _FEEDBACK_FIELDS order
        return Feedback(pid, seq, k, time_s, cap, i, self.joints, pose, e, ev, diff, dist, tempo, timing,
                        agg.enabled.copy(), self._rep_id, progress, score, agg.level, agg.sensitivity_m,
                        ArrowSet(agg.names, origin, vector, visible), text, events, "", temporal.body_tempo,
                        temporal.body_timing)


#: The fields of :class:`Feedback` in the order the comparator passes them.  It builds one every
#: output frame with positional arguments (26 keywords cost about three times as much), so a
#: change of the model's field order must not go unnoticed.
_FEEDBACK_FIELDS = ("performer_id", "seq", "frame", "time_s", "capture_ns", "expert_frame", "joints", "learner",
                    "expert", "expert_velocity", "diff", "distance", "tempo", "timing", "enabled", "rep_id",
                    "progress", "score", "level", "sensitivity", "arrows", "directive", "events", "cue",
                    "body_tempo", "body_timing")
assert tuple(f.name for f in fields(Feedback)) == _FEEDBACK_FIELDS, "the Feedback calls rely on this field order"


@kernel
def _pack(positions: np.ndarray, valid: np.ndarray, size: float, y: np.ndarray, v: np.ndarray) -> None:
    """The spline's input channels: the pose's coordinates (J, 3) flattened, then the raw leg
    length ``size``, into ``y``; each channel's validity (its joint's, the size's finiteness)
    into ``v``."""
    n = positions.shape[0]
    for j in range(n):
        for k in range(3):
            y[3 * j + k] = positions[j, k]
            v[3 * j + k] = valid[j]
    y[3 * n] = size
    v[3 * n] = np.isfinite(size)


@kernel
def _input_step(pos: np.ndarray, valid: np.ndarray, parent: np.ndarray, order: np.ndarray, bone_len: np.ndarray,
                rotation: np.ndarray, translation: np.ndarray, chains: np.ndarray, shaped: np.ndarray,
                ok: np.ndarray, y: np.ndarray, v: np.ndarray, t: float, tb: np.ndarray, xb: np.ndarray, vb: np.ndarray, n: int,
                k: int, t0: float, rate_hz: float, ys: np.ndarray, vs: np.ndarray) -> int:
    """A learner frame through the normaliser's compiled path (:func:`~coach_live.normalize.normalize_one`
    into ``shaped`` and ``ok``, arguments from :meth:`Normalizer.compiled_args`), :func:`_pack` and the
    spline's :func:`~.spline.push_emit` (arguments from :meth:`BSplineResampler.fused`), the
    calls the stages would make, in their order: the spline's output count, or -1 (nothing
    changed) when the normaliser refuses the frame and it must take the stages one by one."""
    done, size = normalize_one(pos, valid, parent, order, bone_len, rotation, translation, chains, shaped, ok)
    if not done:
        return -1
    _pack(shaped, ok, size, y, v)
    return push_emit(tb, xb, vb, n, t, y, v, k, t0, rate_hz, ys, vs)


@kernel
def _unpack(y: np.ndarray, v: np.ndarray) -> tuple[float, bool]:
    """Of a spline output row (the channels of :func:`_pack`): the leg length (NaN when not
    valid) and whether every coordinate channel is valid."""
    n = len(y) - 1
    complete = True
    for c in range(n):
        if not v[c]:
            complete = False
            break
    return (y[n] if v[n] else math.nan), complete


@kernel
def _unpack_placed(y: np.ndarray, v: np.ndarray, root: int, rotation: np.ndarray, scale: float,
                   anchor: np.ndarray, translation: np.ndarray, placed: np.ndarray) -> tuple[float, bool]:
    """:func:`_unpack`, and the row's pose placed into ``placed`` with a placement's fit
    (:func:`~.placement.place_into`, as :meth:`RepetitionPlacement.apply` does): a spline
    output's two steps in one compiled call."""
    n = placed.shape[0]
    place_into(y[:3 * n].reshape(n, 3), root, rotation, scale, anchor, translation, placed)
    return _unpack(y, v)


@kernel
def _differences(expert: np.ndarray, pose: np.ndarray, valid: np.ndarray, diff: np.ndarray,
                 dist: np.ndarray) -> tuple[float, int]:
    """expert − learner per joint into ``diff`` and its length into ``dist``; returns the sum of
    squared distances over the valid joints and their count (the running score's terms)."""
    sq_sum, n = 0.0, 0
    for j in range(pose.shape[0]):
        sq = 0.0
        for k in range(3):
            d = expert[j, k] - pose[j, k]
            diff[j, k] = d
            sq += d * d
        dist[j] = math.sqrt(sq)
        if valid[j]:
            sq_sum += sq
            n += 1
    return sq_sum, n


def floor_relative(poses: np.ndarray) -> np.ndarray:
    """Poses (..., J, 3) less their root's (joint 0's) horizontal position: where in the room
    the body stands apart (the height is kept: a drop jump's start on the box is not its end on
    the floor)."""
    out = np.array(poses, dtype=np.float64)
    out[..., 0] -= out[..., :1, 0]
    out[..., 2] -= out[..., :1, 2]
    return out


@kernel
def _rms_to(pose: np.ndarray, valid: np.ndarray, target_rel: np.ndarray) -> float:
    """RMS joint distance of ``pose`` to a :func:`floor_relative` target, over the joints valid
    and finite (inf when none is, or the root is not): one compiled call, every frame between
    repetitions."""
    rx, rz = pose[0, 0], pose[0, 2]
    if not (valid[0] and np.isfinite(rx) and np.isfinite(rz)):
        return math.inf
    total, n = 0.0, 0
    for j in range(pose.shape[0]):
        if not valid[j]:
            continue
        dx = pose[j, 0] - rx - target_rel[j, 0]
        dy = pose[j, 1] - target_rel[j, 1]
        dz = pose[j, 2] - rz - target_rel[j, 2]
        d = dx * dx + dy * dy + dz * dz
        if np.isfinite(d):
            total += d
            n += 1
    return math.sqrt(total / n) if n else math.inf


#: Body-frame words of the start cue, by axis (forward, left, up) and sign.
_CUE_WORDS = (("forward", "back"), ("to the left", "to the right"), ("higher", "lower"))


def start_cue(axes: np.ndarray, to_start: np.ndarray, *, min_m: float = 0.1) -> str:
    """The between-repetitions cue: the way from the learner's root to the expert's start
    position (``to_start``, world metres) in the learner's body frame (``axes`` rows forward,
    left, up), components of at least ``min_m`` largest first, e.g. "1.2 m back to the start";
    "get into the start position" when the root is already there (the pose still differs)."""
    comps = axes @ np.asarray(to_start, dtype=np.float64)
    parts = [f"{abs(c):.1f} m {_CUE_WORDS[a][0 if c > 0 else 1]}"
             for a, c in sorted(enumerate(comps), key=lambda ac: -abs(ac[1])) if abs(c) >= min_m]
    return (" and ".join(parts) + " to the start") if parts else "get into the start position"


def _well_formed(frame: Frame) -> bool:
    """At least one joint, shapes that agree with the joint names and a finite time (shapes read
    straight off arrays, every frame's case: ``np.shape`` costs more)."""
    try:
        n = len(frame.joints)
        pos, valid = frame.positions, frame.valid
        pos_shape = pos.shape if type(pos) is np.ndarray else np.shape(pos)
        valid_shape = valid.shape if type(valid) is np.ndarray else np.shape(valid)
        return n > 0 and pos_shape == (n, 3) and valid_shape == (n,) and math.isfinite(float(frame.time_s))
    except (TypeError, ValueError):
        return False
