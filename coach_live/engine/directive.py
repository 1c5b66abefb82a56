"""Directive text: the largest difference said in the athlete's own body frame.

The source design's future work asked for explicit directive feedback; this turns the largest
visible arrow into a short instruction such as ``right wrist: 8 cm higher, 3 cm forward``.
The body frame comes from the learner's pose: *up* is world +Y (gravity), *left* the horizontal
direction from the right hip/shoulder to the left one, *forward* = left × up (right-handed).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..jit import kernel

_SIDE = {"r": "right", "l": "left"}


def pretty_name(name: str) -> str:
    """``r_upper_arm`` → ``right upper arm``."""
    parts = name.split("_")
    if parts and parts[0] in _SIDE:
        parts[0] = _SIDE[parts[0]]
    return " ".join(parts)


#: Words of the three body axes, by sign: code 2·axis + (0 positive, 1 negative); axes up, forward, left.
_WORDS = ("higher", "lower", "forward", "back", "to the left", "to the right")

#: Texts already said, by (name, words): a live directive repeats for many frames.  Bounded.
_TEXTS: dict[tuple, str] = {}
_MAX_TEXTS = 4096


class BodyFrame:
    """Forward/left/up axes of a learner pose (J, 3) from its hips and shoulders."""

    def __init__(self, joints: Sequence[str]) -> None:
        pairs = [(joints.index(f"l_{p}"), joints.index(f"r_{p}"))
                 for p in ("hip", "shoulder") if f"l_{p}" in joints and f"r_{p}" in joints]
        self._left = np.array([li for li, _ in pairs], dtype=np.int64)
        self._right = np.array([ri for _, ri in pairs], dtype=np.int64)

    def axes(self, pose: np.ndarray) -> np.ndarray:
        """(3, 3) rows forward, left, up in world coordinates (forward +Z, left +X when the pose
        has no usable hips or shoulders)."""
        out = np.empty((3, 3))
        _body_axes(pose, self._left, self._right, out)
        return out

    def largest(self, names: Sequence[str], pose: np.ndarray, vectors: np.ndarray, lengths: np.ndarray,
                visible: np.ndarray, *, min_m: float = 0.01) -> str:
        """The directive for the longest visible of ``vectors`` (G, 3) of parts ``names`` on
        ``pose``, said in its body frame; '' when none is visible or nothing is left to say."""
        g, *words = _largest_words(pose, self._left, self._right, vectors, lengths, visible, min_m)
        return _text(names[g], tuple(words)) if g >= 0 else ""


@kernel
def _body_axes(pose: np.ndarray, left: np.ndarray, right: np.ndarray, out: np.ndarray) -> None:
    """Rows forward, left, up into ``out`` (3, 3); *left* is the horizontal sum of the right-to-left
    hip and shoulder vectors that are not NaN, forward = left × up with up = +Y: (−l_z, 0, l_x)."""
    lx = lz = 0.0
    for p in range(len(left)):
        vx = pose[left[p], 0] - pose[right[p], 0]
        vz = pose[left[p], 2] - pose[right[p], 2]
        if vx == vx and vz == vz:
            lx += vx
            lz += vz
    n = (lx * lx + lz * lz) ** 0.5
    out[:] = 0.0
    out[2, 1] = 1.0
    if n < 1e-9:
        out[0, 2] = out[1, 0] = 1.0
        return
    lx, lz = lx / n, lz / n
    out[0, 0], out[0, 2] = -lz, lx
    out[1, 0], out[1, 2] = lx, lz


@kernel
def _words(f: float, l: float, u: float, min_m: float) -> tuple[int, int, int, int, int, int, int]:
    """(count, cm₀, word₀, cm₁, word₁, cm₂, word₂): the body-frame components of at least
    ``min_m`` (and 1 cm once rounded), largest first (ties in the order up, forward, left),
    in whole cm with their word codes (see ``_WORDS``); unused pairs are 0."""
    mags = np.array([abs(u), abs(f), abs(l)])
    codes = np.array([0 if u > 0 else 1, 2 if f > 0 else 3, 4 if l > 0 else 5])
    order = np.argsort(-mags, kind="mergesort")
    out = np.zeros(6, dtype=np.int64)
    n = 0
    for a in order:
        cm = int(np.rint(mags[a] * 100.0))
        if mags[a] >= min_m and cm >= 1:
            out[2 * n], out[2 * n + 1] = cm, codes[a]
            n += 1
    return n, out[0], out[1], out[2], out[3], out[4], out[5]


@kernel
def _largest_words(pose: np.ndarray, left: np.ndarray, right: np.ndarray, vectors: np.ndarray,
                   lengths: np.ndarray, visible: np.ndarray,
                   min_m: float) -> tuple[int, int, int, int, int, int, int, int]:
    """(g, *_words) for the longest visible arrow g (the first of equals; −1 when none)."""
    g, best = -1, -1.0
    for i in range(len(lengths)):
        if visible[i] and lengths[i] > best:
            g, best = i, lengths[i]
    if g < 0:
        return -1, 0, 0, 0, 0, 0, 0, 0
    axes = np.empty((3, 3))
    _body_axes(pose, left, right, axes)
    c = np.zeros(3)
    for r in range(3):
        c[r] = axes[r, 0] * vectors[g, 0] + axes[r, 1] * vectors[g, 1] + axes[r, 2] * vectors[g, 2]
    n, c0, w0, c1, w1, c2, w2 = _words(c[0], c[1], c[2], min_m)
    return g, n, c0, w0, c1, w1, c2, w2


def _text(name: str, words: tuple[int, ...]) -> str:
    """``'right wrist: 8 cm higher, 3 cm forward'`` from a ``_words`` tuple ('' for no words)."""
    key = (name, words)
    text = _TEXTS.get(key)
    if text is None:
        n = words[0]
        text = "" if not n else f"{pretty_name(name)}: " + ", ".join(
            f"{words[1 + 2 * i]} cm {_WORDS[words[2 + 2 * i]]}" for i in range(n))
        if len(_TEXTS) < _MAX_TEXTS:
            _TEXTS[key] = text
    return text

