"""What the viewer remembers across frames: the last few seconds of feedback.

A Feedback carries one instant; four things in the picture need a little of the past: the
learner's speed (a learner standing still after the expert has finished is not "too slow"),
the expert's recent path of one limb (the source design's aggregation, drawn as a trail) when
the expert's own motion (an :class:`~coach_live.viewer.owntime.ExpertClip`) is not known, and
the expert poses the default view is chosen from (``framing.principal_view``, built only when
the view asks), and the repetition so far for the joint-angle plot (every readout angle found
once per frame as it comes, so the plot costs the same at any point of a repetition).  Going
back in time (a scrub, a loop) forgets the past.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from ..model import Feedback
from .angles import ANGLES, angle
from .scene import PATH_SECONDS

#: Seconds of feedback kept.
KEEP_S = 10.0
#: The learner's speed is taken over at least this interval (s), so jitter does not read as motion.
SPEED_BASE_S = 0.05


class Recent:
    """The feedback of the last :data:`KEEP_S` seconds of one performer, oldest first; ``clip``
    (the expert's canonical motion, when the CLI knows it) gives exact expert paths."""

    def __init__(self, clip: object = None) -> None:
        self.clip = clip
        self.frames: deque[Feedback] = deque()
        self._rep = _Angles()    # the angles of the newest frame's repetition, grown per frame

    def observe(self, fb: Feedback | None) -> None:
        """Take in the frame about to be drawn (the same one again is a no-op)."""
        if fb is None or (self.frames and self.frames[-1] is fb):
            return
        if self.frames and (fb.time_s < self.frames[-1].time_s or fb.performer_id != self.frames[-1].performer_id
                            or tuple(fb.joints) != tuple(self.frames[-1].joints)):
            self.frames.clear()
        if not self.frames or fb.rep_id != self.frames[-1].rep_id:
            self._rep = _Angles()
        self.frames.append(fb)
        self._rep.add(fb)
        while self.frames and fb.time_s - self.frames[0].time_s > KEEP_S:
            if self.frames.popleft().rep_id == fb.rep_id:
                self._rep.start += 1

    def _before(self, fb: Feedback, seconds: float) -> Feedback | None:
        """The newest remembered frame at least ``seconds`` older than ``fb``."""
        for old in reversed(self.frames):
            if fb.time_s - old.time_s >= seconds:
                return old
        return None

    def learner_speed(self, fb: Feedback) -> np.ndarray | None:
        """Per-joint learner speed (m/s) over the last :data:`SPEED_BASE_S` or more, or None."""
        old = self._before(fb, SPEED_BASE_S)
        if old is None:
            return None
        return np.linalg.norm(np.asarray(fb.learner) - np.asarray(old.learner), axis=1) / (fb.time_s - old.time_s)

    def expert_path(self, fb: Feedback, members: list[int], frame: int) -> np.ndarray | None:
        """(K, 3) mean position of ``members`` over the expert's last :data:`PATH_SECONDS` up to
        ``frame``: from the clip when it matches the feedback, else from the remembered aligned
        expert poses; None with fewer than 2 points."""
        clip = self.clip
        if clip is not None and tuple(clip.joints) == tuple(fb.joints) and 0 <= frame < clip.n_frames:
            first = max(0, frame - int(round(PATH_SECONDS * clip.rate_hz)))
            pts = clip.positions[first:frame + 1][:, members].mean(axis=1)
        else:                # newest first, back to PATH_SECONDS before fb: not the whole memory
            poses = []
            for f in reversed(self.frames):
                if fb.time_s - f.time_s > PATH_SECONDS:
                    break
                if fb.time_s >= f.time_s:
                    poses.append(f.expert)
            pts = (np.asarray(poses[::-1], dtype=np.float64)[:, members].mean(axis=1) if poses
                   else np.zeros((0, 3)))
        pts = pts[np.isfinite(pts).all(axis=1)] if len(pts) else pts
        return pts if len(pts) >= 2 else None

    def angle_series(self, fb: Feedback, name: str) -> np.ndarray:
        """(K, 3) time (s), learner and expert angle ``name`` (``angles.ANGLES``, radians) over
        the remembered frames of ``fb``'s repetition, the last row ``fb``'s.  For the newest
        frame (the one drawn) the angles were found once each, as it came (``observe``)."""
        if self.frames and self.frames[-1] is fb:
            return self._rep.series(name)
        rep = _Angles()
        for f in self.frames:
            if f.rep_id == fb.rep_id and f.time_s <= fb.time_s and f is not fb:
                rep.add(f)
        rep.add(fb)
        return rep.series(name)

    def expert_poses(self) -> np.ndarray:
        """(T, J, 3) the remembered aligned expert poses, oldest first."""
        if not self.frames:
            return np.zeros((0, 0, 3))
        return np.array([np.asarray(f.expert, dtype=np.float64) for f in self.frames])


class _Angles:
    """Every readout angle (``angles.ANGLES``) of one repetition's frames, learner and expert,
    in arrays that grow by doubling; ``start`` is the first row still remembered."""

    def __init__(self) -> None:
        self.start, self.n = 0, 0
        self.rows = np.zeros((0, 1 + 2 * len(ANGLES)))

    def add(self, fb: Feedback) -> None:
        """Append ``fb``'s time and angles."""
        if self.n == len(self.rows):
            self.rows = np.concatenate([self.rows, np.zeros((max(64, self.n), self.rows.shape[1]))])
        joints, both = tuple(fb.joints), np.stack([np.asarray(fb.learner), np.asarray(fb.expert)]).astype(np.float64)
        self.rows[self.n, 0] = fb.time_s
        for a, name in enumerate(ANGLES):
            self.rows[self.n, 1 + 2 * a:3 + 2 * a] = angle(joints, both, name)
        self.n += 1

    def series(self, name: str) -> np.ndarray:
        """(K, 3) time, learner and expert angle ``name`` of the remembered rows."""
        a = list(ANGLES).index(name)
        return self.rows[self.start:self.n][:, [0, 1 + 2 * a, 2 + 2 * a]].copy()
