"""Get the engine's compiled kernels ready before live frames arrive.

The per-frame kernels (``coach_live.jit``) are compiled the first time they run on a machine
(seconds) and loaded from numba's on-disk cache after that (tens of milliseconds).  Either way
the cost must not land on an athlete's first frames, so the engine process streams a short
stretch of the expert's own motion through a throwaway :class:`Comparator` when it loads an
expert, and encodes its feedback: every kernel the live path uses is then ready, including the
ones for a joint missing from a frame and the feedback encoder's (:mod:`coach_live.wire_kernels`).
"""

from __future__ import annotations

import time

import numpy as np

from .. import wire
from ..model import Frame
from .comparator import Comparator
from .config import EngineConfig
from .expert import Expert


def warm_up(expert: Expert, config: EngineConfig | None = None) -> float:
    """Run the calibration window plus a second of ``expert`` (looped if shorter) through a
    throwaway comparator, a few frames with one joint missing, and encode its feedback; returns
    the seconds it took."""
    t0 = time.perf_counter()
    comp = Comparator(expert, config)
    rate = expert.rate_hz
    n = int(comp.config.calibration_s * rate) + int(rate) + 2 * comp.config.lag + 10
    pos = np.nan_to_num(expert.positions)
    valid = np.ones(len(expert.joints), dtype=bool)
    gap = valid.copy()
    gap[-1] = False
    for k in range(n):
        missing = n - 8 <= k < n - 4
        p = pos[k % len(pos)].copy()
        if missing:
            p[-1] = np.nan
        for fb in comp.update(Frame("warm-up", k, k / rate, 0, expert.joints, p, gap if missing else valid)):
            wire.encode_feedback(fb)
    for fb in comp.finish():
        wire.encode_feedback(fb)
    return time.perf_counter() - t0
