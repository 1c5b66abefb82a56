"""Sample rate and timestamps of a recording: the rate read off timestamps, and the rules every
reader applies before a recording becomes an expert or a learner.

The engine divides by the rate and searches the time column; a rate of 0, a NaN time or a
time that does not increase would surface later as a traceback in ``compare`` or the live
engine, so readers refuse them at load with :func:`check_timing`.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import FormatError


def rate_from_times(times: np.ndarray, default: float = 0.0) -> float:
    """1 / the median time step (Hz), robust to a few dropped or jittered frames; ``default``
    when there are fewer than two samples or the times do not increase."""
    steps = np.diff(np.asarray(times, dtype=np.float64))
    step = float(np.median(steps)) if len(steps) else 0.0
    return 1.0 / step if step > 0 else default


def check_rate(rate_hz: float, where: str) -> None:
    """FormatError unless ``rate_hz`` is a finite, positive number (``where`` names the file)."""
    if not (isinstance(rate_hz, (int, float, np.floating, np.integer)) and math.isfinite(rate_hz) and rate_hz > 0):
        raise FormatError(f"cannot read '{where}': sample rate {rate_hz} Hz is not a positive number; "
                          "fix the file's rate")


def check_timing(times: np.ndarray, rate_hz: float, where: str) -> None:
    """FormatError unless ``times`` are finite and strictly increasing (frames are counted from 1
    in messages), then :func:`check_rate`."""
    t = np.asarray(times, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        what = "every time is" if bad.size == t.size else f"the time of frame {bad[0] + 1} is"
        raise FormatError(f"cannot read '{where}': {what} missing or not a number; fix the time column")
    back = np.flatnonzero(np.diff(t) <= 0)
    if back.size:
        k = int(back[0])
        raise FormatError(f"cannot read '{where}': time does not increase at frame {k + 2} "
                          f"({t[k]:g} s, then {t[k + 1]:g} s); sort the frames or remove duplicates")
    check_rate(rate_hz, where)
