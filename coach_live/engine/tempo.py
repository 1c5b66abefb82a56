"""Tempo of the learner against the expert, and its too-fast / too-slow verdict.

Tempo = expert duration / learner duration of the same stretch of motion: above 1 the learner
is faster than the expert.  A segment is a stretch between matched events (event-level DTW);
its duration ratio is measured on the frame-level alignment path, as the least-squares slope
of the aligned expert frame against the learner frame over the segment so far.  A segment that
is still shorter than ``min_frames`` is measured over the last ``min_frames`` frames instead,
and no window is longer than ``max_frames`` (a fresh change of tempo then shows within it).
"""

from __future__ import annotations

import numpy as np

from ..model import TIMING_FAST, TIMING_OK, TIMING_SLOW

assert (TIMING_FAST, TIMING_SLOW, TIMING_OK) == (1, -1, 0), "classify() relies on these codes"


def classify(tempo: np.ndarray, tolerance: float) -> np.ndarray:
    """``TIMING_FAST`` above ``1 + tolerance``, ``TIMING_SLOW`` below ``1 − tolerance``, else OK (int8)."""
    tempo = np.asarray(tempo, dtype=np.float64)
    # the codes are +1 / -1 / 0, so the verdict is (faster) − (slower); NaN is neither
    return np.subtract(tempo > 1.0 + tolerance, tempo < 1.0 - tolerance, dtype=np.int8)


class PathTempo:
    """Ring buffer of the alignment path (one entry per learner frame, consecutive) and per-joint
    least-squares slopes over the last m frames, from suffix sums (O(W) per frame for all joints)."""

    def __init__(self, min_frames: int, max_frames: int):
        self.min_frames = max(2, int(min_frames))
        self.max_frames = max(self.min_frames, int(max_frames))
        m = np.arange(self.max_frames + 1, dtype=np.float64)   # window of m frames: x = -(m-1) .. 0
        self._sx = -m * (m - 1) / 2.0
        self._sxx = (m - 1) * m * (2 * m - 1) / 6.0
        self._den = m * self._sxx - self._sx * self._sx     # the least-squares denominator per m
        self._x_back = -np.arange(self.max_frames, dtype=np.float64)   # x of the newest, next newest, ...
        self.reset()

    def reset(self) -> None:
        # every value is written twice, at pos and pos + W, so the last W are one contiguous slice
        self._buf = np.zeros(2 * self.max_frames)
        self._pos = 0
        self._count = 0
        self._last = -1

    def push(self, learner_frame: int, expert_frame: float) -> None:
        """Record the aligned expert frame of the next learner frame (frames must be consecutive)."""
        w = self.max_frames
        self._buf[self._pos] = self._buf[self._pos + w] = expert_frame
        self._pos = (self._pos + 1) % w
        self._count = min(self._count + 1, w)
        self._last = int(learner_frame)

    @property
    def ready(self) -> bool:
        """Two frames or more recorded: every slope is finite."""
        return self._count >= 2

    def _newest_first(self) -> np.ndarray:
        return self._buf[self._pos:self._pos + self.max_frames][::-1]

    def expert_at(self, learner_frame: int) -> float | None:
        """The aligned expert frame recorded for ``learner_frame`` (None if no longer held)."""
        back = self._last - int(learner_frame)
        if not 0 <= back < self._count:
            return None
        return float(self._buf[self._pos + self.max_frames - 1 - back])     # _newest_first()[back]

    def slopes(self, now: int, segment_start: np.ndarray) -> np.ndarray:
        """Slope d(expert)/d(learner) per joint over ``[start_j, now]`` (NaN with < 2 frames)."""
        if self._count < 2:
            return np.full(len(segment_start), np.nan)
        m = np.minimum(np.maximum(now - segment_start + 1, self.min_frames),
                       min(self.max_frames, self._count))
        e = self._newest_first()
        last = m - 1
        sum_e = np.cumsum(e)[last]
        sum_xe = np.cumsum(self._x_back * e)[last]
        sx = self._sx[m]
        return (m * sum_xe - sx * sum_e) / self._den[m]
