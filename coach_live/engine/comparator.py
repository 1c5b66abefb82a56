"""The Comparator: one learner's frames in, one :class:`~coach_live.model.Feedback` per output frame out.

It composes the stages in the order a frame travels:

1. ``Normalizer`` — the learner onto the expert's bone lengths and placement (calibrated over
   the first ``calibration_s`` seconds, so the first outputs come after that window);
2. ``BSplineResampler`` — the canonical form at the expert's rate (output frame k);
3. ``RepetitionTracker`` — SPRING always armed, rest and start-pose cues; a new repetition
   (or, in continuous motion, a new attempt at the template) restarts 4 and 5;
4. ``OnlineAligner`` — incremental open-end DTW: the matched expert frame;
5. ``TemporalAnalyzer`` — tempo and fast/slow/ok per joint;
6. differences expert − learner, ``Aggregator`` arrows, directive text.

Live and offline runs use this same object (offline compare streams a file through it), so
their outputs are identical.  The run-time controls change sensitivity, level, tolerance and
enabled joints between frames.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from ..jit import kernel
from ..model import ArrowSet, Feedback, Frame, RepetitionEvent
from ..normalize import Normalizer
from .aggregate import Aggregator
from .align import OnlineAligner
from .config import EngineConfig
from .directive import BodyFrame
from .expert import Expert
from .reps import RepetitionTracker, rep_score
from .spline import BSplineResampler
from .temporal import TemporalAnalyzer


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
        self.normalizer = Normalizer(expert.reference, calibration_s=cfg.calibration_s,
                                     placement=cfg.placement, retarget=cfg.retarget)
        self.spline = BSplineResampler(expert.rate_hz, 3 * j)
        self.aligner = OnlineAligner(self._expert_pos, band=cfg.band, pattern=cfg.pattern, loss=cfg.loss,
                                     truncation_m=cfg.truncation_m, lag=cfg.lag,
                                     step_weights=cfg.step_weights)
        self.temporal = TemporalAnalyzer(expert.profile, expert.rate_hz, j,
                                         threshold=cfg.extremum_threshold, tolerance=cfg.tolerance)
        rep_w = None
        if cfg.rep_joints is not None:
            rep_w = np.array([1.0 if name in cfg.rep_joints else 0.0 for name in self.joints])
        self._all_joints = np.ones(j, dtype=bool)   # shared 'every joint valid' flags (never written)
        self._all_joints.flags.writeable = False
        # repetitions match poses less the root's (chest's) horizontal position: where in the room
        # a repetition happens does not matter, its vertical path (e.g. a jump) does
        self.reps = RepetitionTracker(self._expert_pos, expert.rate_hz, root=0,
                                      speed_mps=cfg.rest_speed_mps, rest_s=cfg.rest_s,
                                      accept_rms_m=cfg.rep_accept_rms_m, weights=rep_w,
                                      still_ratio=cfg.rep_still_ratio, near_ratio=cfg.rep_near_ratio)
        self.aggregator = Aggregator(self.joints, level=cfg.level, sensitivity_m=cfg.sensitivity_m,
                                     enabled=cfg.enabled)
        self.body = BodyFrame(self.joints)
        self._last = max(n - 1, 1)
        self.reset()

    # --- lifecycle ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the stream (a new performer session); run-time settings stay as they are."""
        for stage in (self.normalizer, self.spline, self.aligner, self.temporal, self.reps):
            stage.reset()
        self._t_first: float | None = None
        self._meta: deque = deque()            # (k, seq, capture_ns, performer_id, time_s, pose, valid)
        self._events: list[RepetitionEvent] = []
        self._performer = "p1"
        self._last_time = 0.0
        self._flushed: list[Feedback] = []
        self._progress = 0.0
        self._rep_id = -1
        self._sq_sum, self._sq_n = 0.0, 0
        self.segments: list[tuple[int, int]] = [(0, 0)]   # (first output frame, lead-in) per alignment
        self.repetitions: list[RepetitionEvent] = []
        self._counts = {"frames_in": 0, "frames_out": 0, "bad_frames": 0}
        self._last_seq, self._last_capture = 0, 0

    def update(self, frame: Frame) -> list[Feedback]:
        """Consume one learner frame; return the feedback for the output frames it completes.

        A malformed frame (array shapes that do not match its joint names, no time) is counted
        in ``stats()['bad_frames']`` and dropped; it never raises.
        """
        self._counts["frames_in"] += 1
        if not _well_formed(frame):
            self._counts["bad_frames"] += 1
            return []
        self._performer = frame.performer_id
        out, self._flushed = self._flushed, []
        for nf in self.normalizer.update(frame):
            out += self._resampled(self.spline.update(self._spline_item(nf)))
        return out

    def finish(self) -> list[Feedback]:
        """End of stream: flush the calibration buffer, the spline's last outputs and the lag."""
        out, self._flushed = self._flushed, []
        for nf in self.normalizer.finish():
            out += self._resampled(self.spline.update(self._spline_item(nf)))
        out += self._resampled(self.spline.finish())
        for ru in self.reps.finish():
            self._rep_events(ru, self._last_time)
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
                "calibrated": self.normalizer.calibration is not None, "spline_dropped": self.spline_dropped,
                "dtw_distance": self.aligner.distance, "progress": self._progress,
                "level": self.aggregator.level, "sensitivity_m": self.aggregator.sensitivity_m}

    @property
    def spline_dropped(self) -> int:
        """Learner frames the resampler dropped because their time did not increase."""
        return self.spline.dropped

    # --- the stages ---------------------------------------------------------------------------
    def _spline_item(self, nf: Frame) -> tuple[float, np.ndarray, np.ndarray]:
        """The spline's input; outputs it completes carry this frame's seq and capture time."""
        if self._t_first is None:
            self._t_first = float(nf.time_s)
        self._last_seq, self._last_capture = nf.seq, nf.capture_ns
        return (float(nf.time_s), nf.positions.reshape(-1), np.repeat(nf.valid, 3))

    def _k_next(self) -> int:
        return self._counts["frames_out"] + len(self._meta)

    def _resampled(self, items: list) -> list[Feedback]:
        out: list[Feedback] = []
        j = len(self.joints)
        for k, t_k, y, v in items:
            pose = y.reshape(j, 3)
            valid = self._all_joints if v.all() else v.reshape(j, 3).all(axis=1)
            time_s = float(t_k) - (self._t_first or 0.0)
            self._last_time = time_s
            ru = self.reps.update((pose, self._progress))[0]
            if ru.realign:
                out += self._restart(k)
            self._rep_events(ru, time_s)
            self._meta.append((k, self._last_seq, self._last_capture, self._performer, time_s, pose, valid))
            out += self._aligned(self.aligner.update((pose, valid)))
        return out

    def _restart(self, k: int) -> list[Feedback]:
        out = self._aligned(self.aligner.finish())
        self.aligner.restart(self.expert.lead_in)
        self.temporal.reset()
        self._sq_sum, self._sq_n = 0.0, 0
        self.segments.append((k, self.expert.lead_in))
        return out

    def _rep_events(self, ru, time_s: float) -> None:
        """Events of one tracker update: the repetitions that ended, then the one that starts."""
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
        out = []
        for m in matches:
            k, seq, cap, pid, time_s, pose, valid = self._meta.popleft()
            out.append(self._feedback(k, seq, cap, pid, time_s, pose, valid, m.expert_frame))
        return out

    def _feedback(self, k: int, seq: int, cap: int, pid: str, time_s: float, pose: np.ndarray,
                  valid: np.ndarray, i: int) -> Feedback:
        self._counts["frames_out"] += 1
        e = self._expert_pos[i]
        j = len(self.joints)
        diff, dist = np.empty((j, 3)), np.empty(j)
        sq_sum, n_valid = _differences(e, pose, valid, diff, dist)
        complete = n_valid == j
        tempo, timing = self.temporal.update((k, pose if complete else np.where(valid[:, None], pose, e), i))[0]
        self._progress = i / self._last
        self._sq_sum += sq_sum
        self._sq_n += n_valid
        score = rep_score(self._sq_sum, self._sq_n, 1.0, self.reps.truncation_m) if self._sq_n else math.nan
        agg = self.aggregator
        origin, vector, visible, length = agg.arrays(pose, diff)
        text = self.body.largest(agg.names, pose, vector, length, visible, min_m=self.config.directive_min_m)
        events, self._events = self._events, []
        return Feedback(performer_id=pid, seq=seq, frame=k, time_s=time_s, capture_ns=cap, expert_frame=i,
                        joints=self.joints, learner=pose, expert=e, expert_velocity=self._expert_vel[i],
                        diff=diff, distance=dist, tempo=tempo, timing=timing, enabled=agg.enabled.copy(),
                        rep_id=self._rep_id, progress=self._progress, score=score, level=agg.level,
                        sensitivity=agg.sensitivity_m, arrows=ArrowSet(agg.names, origin, vector, visible),
                        directive=text, events=events)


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


def _well_formed(frame: Frame) -> bool:
    """Shapes agree with the joint names and the time is a finite number."""
    try:
        n = len(frame.joints)
        return (np.shape(frame.positions) == (n, 3) and np.shape(frame.valid) == (n,)
                and math.isfinite(float(frame.time_s)))
    except (TypeError, ValueError):
        return False
