"""Gap filling: short interior gaps of a marker are bridged by a cubic spline and flagged.

A gap is a run of invalid samples with valid samples on both sides.  Runs of at most
``max_frames`` samples are filled with a cubic spline through the marker's valid samples (the
trajectory is smooth at mocap rates over 0.1 s); longer gaps, and gaps at the start or end of
the recording (nothing to interpolate towards), stay invalid.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline


def fill_gaps(points: np.ndarray, valid: np.ndarray, max_frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (points, valid, filled) with short gaps filled; ``filled`` marks the new samples.

    ``points`` (T, M, 3) and ``valid`` (T, M) are not modified.
    """
    pts = points.copy()
    ok = valid.copy()
    filled = np.zeros_like(valid)
    if max_frames < 1:
        return pts, ok, filled
    for m in range(valid.shape[1]):
        idx = np.flatnonzero(valid[:, m])
        if len(idx) < 2:
            continue
        step = np.diff(idx)
        short = (step > 1) & (step - 1 <= max_frames)
        if not short.any():
            continue
        targets = np.concatenate([np.arange(a + 1, b) for a, b in zip(idx[:-1][short], idx[1:][short])])
        with np.errstate(over="ignore", invalid="ignore"):
            if len(idx) == 2:  # two valid samples: a straight line is the only cubic they define
                w = (targets - idx[0]) / (idx[1] - idx[0])
                values = points[idx[0], m] + w[:, None] * (points[idx[1], m] - points[idx[0], m])
            else:
                try:
                    values = CubicSpline(idx, points[idx, m], axis=0)(targets)
                except ValueError:  # its slopes overflow (a corrupt 1e308 sample): nothing to bridge
                    continue
        good = np.isfinite(values).all(axis=1)        # a spline that overflowed fills nothing there
        pts[targets[good], m] = values[good]
        ok[targets[good], m] = True
        filled[targets[good], m] = True
    return pts, ok, filled

