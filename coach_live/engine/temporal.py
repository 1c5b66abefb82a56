"""Temporal differences: per joint, is the learner too fast or too slow for the current segment?

Composition (one :class:`TemporalAnalyzer` per learner stream, reset per repetition):

1. :class:`~.extrema.ExtremumTracker` confirms learner extrema online on all J·3 coordinate
   signals (Algorithm 2; a ``min_delta`` hysteresis, default 5 mm, keeps a still signal's
   sensor noise from making events).
2. Per signal, :class:`~.events.OnlineEventDTW` matches each confirmed learner event against
   the expert's event sequence (Table 4.1 weights, Algorithm 3 cost).  A match becomes a
   segment boundary (an *anchor*) of its joint when both events have the same type and the
   matched expert event lies within ``anchor_tol_s`` of where the frame-level alignment put
   that learner frame (a match the frame path contradicts is not trusted).
3. :class:`~.tempo.PathTempo`: the tempo of the joint's current segment, from its latest anchor
   to now, is expert duration / learner duration measured on the alignment path (least-squares
   slope); a segment younger than ``min_segment_s`` uses the last ``min_segment_s`` instead
   (the path-slope fallback), and none spans more than ``max_segment_s``.  Durations come
   from the one whole-body path, so a single limb out of time with the rest of the body is not
   singled out (only its segment boundaries are its own).
4. Rule for joints that do not move: where the expert's joint speed around the aligned frame
   (its maximum over ±0.1 s, ``profile["activity"]``) is below ``still_speed`` (default
   0.2 m/s), tempo has no meaning and is reported as 1.0 / ``ok``.  Until a joint's window
   holds two frames its tempo is 1.0 too.

Defaults (window 0.12–0.2 s) trade lag against path noise: measured through the whole
comparator on real recordings time-stretched to 0.8x / 1.25x, 91–99 % of moving joint-frames
get ``slow`` / ``fast``; with a switch from 0.8x to 1.25x mid-recording the frames just after
the switch lag (≈ 0.1 s), which costs the second half 10–13 % on a 2.5 s drop jump.

``update((k, learner (J, 3), expert_frame))`` returns exactly one ``(tempo (J,), timing (J,))``.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import maximum_filter1d

from .events import TABLE_4_1, check_kinds, event_column
from .extrema import START, ExtremumTracker, find_extrema, track_sample
from ..jit import kernel
from ..stage import Stage
from .tempo import PathTempo, path_expert_at, path_push, path_slope, timing_code

#: Half-width (s) of the window over which the expert's speed decides whether a joint moves.
ACTIVITY_HALF_WINDOW_S = 0.1


def expert_timing_profile(positions: np.ndarray, rate_hz: float, *, threshold: int = 5,
                          min_delta: float = 0.005) -> dict[str, np.ndarray]:
    """The expert's extremum sequences per signal (J·3 signals) and joint activity, as plain arrays.

    Keys: ``event_signal``, ``event_index``, ``event_kind``, ``event_value`` (events sorted by
    signal then index), ``offsets`` (J·3 + 1: signal s owns events ``offsets[s]:offsets[s+1]``),
    ``activity`` (T, J) expert joint speed, maximum over ±0.1 s (m/s), and the scalars
    ``rate_hz``, ``threshold``, ``min_delta``.
    """
    pos = np.asarray(positions, dtype=np.float64)
    t, j, _ = pos.shape
    sig = pos.reshape(t, j * 3)
    rows = []
    offsets = [0]
    for s in range(j * 3):
        ev = sorted(find_extrema(sig[:, s], threshold, min_delta), key=lambda e: e[0])
        rows.extend((s, e[0], e[1], e[2]) for e in ev)
        offsets.append(len(rows))
    arr = np.array(rows, dtype=np.float64).reshape(-1, 4)
    if t > 1:
        speed = np.linalg.norm(np.gradient(pos, axis=0), axis=2) * rate_hz
    else:
        speed = np.zeros((t, j))
    speed = np.nan_to_num(speed, nan=0.0)
    half = int(round(ACTIVITY_HALF_WINDOW_S * rate_hz))
    activity = maximum_filter1d(speed, size=2 * half + 1, axis=0, mode="nearest") if t else speed
    return {"event_signal": arr[:, 0].astype(np.int64), "event_index": arr[:, 1].astype(np.int64),
            "event_kind": arr[:, 2].astype(np.int64), "event_value": arr[:, 3],
            "offsets": np.array(offsets, dtype=np.int64), "activity": activity,
            "rate_hz": np.array(float(rate_hz)), "threshold": np.array(int(threshold)),
            "min_delta": np.array(float(min_delta))}


class TemporalAnalyzer(Stage):
    """Per-joint tempo and fast/slow/ok timing of a learner stream against an expert profile.

    One frame is one call of the compiled :func:`temporal_frame`, on the state arrays of the
    extremum tracker, of every signal's event-DTW column (one flat array over the profile's
    ``offsets``) and of the path buffer.
    """

    def __init__(self, profile: dict[str, np.ndarray], rate_hz: float, n_joints: int, *,
                 threshold: int = 5, tolerance: float = 0.15, weights: np.ndarray | None = None,
                 min_delta: float = 0.005, still_speed: float = 0.2, min_segment_s: float = 0.12,
                 max_segment_s: float = 0.2, anchor_tol_s: float = 0.1, time_scale: float = 1.0):
        self.profile = profile
        self.rate_hz = float(rate_hz)
        self.n_joints = int(n_joints)
        self.threshold = int(threshold)
        self.tolerance = float(tolerance)
        self.weights = np.ascontiguousarray(TABLE_4_1 if weights is None else weights, dtype=np.float64)
        self.min_delta = float(min_delta)
        self.still_speed = float(still_speed)
        self.time_scale = float(time_scale)
        self.anchor_tol = anchor_tol_s * self.rate_hz
        activity = np.asarray(profile["activity"], dtype=np.float64)
        self._moving = np.ascontiguousarray(activity >= self.still_speed)   # (T, J): the expert joint moves there
        offsets = np.ascontiguousarray(profile["offsets"], dtype=np.int64)
        if len(offsets) != self.n_joints * 3 + 1:
            raise ValueError(f"timing profile has {len(offsets) - 1} signals, expected {self.n_joints * 3}")
        self._offsets = offsets
        self._kinds = np.ascontiguousarray(profile["event_kind"], dtype=np.int64)
        self._index = np.ascontiguousarray(profile["event_index"], dtype=np.int64)
        self._values = np.ascontiguousarray(profile["event_value"], dtype=np.float64)
        self._times = self._index / self.rate_hz
        check_kinds(self._kinds, self.weights)
        if offsets[0] != 0 or np.any(np.diff(offsets) < 0) or offsets[-1] != len(self._kinds) \
                or not len(self._kinds) == len(self._index) == len(self._values):
            raise ValueError("timing profile events do not match its offsets; rebuild the expert")
        if self._moving.shape[1:] != (self.n_joints,):
            raise ValueError(f"timing profile activity has shape {activity.shape}, expected (T, {self.n_joints})")
        self._tracker = ExtremumTracker(self.n_joints * 3, self.threshold, self.min_delta)
        # the path must still hold a learner frame when its event is confirmed (threshold later, or more)
        hold = int(round(max(max_segment_s * self.rate_hz, 4 * self.threshold + 2)))
        self._path = PathTempo(int(round(min_segment_s * self.rate_hz)), hold)
        self._max_frames = int(round(max_segment_s * self.rate_hz))
        self.reset()

    def reset(self) -> None:
        self._tracker.reset()
        self._path.reset()
        self._col = np.zeros(len(self._kinds))          # every signal's event-DTW column, by offsets
        self._started = np.zeros(self.n_joints * 3, dtype=bool)   # the signal's column exists
        self._k0: int | None = None
        self._anchor = np.full(self.n_joints, -10 ** 9, dtype=np.int64)
        self._counts = np.zeros(2, dtype=np.int64)     # accepted / rejected event matches
        t, p = self._tracker, self._path
        # the kernel's state arguments, bound once per reset (the arrays are updated in place)
        self._kernel_args = (
            t.threshold, t.min_delta, t._i, t._prev, t._prev_i, t._run, t._run_at, t._run_val, t._trend,
            t._ev_signal, t._ev_index, t._ev_kind, t._ev_value, t._all_valid,
            self._kinds, self._values, self._times, self._index, self._offsets, self.weights, self.time_scale,
            self._col, self._started, self.rate_hz, self.anchor_tol,
            p._buf, p._state, p.min_frames, self._max_frames, self._anchor, self._counts, self._moving)

    @property
    def anchors(self) -> int:
        """Accepted event matches (segment boundaries) since the last reset."""
        return int(self._counts[0])

    @property
    def rejected(self) -> int:
        """Event matches the frame path contradicted since the last reset."""
        return int(self._counts[1])

    def set_tolerance(self, tolerance: float) -> None:
        """Change the ok band (1 ± tolerance) at run time."""
        self.tolerance = float(tolerance)

    def update(self, item: tuple[int, np.ndarray, int]) -> list[tuple[np.ndarray, np.ndarray]]:
        k, learner, expert_frame = item
        if self._k0 is None:
            self._k0 = int(k)
        x = np.asarray(learner, dtype=np.float64).reshape(self.n_joints * 3)
        tempo = np.empty(self.n_joints)
        timing = np.empty(self.n_joints, dtype=np.int8)
        temporal_frame(x, int(k) - self._k0, float(expert_frame), self.tolerance, *self._kernel_args, tempo, timing)
        return [(tempo, timing)]

    @classmethod
    def _unit_test_params(cls) -> list[dict]:
        pos = _demo_positions(300, 1.0, 0.0)
        profile = expert_timing_profile(pos, 100.0)
        return [{"profile": profile, "rate_hz": 100.0, "n_joints": pos.shape[1]},
                {"profile": profile, "rate_hz": 100.0, "n_joints": pos.shape[1], "threshold": 3,
                 "tolerance": 0.1, "min_delta": 0.0}]

    @classmethod
    def _conformance_inputs(cls, params: dict, n: int, rng: np.random.Generator) -> list:
        speed = float(rng.uniform(0.7, 1.4))
        pos = _demo_positions(n, speed, float(rng.uniform(0, 1)))
        pos += rng.normal(0, 0.001, pos.shape)
        expert_n = len(params["profile"]["activity"])
        return [(k, pos[k], int(min(round(k * speed), expert_n - 1))) for k in range(n)]


def _demo_positions(n: int, speed: float, phase: float) -> np.ndarray:
    """A small 3-joint periodic motion at ``speed`` × the base tempo (conformance inputs)."""
    t = np.arange(n)[:, None] * speed / 100.0
    pos = np.zeros((n, 3, 3))
    pos[:, 0, 1] = 1.0 + 0.2 * np.sin(2 * np.pi * 0.7 * t[:, 0] + phase)
    pos[:, 1, 0] = 0.3 * np.sin(2 * np.pi * 1.1 * t[:, 0] + phase)
    pos[:, 2, 2] = 0.25 * np.cos(2 * np.pi * 0.5 * t[:, 0] + phase)
    return pos


@kernel
def temporal_frame(x: np.ndarray, now: int, expert_frame: float, tolerance: float, threshold: int,
                   min_delta: float, next_i: np.ndarray, prev: np.ndarray, prev_i: np.ndarray,
                   run: np.ndarray, run_at: np.ndarray, run_val: np.ndarray, trend: np.ndarray,
                   ev_signal: np.ndarray, ev_index: np.ndarray, ev_kind: np.ndarray, ev_value: np.ndarray,
                   all_valid: np.ndarray, kinds: np.ndarray, values: np.ndarray, times: np.ndarray,
                   index: np.ndarray, offsets: np.ndarray, weights: np.ndarray, time_scale: float,
                   col: np.ndarray, started: np.ndarray, rate_hz: float, anchor_tol: float,
                   buf: np.ndarray, path_state: np.ndarray, min_frames: int, max_frames: int,
                   anchor: np.ndarray, counts: np.ndarray, moving: np.ndarray,
                   tempo: np.ndarray, timing: np.ndarray) -> None:
    """One learner frame ``now`` (frames since the reset) of :class:`TemporalAnalyzer`, in place.

    Steps 1–4 of the module docstring: record the path, confirm extrema (:func:`track_sample`),
    match each event in its signal's column (:func:`event_column`) and count it as an anchor or
    a rejection, then per joint the segment slope (:func:`path_slope`), the still-joint rule
    and the verdict (:func:`timing_code`) into ``tempo`` / ``timing``.
    """
    path_push(buf, path_state, now, expert_frame)
    n = track_sample(x, all_valid, threshold, min_delta, next_i, prev, prev_i, run, run_at, run_val,
                     trend, ev_signal, ev_index, ev_kind, ev_value)
    for e in range(n):
        s, at, kind = ev_signal[e], ev_index[e], ev_kind[e]
        lo, hi = offsets[s], offsets[s + 1]
        j = event_column(kinds, values, times, weights, time_scale, col, lo, hi, not started[s], kind,
                         ev_value[e], at / rate_hz)
        if j < 0:
            continue
        started[s] = True
        if kind == START:
            continue
        # trusted only when of the same type and near where the frame path put that learner frame
        if kinds[lo + j] == kind and abs(index[lo + j] - path_expert_at(buf, path_state, at)) <= anchor_tol:
            anchor[s // 3] = max(anchor[s // 3], at)
            counts[0] += 1
        else:
            counts[1] += 1
    ready = path_state[1] >= 2                          # fewer than two frames: no slope yet
    rows = len(moving)
    row = min(max(int(expert_frame), 0), rows - 1)
    for jt in range(len(tempo)):
        v = 1.0
        if ready and rows > 0 and moving[row, jt]:
            v = path_slope(buf, path_state, min_frames, now, max(anchor[jt], now - max_frames + 1))
        tempo[jt] = v
        timing[jt] = timing_code(v, tolerance)
