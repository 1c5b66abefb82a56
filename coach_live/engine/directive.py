"""Directive text: what a coach would say first, in the athlete's own body frame.

The source design's future work asked for explicit directive feedback; this turns one of the
arrows drawn into a short instruction such as ``right wrist: 8 cm higher, 3 cm forward``.

Which arrow (the ranking rule), per output frame:

1. **Only arrows that are drawn.**  An arrow counts when it is visible: long enough for the
   sensitivity in force and with an enabled joint (the Aggregator's ``visible``).  A hidden
   joint's name is therefore never said, a sensitivity above every arrow says nothing, and the
   part named is the arrow's group at the level in force (``right forearm``, ``torso``).
2. **A planted foot's offset is no correction.**  A part made only of foot joints (ankle, heel,
   toe) is passed over while each of them is still both in the learner and in the expert at the
   aligned frame (speed, smoothed over ``STILL_SMOOTHING_S``, below ``PLANTED_SPEED_MPS``; the
   expert's alone on a stream's first frame, where the learner has no speed yet).  With
   both ends still the difference is a constant stance offset — feet wider, one foot a step
   back — not a fault of the movement being coached, and while it lasts it would hide every
   real correction behind it.  A foot that the expert moves and the learner does not (or the
   reverse) is a correction and can be named.  The arrow itself is still drawn.
3. **Trunk before extremities.**  Of the rest, the arrow with the largest *relevance* =
   length × weight is named.  A joint's weight is ``RELEVANCE_DECAY`` (0.8) to the power of its
   distance in bones from the trunk (:data:`~coach_live.model.TORSO_JOINTS`: 1; elbows, knees
   and the head: 0.8; wrists and ankles: 0.64; hands, heels and toes: 0.51); a group's weight is
   the mean of its joints' with the arrow's own averaging weights.  An error near the root of
   the body tree displaces everything beyond it, and by more the further out (a few degrees of
   lean move the hands further than the hips), so a coach corrects it first: a hips difference
   is named before a wrist difference of up to 1/0.64 ≈ 1.56 times its length.  Equal
   relevance: the first group in order.

The words: the body frame comes from the learner's pose: *up* is world +Y (gravity), *left*
the horizontal direction from the right hip/shoulder to the left one, *forward* = left × up
(right-handed).  Components of at least ``min_m`` (and 1 cm once rounded) are said, largest
first.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..jit import kernel
from ..model import PARENTS, TORSO_JOINTS

_SIDE = {"r": "right", "l": "left"}

#: Each bone further from the trunk multiplies a joint's relevance by this.
RELEVANCE_DECAY = 0.8
#: A foot joint slower than this (m/s, smoothed), in the learner and in the expert, is planted.
#: On the real OpenCap squats (feet on the floor throughout) both feet are below it in 93 % of
#: the learner's output frames (the normalised feet drift by about 0.1 m/s), on the drop jumps
#: only in the stance phases (about 40 %); a swinging foot moves at 1–3 m/s.
PLANTED_SPEED_MPS = 0.15
#: Time constant (s) of the exponential smoothing of the foot speeds: it averages out the
#: frame-to-frame jitter of a planted foot without delaying a step by more than a few frames.
STILL_SMOOTHING_S = 0.1
#: Successive poses further apart in time than this (s), or going back, restart the speeds.
MAX_GAP_S = 0.25
#: The joints of the foot, by name after the side prefix.
FOOT_PARTS = ("ankle", "heel", "toe")


def pretty_name(name: str) -> str:
    """``r_upper_arm`` → ``right upper arm``."""
    parts = name.split("_")
    if parts and parts[0] in _SIDE:
        parts[0] = _SIDE[parts[0]]
    return " ".join(parts)


def trunk_distance(joint: str) -> int:
    """Bones between ``joint`` and the trunk in the full body tree (0 for a trunk joint)."""
    d = 0
    while joint not in TORSO_JOINTS:
        joint = PARENTS[joint]
        d += 1
    return d


def relevance_weights(joints: Sequence[str]) -> np.ndarray:
    """(J,) ``RELEVANCE_DECAY ** trunk_distance``: how much a metre of difference at each joint counts."""
    return np.array([RELEVANCE_DECAY ** trunk_distance(j) for j in joints])


#: Words of the three body axes, by sign: code 2·axis + (0 positive, 1 negative); axes up, forward, left.
_WORDS = ("higher", "lower", "forward", "back", "to the left", "to the right")

#: Texts already said, by (name, words): a live directive repeats for many frames.  Bounded
#: (emptied when full, so the texts of the stream going on come back in).
_TEXTS: dict[tuple, str] = {}
_MAX_TEXTS = 4096
#: :func:`pretty_name` of the group names said so far (a skeleton has a few dozen).
_PRETTY: dict[str, str] = {}


class Directive:
    """The directive of one performer's stream of output frames (see the module docstring).

    It keeps the smoothed joint speeds of the learner and the expert from frame to frame, so
    it is fed every output frame in time order; a time that goes back or jumps by more than
    ``MAX_GAP_S`` (a new stream, a pause between repetitions) starts them again.
    """

    def __init__(self, joints: Sequence[str]) -> None:
        joints = tuple(joints)
        pairs = [(joints.index(f"l_{p}"), joints.index(f"r_{p}"))
                 for p in ("hip", "shoulder") if f"l_{p}" in joints and f"r_{p}" in joints]
        # the left and right hip and shoulder indices, as rows of one array
        self._sides = np.array([[li for li, _ in pairs], [ri for _, ri in pairs]], dtype=np.int64)
        self._left, self._right = self._sides
        self.relevance = relevance_weights(joints)
        j = len(joints)
        # the stream's vectors and flags, each set as rows of one array (every array a compiled
        # call takes costs time): the last learner pose, the smoothed learner and expert
        # velocities; the learner velocity has a value, planted (per joint: still in learner
        # and expert, last frame), and (constant) a foot joint
        self._motion = np.zeros((3, j, 3))
        self._prev, self._lv, self._ev = self._motion
        self._flags = np.zeros((3, j), dtype=bool)
        self._known, self.planted, self.foot = self._flags
        self.foot[:] = [name.split("_", 1)[-1] in FOOT_PARTS for name in joints]
        self._t = np.zeros(1)                            # time of the last frame (NaN: none yet)
        # the state and the constant tables, in the order _track_and_choose takes them
        self._state = (self._motion, self._flags, self._t, self._sides, self.relevance)
        self.reset()

    def reset(self) -> None:
        """Forget the stream (no speeds yet)."""
        self._t[0] = np.nan
        self._known[:] = False
        self.planted[:] = False

    def axes(self, pose: np.ndarray) -> np.ndarray:
        """(3, 3) rows forward, left, up in world coordinates (forward +Z, left +X when the pose
        has no usable hips or shoulders)."""
        out = np.empty((3, 3))
        _body_axes(pose, self._left, self._right, out)
        return out

    def say(self, time_s: float, pose: np.ndarray, expert_velocity: np.ndarray, matrix: np.ndarray,
            names: Sequence[str], vectors: np.ndarray, lengths: np.ndarray, visible: np.ndarray,
            *, min_m: float = 0.01) -> str:
        """The directive for this output frame: learner ``pose`` (J, 3) at ``time_s``, the expert's
        velocity (J, 3) at the aligned frame, and the arrows — groups ``names`` averaging the
        joints by the rows of ``matrix`` (G, J), their ``vectors`` (G, 3), ``lengths`` and
        ``visible`` flags; '' when no arrow qualifies or nothing is left to say."""
        chosen = _track_and_choose(float(time_s), pose, expert_velocity, matrix, vectors, lengths, visible,
                                   float(min_m), STILL_SMOOTHING_S, MAX_GAP_S, PLANTED_SPEED_MPS, *self._state)
        g = chosen[0]
        if g < 0:
            return ""
        key = (names[g], chosen[1:])
        text = _TEXTS.get(key)
        return _remember(key) if text is None else text


@kernel
def _track_and_choose(time_s: float, pose: np.ndarray, expert_vel: np.ndarray, matrix: np.ndarray,
                      vectors: np.ndarray, lengths: np.ndarray, visible: np.ndarray, min_m: float,
                      tau_s: float, max_gap_s: float, still_mps: float, motion: np.ndarray, flags: np.ndarray,
                      t_last: np.ndarray, sides: np.ndarray,
                      relevance: np.ndarray) -> tuple[int, int, int, int, int, int, int, int]:
    """:func:`_track` then :func:`_choose` in one compiled call (a live directive is said every
    output frame, and each call from Python costs more than both steps' arithmetic), on the
    state of :class:`Directive` (``motion`` rows: last pose, learner and expert velocity;
    ``flags`` rows: known, planted, foot; ``sides`` rows: left and right joints)."""
    planted = flags[1]
    _track(time_s, pose, expert_vel, motion[0], motion[1], motion[2], flags[0], t_last, tau_s, max_gap_s,
           still_mps, planted)
    return _choose(pose, sides[0], sides[1], matrix, relevance, flags[2], planted, vectors, lengths, visible, min_m)


@kernel
def _track(time_s: float, pose: np.ndarray, expert_vel: np.ndarray, prev: np.ndarray, lv: np.ndarray,
           ev: np.ndarray, known: np.ndarray, t_last: np.ndarray, tau_s: float, max_gap_s: float,
           still_mps: float, planted: np.ndarray) -> None:
    """Smooth the learner's velocity (backward differences of successive poses) and the expert's
    exponentially with time constant ``tau_s``; ``planted[j]`` = both below ``still_mps``, or
    the expert's alone while the learner's is unknown.  The same time again changes nothing; a
    time going back or a gap above ``max_gap_s`` restarts (the learner's velocity unknown until
    the next pose).  A joint not finite in a pose has no learner velocity until it has two
    finite poses in a row."""
    dt = time_s - t_last[0]
    if dt == 0.0:
        return
    restart = not (dt > 0.0 and dt <= max_gap_s)
    a = 1.0 if restart else dt / (tau_s + dt)
    for j in range(pose.shape[0]):
        fin = np.isfinite(pose[j, 0]) and np.isfinite(pose[j, 1]) and np.isfinite(pose[j, 2])
        for k in range(3):
            ev[j, k] += a * (expert_vel[j, k] - ev[j, k])
        if restart or not fin or not np.isfinite(prev[j, 0] + prev[j, 1] + prev[j, 2]):
            known[j] = False
        else:
            b = a if known[j] else 1.0
            for k in range(3):
                lv[j, k] += b * ((pose[j, k] - prev[j, k]) / dt - lv[j, k])
            known[j] = True
        for k in range(3):
            prev[j, k] = pose[j, k]
        ls = (lv[j, 0] ** 2 + lv[j, 1] ** 2 + lv[j, 2] ** 2) ** 0.5
        es = (ev[j, 0] ** 2 + ev[j, 1] ** 2 + ev[j, 2] ** 2) ** 0.5
        planted[j] = es < still_mps and (ls < still_mps or not known[j])
    t_last[0] = time_s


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
    mags = (abs(u), abs(f), abs(l))
    codes = (0 if u > 0 else 1, 2 if f > 0 else 3, 4 if l > 0 else 5)
    n = cm0 = w0 = cm1 = w1 = cm2 = w2 = 0
    for a in _largest_first(mags[0], mags[1], mags[2]):
        cm = int(np.rint(mags[a] * 100.0))
        if mags[a] >= min_m and cm >= 1:
            if n == 0:
                cm0, w0 = cm, codes[a]
            elif n == 1:
                cm1, w1 = cm, codes[a]
            else:
                cm2, w2 = cm, codes[a]
            n += 1
    return n, cm0, w0, cm1, w1, cm2, w2


@kernel
def _largest_first(m0: float, m1: float, m2: float) -> tuple[int, int, int]:
    """The indices of three magnitudes (≥ 0, or NaN) largest first, equals in index order and
    NaN last: a stable insertion sort, without the arrays a sort call needs (it runs every
    output frame)."""
    a0, a1, a2 = 0, 1, 2
    x0 = m0 if m0 == m0 else -1.0
    x1 = m1 if m1 == m1 else -1.0
    x2 = m2 if m2 == m2 else -1.0
    if x1 > x0:
        a0, a1, x0, x1 = a1, a0, x1, x0
    if x2 > x1:
        a1, a2, x1, x2 = a2, a1, x2, x1
        if x1 > x0:
            a0, a1, x0, x1 = a1, a0, x1, x0
    return a0, a1, a2


@kernel
def _choose(pose: np.ndarray, left: np.ndarray, right: np.ndarray, matrix: np.ndarray, relevance: np.ndarray,
            foot: np.ndarray, planted: np.ndarray, vectors: np.ndarray, lengths: np.ndarray,
            visible: np.ndarray, min_m: float) -> tuple[int, int, int, int, int, int, int, int]:
    """(g, *_words) for the visible arrow g of largest relevance that is not a planted foot (the
    first of equals; −1 when none), by the ranking rule of the module docstring."""
    g, best = -1, -1.0
    for i in range(len(lengths)):
        if not visible[i]:
            continue
        weight, total, all_planted = 0.0, 0.0, True
        for j in range(matrix.shape[1]):
            w = matrix[i, j]
            if w != 0.0:
                weight += w * relevance[j]
                total += w
                all_planted = all_planted and foot[j] and planted[j]
        if all_planted or total <= 0.0:
            continue
        r = lengths[i] * weight / total
        if r > best:
            g, best = i, r
    if g < 0:
        return -1, 0, 0, 0, 0, 0, 0, 0
    axes = np.empty((3, 3))
    _body_axes(pose, left, right, axes)
    c = np.zeros(3)
    for r in range(3):
        c[r] = axes[r, 0] * vectors[g, 0] + axes[r, 1] * vectors[g, 1] + axes[r, 2] * vectors[g, 2]
    n, c0, w0, c1, w1, c2, w2 = _words(c[0], c[1], c[2], min_m)
    return g, n, c0, w0, c1, w1, c2, w2


def _remember(key: tuple[str, tuple[int, ...]]) -> str:
    """The text of ``key`` = (group name, ``_words`` tuple), e.g. ``'right wrist: 8 cm higher,
    3 cm forward'`` ('' for no words), built and kept in ``_TEXTS`` (a new one most frames of
    a live stream whose differences change by the centimetre, so its pieces are cached or
    made in one pass)."""
    name, words = key
    n = words[0]
    text = ""
    if n:
        part = _PRETTY.get(name)
        if part is None:
            part = _PRETTY[name] = pretty_name(name)
        text = f"{part}: " + ", ".join([f"{words[1 + 2 * i]} cm {_WORDS[words[2 + 2 * i]]}" for i in range(n)])
    if len(_TEXTS) >= _MAX_TEXTS:
        _TEXTS.clear()
    _TEXTS[key] = text
    return text
