"""Temporal differences: per body part, is the learner too fast or too slow for the current segment?

Composition (one :class:`TemporalAnalyzer` per learner stream, reset per repetition):

1. :class:`~.extrema.ExtremumTracker` confirms learner extrema online on all J·3 coordinate
   signals (Algorithm 2; the run length is a duration, ``threshold_s``, converted with the
   expert's rate, which is also the learner's after resampling; a ``min_delta`` hysteresis,
   default 5 mm, keeps a still signal's sensor noise from making events).
2. Per signal, the typed event DTW (:func:`~.events.event_column`, Algorithm 3 with the type
   weights of Table 4.1, adjustable) matches each confirmed learner event against the expert's
   event sequence.  A match becomes a segment boundary (an *anchor*) of its joint when both
   events have the same type and the matched expert event lies within ``anchor_tol_s`` of where
   the joint's alignment path (3) put that learner frame (a match the path contradicts is not
   trusted).
3. Alignment paths.  The whole body's is the frame-level aligner's match, recorded never to go
   back (see :mod:`.tempo`).  With ``part_timing`` every other joint has its own, from its bone
   (the joint relative to its parent) aligned to the expert's bone within ``part_reach_s`` of
   its own last match and ``part_window_s`` of the body's (:mod:`.part_align`): an arm that
   alone runs late has a path of its own.
4. :func:`~.tempo.segment_tempo`: the tempo of a joint's current segment, from its latest
   anchor to now, is expert duration / learner duration measured on the joint's path
   (least-squares slope, always positive); a segment younger than ``min_segment_s`` uses the
   last ``min_segment_s`` instead, and none spans more than ``max_segment_s``.  A joint takes
   its parent's tempo (it moves rigidly with it, or in the body's time) where its bone does not
   move in the expert (``still_speed``, the speed of the bone vector), or where its own path
   does not explain the bone clearly better than the body's timing: own-path cost below
   ``part_evidence`` (0.2) of the body-timing cost, both averaged over ``evidence_s`` (a bent
   knee or a raised arm is a spatial difference, and would otherwise read as a stall).  The
   root takes the body's tempo.  Without ``part_timing`` every joint is measured on the
   body's path (one path, so a single limb out of time is not singled out).
5. Rule for joints that do not move: where the expert's joint speed around the aligned frame
   (its maximum over ±0.1 s) is below ``still_speed`` (default 0.2 m/s), tempo has no meaning
   and is reported as 1.0 / ``ok``.  Until the paths hold two frames tempo is 1.0 too.

The whole-body verdict stays as the summary: :attr:`TemporalAnalyzer.body_tempo`, the body
path's tempo over the last ``max_segment_s``.

Defaults (window 0.12–0.2 s) trade lag against path noise: measured through the whole
comparator on real recordings time-stretched to 0.8x / 1.25x, 91–99 % of moving joint-frames
get ``slow`` / ``fast``; with a switch from 0.8x to 1.25x mid-recording the frames just after
the switch lag (≈ 0.1 s), which costs the second half 10–13 % on a 2.5 s drop jump.  With one
limb replayed on its own clock relative to its parent (1 s at 0.7x, then 0.6 s at 1.5x; DJ1,
squats1, CMU 02_05 arms and a leg; ``tests/test_part_timing.py``) 86–91 % of that limb's moving
joint-frames read slow then fast and 96–100 % of the others ok, through the whole comparator;
with one body path, 0–28 % and 80–99 %.  Between two real trials per-part timing leaves fewer
moving joint-frames ok than the body path alone (DJ2 against DJ1 68 % against 83 %, squatsAsym1
against squats1 77 % against 78 %): hands and feet differ in timing from jump to jump by tens
of milliseconds, which a 0.2 s window reads as 15 % or more.

``update((k, learner (J, 3), expert_frame))`` returns exactly one ``(tempo (J,), timing (J,))``.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
from scipy.ndimage import maximum_filter1d

from .events import TABLE_4_1, check_kinds, event_column, event_weights
from .extrema import (EV_INDEX, EV_KIND, EV_SIGNAL, EV_VALUE, START, ExtremumTracker, extremum_table,
                      threshold_samples, track_sample)
from .part_align import bone_planes, part_columns
from ..jit import kernel
from ..model import Skeleton
from ..stage import Stage
from .tempo import path_expert_at, path_push, segment_tempo, timing_code

#: :func:`~.tempo.timing_code` as plain Python, for the verdict asked from Python every output
#: frame (a compiled call costs more than its two comparisons).
_timing_code_py = getattr(timing_code, "py_func", timing_code)
_F8 = np.dtype(np.float64)

#: Half-width (s) of the window over which the expert's speed decides whether a joint moves.
ACTIVITY_HALF_WINDOW_S = 0.1
# The frame kernel takes its state in a few packed arrays (each array argument costs ~0.1 µs
# of call overhead): rows of the expert events' ints and floats, of the per-joint ints and
# floats, of the expert's (T, J) flags, and the analyser's counters.
KIND, INDEX = 0, 1                                   # event ints
VALUE, TIME = 0, 1                                   # event floats
PARENT, ROW, ANCHOR, MATCH, LO, HI = range(6)        # joint ints: tree, path row, segment start, part frame, band
INTERNAL, OWN_COST, BODY_COST = range(3)             # joint floats: tempo before the still rule, evidence
MOVING, LOCAL = 0, 1                                 # flags: the joint moves, its bone moves
ANCHORS, REJECTED = 0, 1                             # counters
# the constant parameters, as floats and ints
MIN_DELTA, TIME_SCALE, RATE, ANCHOR_TOL, W0, W1, W2, ALPHA, EVIDENCE = range(9)
THRESHOLD, MIN_FRAMES, MAX_FRAMES, HALF, REACH, PART_TIMING = range(6)


def expert_timing_profile(positions: np.ndarray, rate_hz: float, *, threshold_s: float = 0.05,
                          min_delta: float = 0.005) -> dict[str, np.ndarray]:
    """The expert's extremum sequences per signal (J·3 signals), as plain arrays.

    Keys: ``event_signal``, ``event_index``, ``event_kind``, ``event_value`` (events sorted by
    signal then index), ``offsets`` (J·3 + 1: signal s owns events ``offsets[s]:offsets[s+1]``),
    and the scalars ``rate_hz``, ``threshold_s``, ``threshold`` (the run length in samples at
    ``rate_hz`` the events were found with) and ``min_delta``.
    """
    pos = np.asarray(positions, dtype=np.float64)
    t, j, _ = pos.shape
    threshold = threshold_samples(threshold_s, rate_hz)
    sig, idx, kind, val = extremum_table(pos.reshape(t, j * 3), threshold, min_delta)
    offsets = np.searchsorted(sig, np.arange(j * 3 + 1)).astype(np.int64)
    return {"event_signal": sig, "event_index": idx, "event_kind": kind, "event_value": val,
            "offsets": offsets, "rate_hz": np.array(float(rate_hz)), "threshold_s": np.array(float(threshold_s)),
            "threshold": np.array(threshold), "min_delta": np.array(float(min_delta))}


def joint_activity(positions: np.ndarray, rate_hz: float) -> np.ndarray:
    """(T, J) speed (m/s) of each point of ``positions`` (T, J, 3), its maximum over ±0.1 s."""
    pos = np.nan_to_num(np.asarray(positions, dtype=np.float64))
    t, j, _ = pos.shape
    if t < 2:
        return np.zeros((t, j))
    speed = np.linalg.norm(np.gradient(pos, axis=0), axis=2) * rate_hz
    half = int(round(ACTIVITY_HALF_WINDOW_S * rate_hz))
    return maximum_filter1d(speed, size=2 * half + 1, axis=0, mode="nearest")


class TemporalAnalyzer(Stage):
    """Per-joint tempo and fast/slow/ok timing of a learner stream against an expert.

    ``expert`` is the canonical expert (N, J, 3) with ``joints`` its joint names (canonical
    order; the tree gives each joint's parent).  ``profile`` is the expert's stored
    :func:`expert_timing_profile`; its events are used when they were found with this
    analyser's run length (``threshold_s`` at ``rate_hz``, in samples) and ``min_delta``, and
    found again from ``expert`` otherwise (e.g. an old file whose threshold was 5 samples at
    360 Hz).  ``weights`` is the type weight table (default Table 4.1).  Per-part timing
    (``part_timing``): each part's match moves within ``part_reach_s`` of its last one and stays
    within ``part_window_s`` of the body's, ``step_weights`` are its cost of the expert
    advancing 0, 1, 2 frames (the body aligner's), and ``part_evidence`` / ``evidence_s``
    decide where a part's own path is trusted (step 4).

    One frame is one call of the compiled :func:`temporal_frame`, on the state arrays of the
    extremum tracker, of every signal's event-DTW column (one flat array over the ``offsets``),
    of the part alignments and of the path buffers.
    """

    def __init__(self, expert: np.ndarray, rate_hz: float, joints: Sequence[str], *,
                 profile: Mapping[str, np.ndarray] | None = None, threshold_s: float = 0.05,
                 tolerance: float = 0.15, weights: np.ndarray | None = None, min_delta: float = 0.005,
                 still_speed: float = 0.2, min_segment_s: float = 0.12, max_segment_s: float = 0.2,
                 anchor_tol_s: float = 0.1, time_scale: float = 1.0, part_timing: bool = True,
                 part_window_s: float = 0.4, part_reach_s: float = 0.1, part_evidence: float = 0.2,
                 evidence_s: float = 0.2,
                 step_weights: tuple[float, float, float] = (1.5, 1.0, 1.5)):
        pos = np.nan_to_num(np.asarray(expert, dtype=np.float64))
        skeleton = Skeleton(tuple(joints))
        if skeleton.joints != tuple(joints):
            raise ValueError("joints must be in canonical order (coach_live.model.JOINTS)")
        if pos.ndim != 3 or pos.shape[1:] != (len(joints), 3) or len(pos) == 0:
            raise ValueError(f"expert poses must be (N, {len(joints)}, 3) for {len(joints)} joints, got {pos.shape}")
        self.joints = skeleton.joints
        self.n_joints = len(self.joints)
        self.rate_hz = float(rate_hz)
        self.tolerance = float(tolerance)
        self.weights = event_weights(TABLE_4_1 if weights is None else weights)
        self.min_delta = float(min_delta)
        self.still_speed = float(still_speed)
        self.time_scale = float(time_scale)
        self.part_timing = bool(part_timing)
        self.anchor_tol = anchor_tol_s * self.rate_hz
        self._expert = pos
        self._parents = np.ascontiguousarray(skeleton.parent_indices())
        planes = bone_planes(pos, self._parents)
        self._planes = planes
        self._flags = np.ascontiguousarray(np.stack([joint_activity(pos, self.rate_hz),
                                                     joint_activity(planes.transpose(2, 0, 1), self.rate_hz)])
                                           >= self.still_speed)
        self._moving, self._local_moving = self._flags[MOVING], self._flags[LOCAL]
        # the joints aligned on their own: not a root, and a bone that moves somewhere (a rigid
        # one, e.g. a hip on the pelvis, always moves with its parent)
        self._parts = np.flatnonzero((self._parents >= 0) & self._local_moving.any(axis=0)) if self.part_timing \
            else np.zeros(0, dtype=np.int64)
        self._half = int(round(part_window_s * self.rate_hz))
        self._reach = max(2, int(round(part_reach_s * self.rate_hz)))
        self.part_evidence = float(part_evidence)
        self._alpha = min(1.0, 1.0 / (evidence_s * self.rate_hz))
        self._steps = tuple(float(w) for w in step_weights)
        self._min_frames = max(2, int(round(min_segment_s * self.rate_hz)))
        self._max_frames = max(self._min_frames, int(round(max_segment_s * self.rate_hz)))
        self._use_events(threshold_s, profile)

    # --- expert events ------------------------------------------------------------------------
    def _use_events(self, threshold_s: float, profile: Mapping[str, np.ndarray] | None) -> None:
        """Take (or find) the expert's events for run length ``threshold_s``; new tracker and state."""
        if not 0 < threshold_s < np.inf:
            raise ValueError(f"the extremum threshold must be a positive duration in seconds, got {threshold_s!r}")
        self.threshold_s = float(threshold_s)
        self.threshold = threshold_samples(threshold_s, self.rate_hz)
        if profile is None or int(profile["threshold"]) != self.threshold \
                or float(profile["min_delta"]) != self.min_delta or float(profile["rate_hz"]) != self.rate_hz:
            profile = expert_timing_profile(self._expert, self.rate_hz, threshold_s=threshold_s,
                                            min_delta=self.min_delta)
        offsets = np.ascontiguousarray(profile["offsets"], dtype=np.int64)
        if len(offsets) != self.n_joints * 3 + 1:
            raise ValueError(f"timing profile has {len(offsets) - 1} signals, expected {self.n_joints * 3}")
        kinds = np.ascontiguousarray(profile["event_kind"], dtype=np.int64)
        index = np.ascontiguousarray(profile["event_index"], dtype=np.int64)
        values = np.ascontiguousarray(profile["event_value"], dtype=np.float64)
        check_kinds(kinds, self.weights)
        if offsets[0] != 0 or np.any(np.diff(offsets) < 0) or offsets[-1] != len(kinds) \
                or not len(kinds) == len(index) == len(values):
            raise ValueError("timing profile events do not match its offsets; rebuild the expert")
        self._offsets = offsets
        self._ev_ints = np.ascontiguousarray(np.stack([kinds, index]))
        self._ev_floats = np.ascontiguousarray(np.stack([values, index / self.rate_hz]))
        self._kinds, self._index = self._ev_ints[KIND], self._ev_ints[INDEX]
        self._values = self._ev_floats[VALUE]
        self._tracker = ExtremumTracker(self.n_joints * 3, self.threshold, self.min_delta)
        # the path must still hold a learner frame when its event is confirmed (threshold later, or more)
        self._hold = int(max(self._max_frames, 4 * self.threshold + 2))
        self.reset()

    # --- Stage interface ----------------------------------------------------------------------
    def reset(self) -> None:
        self._tracker.reset()
        j, n = self.n_joints, len(self._expert)
        self._col = np.zeros(len(self._kinds))          # every signal's event-DTW column, by offsets
        self._started = np.zeros(j * 3, dtype=bool)     # the signal's column exists
        self._k0: int | None = None
        self._joint_ints = np.zeros((6, j), dtype=np.int64)
        self._joint_ints[PARENT] = self._parents
        # each joint's path row: its own part's, or (row J) the body's
        self._joint_ints[ROW] = j
        self._joint_ints[ROW, self._parts] = self._parts
        self._joint_ints[ANCHOR] = -10 ** 9
        self._joint_floats = np.zeros((3, j))
        self._counts = np.zeros(2, dtype=np.int64)      # anchors, rejected
        # one path per joint, then the body's (row J): every value is written twice, at pos and
        # pos + hold, so the newest ``hold`` are one contiguous slice; state = next position,
        # frames held, last learner frame
        self._bufs = np.zeros((j + 1, 2 * self._hold))
        self._path_state = np.tile(np.array([0, 0, -1], dtype=np.int64), (j + 1, 1))
        self._part_d = np.full((j, n + 2), np.inf)      # each part's DTW column over all expert frames
        self._body = 1.0
        t = self._tracker
        floats = np.array([t.min_delta, self.time_scale, self.rate_hz, self.anchor_tol, *self._steps,
                           self._alpha, self.part_evidence])
        ints = np.array([t.threshold, self._min_frames, self._max_frames, self._half, self._reach, self.part_timing],
                        dtype=np.int64)
        # the kernel's arguments, bound once per reset (the arrays are updated in place)
        self._kernel_args = (floats, ints, t._i, t._ints, t._floats, t._all_valid, self._ev_ints,
                             self._ev_floats, self._offsets, self.weights, self._col, self._started,
                             self._bufs, self._path_state, self._joint_ints, self._joint_floats,
                             self._counts, self._flags, self._parts, self._planes, self._part_d)

    def update(self, item: tuple[int, np.ndarray, int]) -> list[tuple[np.ndarray, np.ndarray]]:
        k, learner, expert_frame = item
        if self._k0 is None:
            self._k0 = int(k)
        if type(learner) is not np.ndarray or learner.dtype is not _F8:     # (every frame: cheaper than asarray)
            learner = np.asarray(learner, dtype=np.float64)
        x = learner.reshape(self.n_joints * 3)
        tempo = np.empty(self.n_joints)
        timing = np.empty(self.n_joints, dtype=np.int8)
        self._body = temporal_frame(x, int(k) - self._k0, int(expert_frame), self.tolerance, *self._kernel_args,
                                    tempo, timing)
        return [(tempo, timing)]

    # --- inspection and run-time controls ---------------------------------------------------
    @property
    def anchors(self) -> int:
        """Accepted event matches (segment boundaries) since the last reset."""
        return int(self._counts[ANCHORS])

    @property
    def rejected(self) -> int:
        """Event matches the alignment paths contradicted since the last reset."""
        return int(self._counts[REJECTED])

    @property
    def body_tempo(self) -> float:
        """The whole-body summary: the body path's tempo over the last ``max_segment_s`` (1.0
        before two frames)."""
        return float(self._body)

    @property
    def body_timing(self) -> int:
        """The whole-body verdict: ``TIMING_*`` code of :attr:`body_tempo`."""
        return _timing_code_py(self._body, self.tolerance)

    @property
    def part_frames(self) -> np.ndarray:
        """Each joint's own live expert frame (the body's for a root); a copy."""
        return self._joint_ints[MATCH].copy()

    def set_tolerance(self, tolerance: float) -> None:
        """Change the ok band (1 ± tolerance) at run time."""
        self.tolerance = float(tolerance)

    def set_event_weights(self, weights: object) -> None:
        """Use type weight table ``weights`` (4×4, rows/columns V, P, S, E) from the next learner
        event on; ValueError in one line for a table that is not 4×4, finite and ≥ 0."""
        self.weights[:] = event_weights(weights)

    def set_extremum_threshold(self, threshold_s: float) -> None:
        """Segment at run length ``threshold_s`` seconds: the expert's events are found again and
        the temporal analysis starts over from the next frame, as at a new repetition."""
        self._use_events(float(threshold_s), None)

    @classmethod
    def _unit_test_params(cls) -> list[dict]:
        pos = _demo_positions(300, 1.0, 0.0)
        joints = ("chest", "r_shoulder", "r_elbow")
        return [{"expert": pos, "rate_hz": 100.0, "joints": joints},
                {"expert": pos, "rate_hz": 100.0, "joints": joints, "threshold_s": 0.03,
                 "tolerance": 0.1, "min_delta": 0.0, "part_timing": False}]

    @classmethod
    def _conformance_inputs(cls, params: dict, n: int, rng: np.random.Generator) -> list:
        speed = float(rng.uniform(0.7, 1.4))
        pos = _demo_positions(n, speed, float(rng.uniform(0, 1)))
        pos += rng.normal(0, 0.001, pos.shape)
        expert_n = len(params["expert"])
        return [(k, pos[k], int(min(round(k * speed), expert_n - 1))) for k in range(n)]


def _demo_positions(n: int, speed: float, phase: float) -> np.ndarray:
    """A small 3-joint periodic motion at ``speed`` × the base tempo (conformance inputs): a
    chest, a shoulder beside it and an elbow swinging about the shoulder."""
    t = np.arange(n) * speed / 100.0
    pos = np.zeros((n, 3, 3))
    pos[:, 0, 1] = 1.3 + 0.2 * np.sin(2 * np.pi * 0.7 * t + phase)
    pos[:, 1] = pos[:, 0] + [0.2, 0.0, 0.0]
    pos[:, 2] = pos[:, 1] + 0.3 * np.stack([np.sin(2 * np.pi * 1.1 * t + phase), -np.ones(n),
                                            np.cos(2 * np.pi * 0.5 * t + phase)], axis=1) / np.sqrt(2)
    return pos


@kernel
def temporal_frame(x: np.ndarray, now: int, expert_frame: int, tolerance: float, floats: np.ndarray,
                   ints: np.ndarray, next_i: np.ndarray, track_ints: np.ndarray, track_floats: np.ndarray,
                   all_valid: np.ndarray, ev_ints: np.ndarray, ev_floats: np.ndarray, offsets: np.ndarray,
                   weights: np.ndarray, col: np.ndarray, started: np.ndarray, bufs: np.ndarray,
                   path_state: np.ndarray, joint_ints: np.ndarray, joint_floats: np.ndarray,
                   counts: np.ndarray, flags: np.ndarray, parts: np.ndarray, planes: np.ndarray,
                   part_d: np.ndarray, tempo: np.ndarray, timing: np.ndarray) -> float:
    """One learner frame ``now`` (frames since the reset) of :class:`TemporalAnalyzer`, in place;
    returns the body's tempo.

    Steps 1–5 of the module docstring: record the body path (row J) and, with ``part_timing``,
    each part's alignment (:func:`~.part_align.part_columns`) into its joint's row; confirm
    extrema (:func:`track_sample`); match each event in its signal's column
    (:func:`event_column`) and count it as an anchor or a rejection against the joint's path
    (row ``ROW``); then per joint, parents first, the segment tempo (:func:`segment_tempo`) or
    the parent's, the still-joint rule and the verdict (:func:`timing_code`) into ``tempo`` /
    ``timing``.  Parameters and state come packed by the row constants of this module.
    """
    min_delta, time_scale, rate_hz, anchor_tol = floats[MIN_DELTA], floats[TIME_SCALE], floats[RATE], floats[ANCHOR_TOL]
    threshold, min_frames, max_frames = ints[THRESHOLD], ints[MIN_FRAMES], ints[MAX_FRAMES]
    part_timing = ints[PART_TIMING] != 0
    parents, row, anchor, match = joint_ints[PARENT], joint_ints[ROW], joint_ints[ANCHOR], joint_ints[MATCH]
    internal, evidence = joint_floats[INTERNAL], joint_floats[OWN_COST:]
    kinds, index, values, times = ev_ints[KIND], ev_ints[INDEX], ev_floats[VALUE], ev_floats[TIME]
    moving, local_moving = flags[MOVING], flags[LOCAL]
    nb = len(parents)                                   # the body's path row
    path_push(bufs[nb], path_state[nb], now, float(expert_frame))
    b = int(bufs[nb, path_state[nb, 0] + bufs.shape[1] // 2 - 1])   # as recorded: never decreasing
    part_columns(x, parts, parents, planes, part_d, joint_ints[LO:], path_state[nb, 1] > 1, b, ints[HALF],
                 ints[REACH], floats[W0], floats[W1], floats[W2], match, evidence, floats[ALPHA])
    for j in range(nb):
        if row[j] == nb:
            match[j] = b                                # not aligned on its own: the body's frame
        else:
            path_push(bufs[j], path_state[j], now, float(match[j]))
    n = track_sample(x, all_valid, threshold, min_delta, next_i, track_ints, track_floats)
    for e in range(n):
        s, at, kind = track_ints[EV_SIGNAL, e], track_ints[EV_INDEX, e], track_ints[EV_KIND, e]
        lo, hi = offsets[s], offsets[s + 1]
        j = event_column(kinds, values, times, weights, time_scale, col, lo, hi, not started[s], kind,
                         track_floats[EV_VALUE, e], at / rate_hz)
        if j < 0:
            continue
        started[s] = True
        if kind == START:
            continue
        jt, pr = s // 3, row[s // 3]
        # trusted only when of the same type and near where the joint's path put that learner frame
        if kinds[lo + j] == kind and abs(index[lo + j] - path_expert_at(bufs[pr], path_state[pr], at)) <= anchor_tol:
            anchor[jt] = max(anchor[jt], at)
            counts[ANCHORS] += 1
        else:
            counts[REJECTED] += 1
    ready = path_state[nb, 1] >= 2                      # fewer than two frames: no slope yet
    rows = len(moving)
    at_b = min(max(b, 0), rows - 1)
    for jt in range(len(tempo)):
        p, pr = parents[jt], row[jt]
        if part_timing and p >= 0 and not (local_moving[min(max(match[jt], 0), rows - 1), jt]
                                           and evidence[0, jt] < floats[EVIDENCE] * evidence[1, jt]):
            pr = -1                                     # still, or in the body's time: it moves with its parent
        v = internal[p] if pr < 0 else segment_tempo(bufs[pr], path_state[pr], min_frames, now,
                                                     max(anchor[jt], now - max_frames + 1))
        internal[jt] = v
        tempo[jt] = v if ready and moving[at_b, jt] else 1.0
        timing[jt] = timing_code(tempo[jt], tolerance)
    return segment_tempo(bufs[nb], path_state[nb], min_frames, now, now - max_frames + 1) if ready else 1.0
