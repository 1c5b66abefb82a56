"""Shared helpers of the formats tests: cached loads of the real optical files, anatomy checks."""

from __future__ import annotations

import functools
import warnings

import numpy as np

from conftest import shared_file

from coach_live.io import load_markers, load_motion

#: Human ranges (metres) for the median length of each bone; wide enough for approximate centres.
BONE_RANGES = {
    ("r_hip", "r_knee"): (0.30, 0.56), ("l_hip", "l_knee"): (0.30, 0.56),
    ("r_knee", "r_ankle"): (0.28, 0.56), ("l_knee", "l_ankle"): (0.28, 0.56),
    ("r_shoulder", "r_elbow"): (0.20, 0.45), ("l_shoulder", "l_elbow"): (0.20, 0.45),
    ("r_elbow", "r_wrist"): (0.18, 0.40), ("l_elbow", "l_wrist"): (0.18, 0.40),
    ("r_hip", "l_hip"): (0.10, 0.32), ("chest", "pelvis"): (0.35, 0.70),
    ("chest", "head"): (0.08, 0.35),
}


@functools.lru_cache(maxsize=None)
def motion(relative: str, **kw):
    return load_motion(shared_file("optical/" + relative), **kw)


@functools.lru_cache(maxsize=None)
def markers(relative: str, max_gap_s: float = 0.1):
    return load_markers(shared_file("optical/" + relative), max_gap_s=max_gap_s)


def median_pose(m) -> dict[str, np.ndarray]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(m.positions, axis=0)
    return dict(zip(m.joints, med))


def bone_length(m, a: str, b: str) -> float:
    d = np.linalg.norm(m.joint(a) - m.joint(b), axis=1)
    return float(np.nanmedian(d))
