"""The sample rate of a recording whose file does not state one: from its timestamps."""

from __future__ import annotations

import numpy as np


def rate_from_times(times: np.ndarray, default: float = 0.0) -> float:
    """1 / the median time step (Hz), robust to a few dropped or jittered frames; ``default``
    when there are fewer than two samples or the times do not increase."""
    steps = np.diff(np.asarray(times, dtype=np.float64))
    step = float(np.median(steps)) if len(steps) else 0.0
    return 1.0 / step if step > 0 else default
