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
    least-squares slopes over the last m frames.

    The least-squares slope over the newest m frames is a fixed linear combination of them,
    ``Σ_b (m·x_b − Σx) / (m·Σx² − (Σx)²) · e_b`` with x_b = −b for the b-th newest frame, so the
    weights of every window length are precomputed as rows of one matrix and one product gives
    the slope of every length at once; each joint then picks its own (O(W²) per frame, W ≈ 20).
    """

    def __init__(self, min_frames: int, max_frames: int):
        self.min_frames = max(2, int(min_frames))
        self.max_frames = w = max(self.min_frames, int(max_frames))
        weights = np.zeros((w + 1, w))                 # row m: the weights of the newest m frames
        for m in range(2, w + 1):
            x = -np.arange(m, dtype=np.float64)
            sx, sxx = x.sum(), (x * x).sum()
            weights[m, :m] = (m * x - sx) / (m * sxx - sx * sx)
        self._weights = np.ascontiguousarray(weights[:, ::-1])   # columns oldest → newest, as stored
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

    def expert_at(self, learner_frame: int) -> float | None:
        """The aligned expert frame recorded for ``learner_frame`` (None if no longer held)."""
        back = self._last - int(learner_frame)
        if not 0 <= back < self._count:
            return None
        return float(self._buf[self._pos + self.max_frames - 1 - back])

    def slopes(self, now: int, segment_start: np.ndarray) -> np.ndarray:
        """Slope d(expert)/d(learner) per joint over ``[start_j, now]`` (NaN with < 2 frames)."""
        if self._count < 2:
            return np.full(len(segment_start), np.nan)
        m = np.maximum((now + 1) - segment_start, self.min_frames)
        np.minimum(m, self._count, out=m)              # the window never exceeds what is held (≤ W)
        every = self._weights @ self._buf[self._pos:self._pos + self.max_frames]
        return every[m]
