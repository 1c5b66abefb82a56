"""Tempo of the learner against the expert, and its too-fast / too-slow verdict.

Tempo = expert duration / learner duration of the same stretch of motion: above 1 the learner
is faster than the expert.  A segment is a stretch between matched events (event-level DTW);
its duration ratio is measured on an alignment path (the whole body's, or a body part's), as
the least-squares slope of the aligned expert frame against the learner frame over the segment
so far.  A segment that is still shorter than ``min_frames`` is measured over the last
``min_frames`` frames instead, and no window is longer than ``max_frames`` (a fresh change of
tempo then shows within it).

A tempo is a ratio of durations, so it is positive.  Two rules keep it so:

- the recorded path never goes back (:func:`path_push` keeps the running maximum).  A live
  match is the open-end argmin, or a fixed-lag backtrack from it, and both may retreat when a
  learner holds a pose that earlier expert frames fit better (squats1 against an expert cut
  from its first squat: the reported expert frame fell from 123 to 116 over 28 frames at the
  bottom of the second squat, and the slope there read −0.93).  Within one alignment the
  expert does not run backwards; a retreat only says the learner has not advanced since;
- a window of m frames over which the path did not advance reads ``1/m`` (the slowest tempo m
  frames can tell from a stop), not 0 (:func:`segment_tempo`).
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import kernel
from ..model import TIMING_FAST, TIMING_OK, TIMING_SLOW

assert (TIMING_FAST, TIMING_SLOW, TIMING_OK) == (1, -1, 0), "classify() relies on these codes"


def classify(tempo: np.ndarray, tolerance: float) -> np.ndarray:
    """``TIMING_FAST`` above ``1 + tolerance``, ``TIMING_SLOW`` below ``1 − tolerance``, else OK (int8)."""
    tempo = np.asarray(tempo, dtype=np.float64)
    out = np.empty(tempo.shape, dtype=np.int8)
    classify_into(tempo.reshape(-1), float(tolerance), out.reshape(-1))
    return out


class PathTempo:
    """Ring buffer of one alignment path (one entry per learner frame, consecutive) and per-joint
    tempos: least-squares slopes over the last m frames (:func:`segment_tempo`).

    With the newest m entries e_0 (oldest) … e_{m−1} the least-squares slope is
    ``Σ_b (2b − m + 1)·(e_b − e_0) / ((m − 1)·m·(m + 1)/6)`` (:func:`path_slope`, O(m) per joint):
    integer coefficients and an integer divisor, so for the integer expert frames the aligner
    gives, the sum is exact and the slope is the exact ratio rounded once — a tempo exactly on
    the ok band's edge (1 ± tolerance) is decided the same way on every machine.  State is plain
    arrays, so the temporal analyser's frame kernel runs the same kernels on it.
    """

    def __init__(self, min_frames: int, max_frames: int):
        self.min_frames = max(2, int(min_frames))
        self.max_frames = max(self.min_frames, int(max_frames))
        self.reset()

    def reset(self) -> None:
        # every value is written twice, at pos and pos + W, so the last W are one contiguous slice
        self._buf = np.zeros(2 * self.max_frames)
        self._state = np.array([0, 0, -1], dtype=np.int64)    # next position, frames held, last learner frame

    def push(self, learner_frame: int, expert_frame: float) -> None:
        """Record the aligned expert frame of the next learner frame (frames must be consecutive;
        a frame below the last one recorded is recorded as that one)."""
        path_push(self._buf, self._state, int(learner_frame), float(expert_frame))

    @property
    def ready(self) -> bool:
        """Two frames or more recorded: every slope is finite."""
        return bool(self._state[1] >= 2)

    def expert_at(self, learner_frame: int) -> float | None:
        """The aligned expert frame recorded for ``learner_frame`` (None if no longer held)."""
        e = path_expert_at(self._buf, self._state, int(learner_frame))
        return None if math.isnan(e) else e

    def tempos(self, now: int, segment_start: np.ndarray) -> np.ndarray:
        """:func:`segment_tempo` per joint over ``[start_j, now]`` (NaN with < 2 frames)."""
        start = np.ascontiguousarray(segment_start, dtype=np.int64)
        out = np.empty(len(start))
        path_tempos(self._buf, self._state, self.min_frames, int(now), start, out)
        return out


@kernel
def timing_code(tempo: float, tolerance: float) -> int:
    """One tempo's verdict: +1 fast, −1 slow, 0 ok (NaN is neither)."""
    return int(tempo > 1.0 + tolerance) - int(tempo < 1.0 - tolerance)


@kernel
def classify_into(tempo: np.ndarray, tolerance: float, out: np.ndarray) -> None:
    """:func:`timing_code` of every element of ``tempo`` into ``out`` (int8)."""
    for i in range(len(tempo)):
        out[i] = timing_code(tempo[i], tolerance)


@kernel
def path_push(buf: np.ndarray, state: np.ndarray, learner_frame: int, expert_frame: float) -> None:
    """:meth:`PathTempo.push` on its arrays (``state`` = next position, frames held, last frame)."""
    w = len(buf) // 2
    pos = state[0]
    if state[1] > 0 and expert_frame < buf[pos + w - 1]:     # never back: see the module docstring
        expert_frame = buf[pos + w - 1]
    buf[pos] = expert_frame
    buf[pos + w] = expert_frame
    state[0] = (pos + 1) % w
    state[1] = min(state[1] + 1, w)
    state[2] = learner_frame


@kernel
def path_expert_at(buf: np.ndarray, state: np.ndarray, learner_frame: int) -> float:
    """The expert frame recorded for ``learner_frame``; NaN when it is no longer (or not yet) held."""
    back = state[2] - learner_frame
    if back < 0 or back >= state[1]:
        return np.nan
    return buf[state[0] + len(buf) // 2 - 1 - back]


@kernel
def path_slope(buf: np.ndarray, state: np.ndarray, min_frames: int, now: int, start: int) -> float:
    """Least-squares slope over ``[start, now]``, at least ``min_frames`` and at most what is
    held (NaN with fewer than two frames held); see :class:`PathTempo` for the form."""
    held = state[1]
    if held < 2:
        return np.nan
    m = min(max(now + 1 - start, min_frames), held)
    oldest = state[0] + len(buf) // 2 - m            # buf[oldest:oldest + m]: the newest m, oldest first
    e0 = buf[oldest]
    acc = 0.0
    for b in range(m):
        acc += (2 * b - m + 1) * (buf[oldest + b] - e0)
    return acc / ((m - 1) * m * (m + 1) // 6)


@kernel
def segment_tempo(buf: np.ndarray, state: np.ndarray, min_frames: int, now: int, start: int) -> float:
    """The tempo of segment ``[start, now]``: :func:`path_slope` over its m frames, at least
    ``1/m`` (a path that did not advance; see the module docstring).  NaN with < 2 frames held."""
    slope = path_slope(buf, state, min_frames, now, start)
    if state[1] < 2:
        return slope
    floor = 1.0 / min(max(now + 1 - start, min_frames), state[1])
    return slope if slope > floor else floor


@kernel
def path_tempos(buf: np.ndarray, state: np.ndarray, min_frames: int, now: int, segment_start: np.ndarray,
                out: np.ndarray) -> None:
    """:func:`segment_tempo` of every joint's segment start into ``out``."""
    for j in range(len(segment_start)):
        out[j] = segment_tempo(buf, state, min_frames, now, segment_start[j])
