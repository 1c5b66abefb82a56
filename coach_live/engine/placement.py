"""Where the learner stands: a rigid placement refitted per repetition, and the body's path scaled.

The normaliser gives the learner the expert's bone lengths; this stage puts that body where the
expert's is, so that only real differences of the motion remain.  A placement maps a retargeted
learner pose ``q`` (J, 3) to

    ``R(θ) · (q + (s − 1) · (q_root − a)) + t``

- ``s`` is the **body-size ratio**: the expert's leg length over the learner's (hip → knee →
  ankle, :func:`~coach_live.normalize.leg_length`), measured on the *aligned* frames (the
  expert's at each matched frame, the learner's raw one at the frame matched to it), so a
  recording and its own cut agree exactly and a differently sized athlete's path (how far the
  body travels, how high the root is, how high it jumps) is brought to the expert's size about
  the floor (``a`` is the root's floor point at the repetition's start).  It accumulates
  over the fitting frames (below) of every repetition of the stream (a body does not change
  size; held within a repetition, so the placement is constant there), from the calibration
  window's ratio of medians before the first one.
- ``θ`` (a yaw about +Y) and ``t`` are **refitted at the start of every repetition** (every
  restart of the alignment), over its first ``fit_frames`` aligned frames (frames where the
  expert stalls, e.g. its still lead-in, are left out: they pair no corresponding poses) and
  then held for the rest of it: the yaw by a 2-D Kabsch fit of the torso joints'
  root-relative horizontal positions, the horizontal translation from the root (chest), and
  the vertical one from the lowest foot joint (the floor), each against the expert frame the
  learner frame was matched to.  Where the athlete stands in the room and which way they face therefore never shows as
  an arrow, wherever the expert was cut and whenever the learner starts, while everything the
  motion does after its start (a shallower squat, a shorter jump, a drift) still does.

Why per repetition and from the aligned frames: a placement fitted once on the first half
second of each stream compares two different poses whenever the expert's cut does not begin
where the learner's stream does, and a placement refitted every frame would hide the path of
the body (hips lower, landing short).  The first guess, before any frame is aligned, is the
normaliser's calibration-window fit, with the learner's first frame standing on the expert's
start floor (:meth:`RepetitionPlacement.level`).
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import kernel
from ..model import TORSO_JOINTS
from ..normalize import yaw_matrix

#: Joints whose lowest one stands on the floor, in the order they are tried.
FOOT_JOINTS: tuple[str, ...] = ("r_heel", "l_heel", "r_toe", "l_toe", "r_ankle", "l_ankle")

# the fit's running sums, by index into RepetitionPlacement._sums
_N, _A, _B, _EX, _EZ, _LX, _LY, _LZ, _FN, _FE, _FL = range(11)


@kernel
def _observe(q: np.ndarray, valid: np.ndarray, e: np.ndarray, root: int, torso: np.ndarray,
             feet: np.ndarray, sums: np.ndarray) -> None:
    """Add the aligned pair (learner ``q``, expert ``e``) to the fit's running sums in place.

    Kabsch terms over the torso joints' root-relative (x, z), the root's expert (x, z) and
    learner (x, y, z), and the floor: the expert's lowest foot joint and the learner's same
    joint (only when both the root and that joint are seen)."""
    if not valid[root]:
        return
    sums[_N] += 1.0
    ex0, ez0 = e[root, 0], e[root, 2]
    lx0, lz0 = q[root, 0], q[root, 2]
    a = b = 0.0
    for j in torso:
        if valid[j]:
            xe, ze = e[j, 0] - ex0, e[j, 2] - ez0
            xl, zl = q[j, 0] - lx0, q[j, 2] - lz0
            a += xe * xl + ze * zl
            b += xe * zl - ze * xl
    sums[_A] += a
    sums[_B] += b
    sums[_EX] += ex0
    sums[_EZ] += ez0
    sums[_LX] += lx0
    sums[_LY] += q[root, 1]
    sums[_LZ] += lz0
    low, f = math.inf, -1
    for j in feet:
        if e[j, 1] < low:
            low, f = e[j, 1], j
    if f >= 0 and valid[f]:
        sums[_FN] += 1.0
        sums[_FE] += e[f, 1]
        sums[_FL] += q[f, 1] - q[root, 1]        # the foot below the root (the root's own height apart)


@kernel
def place_into(q: np.ndarray, root: int, rotation: np.ndarray, scale: float, anchor: np.ndarray,
               translation: np.ndarray, out: np.ndarray) -> None:
    """``out`` = R · (q + (s − 1) · (q_root − a)) + t for pose ``q`` (J, 3) (NaN stays NaN): the
    placement of :meth:`RepetitionPlacement.apply` (the comparator calls it from its own kernel)."""
    f = scale - 1.0
    sx, sy, sz = f * (q[root, 0] - anchor[0]), f * (q[root, 1] - anchor[1]), f * (q[root, 2] - anchor[2])
    for j in range(q.shape[0]):
        x, y, z = q[j, 0] + sx, q[j, 1] + sy, q[j, 2] + sz
        for r in range(3):
            out[j, r] = rotation[r, 0] * x + rotation[r, 1] * y + rotation[r, 2] * z + translation[r]


class RepetitionPlacement:
    """The placement above for one learner stream against ``expert`` (K, J, 3) canonical poses
    and ``expert_size`` (K,) leg lengths; see the module docstring.

    ``begin(initial)`` at the stream's calibration, ``restart()`` at each new repetition,
    ``observe(q, valid, size, i)`` for every aligned frame (learner frame q, its raw leg length,
    the expert frame i it matched), ``apply(q)`` to place any pose with the current fit.
    """

    def __init__(self, joints: tuple[str, ...], expert: np.ndarray, expert_size: np.ndarray, *,
                 fit_frames: int, root: int = 0) -> None:
        self.joints = joints
        self.root = int(root)
        self._expert = np.ascontiguousarray(expert, dtype=np.float64)
        self._size = np.asarray(expert_size, dtype=np.float64)
        self.fit_frames = max(1, int(fit_frames))
        self._torso = np.array([i for i, j in enumerate(joints) if j in TORSO_JOINTS and i != self.root],
                               dtype=np.int64)
        self._feet = np.array([joints.index(j) for j in FOOT_JOINTS if j in joints], dtype=np.int64)
        self._sums = np.zeros(11)
        self.version = 0                        #: changes whenever the placement does
        self.reset()

    def reset(self) -> None:
        """Forget the stream: identity placement, no size measured."""
        self.rotation = np.eye(3)
        self.translation = np.zeros(3)
        self.theta = 0.0
        self.scale = 1.0
        self.anchor = np.zeros(3)              # the root's floor point the path is scaled about
        self._size_e = self._size_l = 0.0
        self._sums.fill(0.0)
        self._last_i = -1                       # the expert frame of the last aligned pair
        self.fitting = True                     #: this repetition's fit still takes aligned frames
        self.version += 1
        self.fits = 0                           # repetitions whose placement has been fitted

    def begin(self, rotation: np.ndarray, translation: np.ndarray, scale: float, root: np.ndarray) -> None:
        """The first guess from the calibration window: the normaliser's yaw and horizontal
        translation (floors equal: no vertical shift), its ratio of median leg lengths, and the
        learner's mean ``root`` position there (the path is scaled about its floor point)."""
        self.scale = float(scale) if math.isfinite(scale) and scale > 0 else 1.0
        self.rotation = np.asarray(rotation, dtype=np.float64).copy()
        self.theta = math.atan2(self.rotation[0, 2], self.rotation[0, 0])
        self.translation = np.array([translation[0], 0.0, translation[2]], dtype=np.float64)      # see level()
        if np.all(np.isfinite(root)):
            self.anchor = np.array([root[0], 0.0, root[2]], dtype=np.float64)
        self.version += 1

    def level(self, q: np.ndarray, expert_start: np.ndarray) -> None:
        """The first guess's height: learner pose ``q``'s lowest foot joint on the expert start
        pose's lowest one (a learner whose floor is not at the expert's); unchanged without
        feet."""
        if not len(self._feet):
            return
        placed = self.apply(q)
        low_l = np.nanmin(placed[self._feet, 1])
        low_e = np.nanmin(expert_start[self._feet, 1])
        if math.isfinite(low_l) and math.isfinite(low_e):
            self.translation[1] += low_e - low_l
            self.version += 1

    def restart(self) -> None:
        """A new repetition: its first aligned frames refit the yaw and translation."""
        self._sums.fill(0.0)
        self._last_i = -1
        self.fitting = True

    def observe(self, q: np.ndarray, valid: np.ndarray, size: float, i: int) -> None:
        """One aligned frame: learner pose ``q`` (retargeted, not placed), its raw leg length and
        the expert frame ``i`` it matched (nothing to do once :attr:`fitting` is False, so a
        caller may leave those frames out)."""
        if not valid[self.root]:
            return                  # nothing to fit without the root (its pose is not placed)
        if i == self._last_i or not self.fitting:
            self._last_i = i
            return                  # the expert stalls here (no corresponding pose), or the fit is done
        self._last_i = i
        self.version += 1
        e = self._expert[i]
        es = self._size[i]
        if math.isfinite(size) and size > 0 and math.isfinite(es):
            self._size_e += es
            self._size_l += size
            self.scale = self._size_e / self._size_l
        if self._sums[_N] == 0:
            self.anchor = np.array([q[self.root, 0], 0.0, q[self.root, 2]])
        _observe(q, valid, e, self.root, self._torso, self._feet, self._sums)
        self.fitting = self._sums.item(_N) < self.fit_frames
        self._fit()

    def _fit(self) -> None:
        s = self._sums
        n = s[_N]
        if n <= 0:
            return
        if s[_A] != 0.0 or s[_B] != 0.0:
            self.theta = math.atan2(s[_B], s[_A])
            self.rotation = yaw_matrix(self.theta)
        c, sn = math.cos(self.theta), math.sin(self.theta)
        a, k = self.anchor, self.scale
        lx = s[_LX] / n + (k - 1.0) * (s[_LX] / n - a[0])          # the mean root, path scaled about a
        lz = s[_LZ] / n + (k - 1.0) * (s[_LZ] / n - a[2])
        tx = s[_EX] / n - (c * lx + sn * lz)
        tz = s[_EZ] / n - (-sn * lx + c * lz)
        ty = self.translation[1]
        if s[_FN] > 0:       # the learner's foot at the expert's floor: root height scaled, foot below it
            ty = s[_FE] / s[_FN] - (s[_FL] / s[_FN] + k * s[_LY] / n)
        self.translation = np.array([tx, ty, tz])
        if n == 1:
            self.fits += 1

    def apply(self, q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Pose ``q`` (J, 3) placed with the current fit (into ``out`` when given)."""
        res = np.empty_like(q) if out is None else out
        place_into(q, self.root, self.rotation, self.scale, self.anchor, self.translation, res)
        return res

    def state(self) -> dict:
        """The current fit in plain numbers (status and summaries)."""
        return {"yaw_deg": math.degrees(self.theta), "translation_m": self.translation.tolist(),
                "scale": self.scale, "repetitions_fitted": self.fits}
