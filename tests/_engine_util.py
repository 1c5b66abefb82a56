"""Helpers for the engine tests (engine-compose): real-data learners with known, planted differences."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from coach_live.model import Motion


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation matrix about unit ``axis``."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def descendants(joints: tuple[str, ...], root: str) -> list[str]:
    """``root``'s descendants among ``joints`` (the joints that move with it)."""
    from coach_live.model import Skeleton

    sk = Skeleton(joints)
    out = []
    for j in joints:
        p = sk.parent(j)
        while p is not None:
            if p == root:
                out.append(j)
                break
            p = sk.parent(p)
    return out


def rotate_limb(motion: Motion, pivot: str, moved: list[str], rot: np.ndarray, frames: slice) -> Motion:
    """A copy with ``moved`` joints rotated by ``rot`` about ``pivot`` in ``frames`` (bone lengths kept)."""
    pos = motion.positions.copy()
    pi = motion.joints.index(pivot)
    for j in moved:
        ji = motion.joints.index(j)
        rel = pos[frames, ji] - pos[frames, pi]
        pos[frames, ji] = pos[frames, pi] + rel @ rot.T
    return replace(motion, positions=pos, meta=dict(motion.meta))


def time_warp(motion: Motion, src_time: np.ndarray) -> Motion:
    """A learner sampled at ``motion``'s rate whose frame k shows the source at time ``src_time[k]``
    (linear interpolation; ``src_time`` relative to the first frame)."""
    t0 = motion.times - motion.times[0]
    flat = motion.positions.reshape(len(t0), -1)
    out = np.stack([np.interp(src_time, t0, flat[:, c]) for c in range(flat.shape[1])], axis=1)
    n = len(src_time)
    return Motion(times=np.arange(n) / motion.rate_hz, positions=out.reshape(n, len(motion.joints), 3),
                  valid=np.ones((n, len(motion.joints)), bool), joints=motion.joints, rate_hz=motion.rate_hz,
                  meta=dict(motion.meta))


def hold(pose: np.ndarray, n: int) -> np.ndarray:
    return np.repeat(pose[None], n, axis=0)


def blend(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """``n`` poses moving smoothly (cosine ramp) from ``a`` to ``b``."""
    s = 0.5 - 0.5 * np.cos(np.linspace(0, np.pi, n + 2)[1:-1])
    return a[None] + s[:, None, None] * (b - a)[None]


def concat(parts: list[np.ndarray], like: Motion) -> Motion:
    pos = np.concatenate(parts, axis=0)
    n = len(pos)
    return Motion(times=np.arange(n) / like.rate_hz, positions=pos, valid=np.isfinite(pos).all(axis=2),
                  joints=like.joints, rate_hz=like.rate_hz, meta=dict(like.meta))
