"""Directive text: the largest difference said in the athlete's own body frame.

The source design's future work asked for explicit directive feedback; this turns the largest
visible arrow into a short instruction such as ``right wrist: 8 cm higher, 3 cm forward``.
The body frame comes from the learner's pose: *up* is world +Y (gravity), *left* the horizontal
direction from the right hip/shoulder to the left one, *forward* = left × up (right-handed).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..model import Arrow

_SIDE = {"r": "right", "l": "left"}


def pretty_name(name: str) -> str:
    """``r_upper_arm`` → ``right upper arm``."""
    parts = name.split("_")
    if parts and parts[0] in _SIDE:
        parts[0] = _SIDE[parts[0]]
    return " ".join(parts)


class BodyFrame:
    """Forward/left/up axes of a learner pose (J, 3) from its hips and shoulders."""

    def __init__(self, joints: Sequence[str]) -> None:
        self.pairs = [(joints.index(f"l_{p}"), joints.index(f"r_{p}"))
                      for p in ("hip", "shoulder") if f"l_{p}" in joints and f"r_{p}" in joints]

    def axes(self, pose: np.ndarray) -> np.ndarray:
        """(3, 3) rows forward, left, up in world coordinates (forward +Z, left +X when the pose
        has no usable hips or shoulders)."""
        left = np.zeros(3)
        for li, ri in self.pairs:
            v = pose[li] - pose[ri]
            if v[0] == v[0] and v[2] == v[2]:          # not NaN
                left += v
        lx, lz = left[0], left[2]
        n = (lx * lx + lz * lz) ** 0.5
        if n < 1e-9:
            return np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        lx, lz = lx / n, lz / n
        # forward = left × up with up = +Y: (−l_z, 0, l_x)
        return np.array([[-lz, 0.0, lx], [lx, 0.0, lz], [0.0, 1.0, 0.0]])


def directive(arrow: Arrow | None, axes: np.ndarray, *, min_m: float = 0.01) -> str:
    """``'right wrist: 8 cm higher, 3 cm forward'`` for ``arrow`` (the learner should move so);
    components below ``min_m`` are left out, the largest first; '' when nothing is left."""
    if arrow is None:
        return ""
    return say(arrow.name, arrow.vector, axes, min_m=min_m)


def say(name: str, vector: np.ndarray, axes: np.ndarray, *, min_m: float = 0.01) -> str:
    """The directive for a difference ``vector`` (world, metres) of body part ``name``."""
    f, l, u = (float(c) for c in axes @ vector)
    words = [(abs(u), "higher" if u > 0 else "lower"),
             (abs(f), "forward" if f > 0 else "back"),
             (abs(l), "to the left" if l > 0 else "to the right")]
    words = [(m, w) for m, w in words if m >= min_m and round(m * 100) >= 1]
    if not words:
        return ""
    words.sort(key=lambda mw: -mw[0])
    return f"{pretty_name(name)}: " + ", ".join(f"{round(m * 100):.0f} cm {w}" for m, w in words)
