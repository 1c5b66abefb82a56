"""A real learner with one known, planted spatial difference: the right wrist raised."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from coach_live.engine.expert import Expert
from coach_live.model import Motion


def _turn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation taking unit vector ``a`` to unit vector ``b`` about their common normal."""
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * kx @ kx


def raise_wrist(motion: Motion, expert: Expert, frames: slice, metres: float) -> tuple[Motion, np.ndarray]:
    """``motion`` with its right forearm turned up about the elbow over ``frames`` so that, on the
    expert's forearm length, the right wrist is ``metres`` higher (its horizontal position follows
    the turn; no bone changes length, the wrist is OpenCap's last joint of the arm).  Returns the
    learner and the expected wrist difference expert − learner per frame (zero outside ``frames``)."""
    j = motion.joints
    el, wr = j.index("r_elbow"), j.index("r_wrist")
    length = float(np.linalg.norm(expert.positions[0, wr] - expert.positions[0, el]))   # canonical forearm
    pos = motion.positions.copy()
    want = np.zeros((motion.n_frames, 3))
    for k in range(*frames.indices(motion.n_frames)):
        v = motion.positions[k, wr] - motion.positions[k, el]
        u = v / np.linalg.norm(v)
        uy = u[1] + metres / length
        up = np.array([u[0], 0.0, u[2]]) * np.sqrt(1 - uy ** 2) / np.sqrt(1 - u[1] ** 2)
        up[1] = uy
        pos[k, wr] = motion.positions[k, el] + _turn(u, up) @ v
        want[k] = length * (u - up)
    return replace(motion, positions=pos, meta=dict(motion.meta)), want
