"""Key moments of a movement (bottom, take-off, top, landing, impact) from the expert's
extremum events, and the learner frames aligned to them: the freeze frames a coach compares.

The expert's timing profile (``Expert.profile``, :func:`coach_live.engine.temporal.expert_timing_profile`)
holds every joint coordinate's valleys (V) and peaks (P).  Only vertical (Y) events are read,
and each moment is named from its joint and kind, with no rule per recording:

- **bottom**: a pelvis valley at least :data:`DEPTH_M` below the pelvis's standing height (its
  98th percentile over the motion) while a foot is on the ground (squat, landing absorption);
- **take-off**: the last frame before a *flight* (a stretch where every foot joint is
  :data:`AIR_M` above its floor, its 2nd percentile height) begun from the ground where a foot
  joint is still within :data:`CONTACT_M` of its floor: the moment the feet leave the ground,
  not the bottom of the countermovement before it (the foot's last height valley);
- **top**: the pelvis peak inside such a flight (the apex of a jump);
- **landing**: the first frame after any flight (a drop from a box too) where a foot joint is
  back within :data:`CONTACT_M` of its floor (take-off and landing are contacts, not extrema:
  both are found from the foot joints' trajectories);
- **top** and **impact** of a two-handed swing (both wrists within :data:`GRIP_M`, holding one
  implement): the wrists' highest peak above the shoulders (the top of the backswing), then
  the lowest wrist valley after it moving at :data:`IMPACT_SPEED` or more (the hands' low,
  fast point: impact); a high point with no impact after it (the finish) is no top.

Events of one name closer than :data:`MERGE_S` are one moment (the extreme one).  The freeze
frame of a moment in a learner's repetition is the learner frame whose ``expert_frame`` is
nearest the moment's frame, among that repetition's frames (:func:`repetition_key_frames`; a
moment outside the expert frames the repetition covered is not shown).  The report can call the
same two functions on its recorded feedback rows.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Sequence

import numpy as np

from ..engine.extrema import PEAK, VALLEY
from ..engine.temporal import expert_timing_profile
from ..model import Feedback
from .scene import BODY_RGB, Body, build_body

if TYPE_CHECKING:
    from .owntime import ExpertClip

#: A pelvis valley this far (m) below its standing height is a "bottom".
DEPTH_M = 0.08
#: A foot joint within this (m) of its floor is on the ground.
CONTACT_M = 0.04
#: Every foot joint at least this (m) above its floor: the body is in the air.
AIR_M = 0.12
#: Both wrists within this (m) of each other hold one implement (a club, a bat).
GRIP_M = 0.2
#: The hands' low point of a swing counts as its impact at this speed (m/s) or more.
IMPACT_SPEED = 2.0
#: Events of one name closer than this (s) are one moment.
MERGE_S = 0.25
FOOT_JOINTS: tuple[str, ...] = ("r_ankle", "r_heel", "r_toe", "l_ankle", "l_heel", "l_toe")
Y = 1


@dataclass(frozen=True)
class KeyMoment:
    """One key moment of the expert's motion: its ``name``, canonical expert ``frame``, the
    ``joint`` whose event named it and the event's kind (``"V"``, ``"P"``; ``"contact"`` for a
    take-off or a landing)."""

    name: str
    frame: int
    joint: str
    kind: str


@dataclass(frozen=True)
class KeyFrame:
    """A moment in one repetition: ``index`` into the repetition's frames (the learner frame
    aligned nearest to it) and that frame's ``expert_frame``."""

    moment: KeyMoment
    index: int
    expert_frame: int


def _vertical_events(profile: dict, joints: Sequence[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """joint → (indices, kinds) of its Y valleys and peaks, in time order."""
    sig = np.asarray(profile["event_signal"])
    idx, kind = np.asarray(profile["event_index"]), np.asarray(profile["event_kind"])
    out = {}
    for j, name in enumerate(joints):
        sel = (sig == 3 * j + Y) & ((kind == VALLEY) | (kind == PEAK))
        order = np.argsort(idx[sel], kind="stable")
        out[name] = (idx[sel][order].astype(np.int64), kind[sel][order].astype(np.int64))
    return out


def _merge(found: list[tuple[int, str, str, float]], rate_hz: float, name: str) -> list[KeyMoment]:
    """Candidates (frame, joint, kind, score) of one name → moments, one per cluster closer than
    :data:`MERGE_S`: the one with the largest score."""
    out: list[KeyMoment] = []
    cluster: list[tuple[int, str, str, float]] = []
    for cand in sorted(found) + [None]:
        if cand is not None and (not cluster or cand[0] - cluster[-1][0] <= MERGE_S * rate_hz):
            cluster.append(cand)
            continue
        if cluster:
            f, joint, kind, _ = max(cluster, key=lambda c: c[3])
            out.append(KeyMoment(name, int(f), joint, kind))
        cluster = [cand] if cand is not None else []
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[(first, last)] of each run of True in ``mask``."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), (np.flatnonzero(edges == -1) - 1).tolist()))


def expert_moments(joints: Sequence[str], positions: np.ndarray, rate_hz: float,
                   profile: dict | None = None) -> list[KeyMoment]:
    """The key moments of an expert motion ``positions`` (K, J, 3) in ``joints`` order at
    ``rate_hz``, in time order, from its extremum ``profile`` (found here when None)."""
    joints = tuple(joints)
    pos = np.asarray(positions, dtype=np.float64)
    if profile is None:
        profile = expert_timing_profile(np.nan_to_num(pos), rate_hz)
    events = _vertical_events(profile, joints)
    k = len(pos)
    y = pos[:, :, Y]
    at = {j: i for i, j in enumerate(joints)}
    feet = [at[j] for j in FOOT_JOINTS if j in at and np.isfinite(y[:, at[j]]).any()]
    moments: list[KeyMoment] = []
    flights: list[tuple[int, int, bool]] = []
    if feet:
        floor = np.nanpercentile(y[:, feet], 2, axis=0)
        height = y[:, feet] - floor
        grounded = (height <= CONTACT_M).any(axis=1)
        airborne = (height >= AIR_M).all(axis=1)
        flights = [(a, b, a > 0 and grounded[:a].any()) for a, b in _runs(airborne)]
        landings, take_offs = [], []
        for a, b, from_ground in flights:
            after = np.flatnonzero(grounded[b + 1:])
            if len(after):
                f = b + 1 + int(after[0])
                first = min(feet, key=lambda j: (y[f, j] - floor[feet.index(j)]))
                landings.append((f, joints[first], "contact", 0.0))
            if from_ground:    # the mirror of landing: the last frame a foot is on the ground
                f = int(np.flatnonzero(grounded[:a])[-1])
                last = min(feet, key=lambda j: (y[f, j] - floor[feet.index(j)]))
                take_offs.append((f, joints[last], "contact", 0.0))
        moments += _merge(take_offs, rate_hz, "take-off") + _merge(landings, rate_hz, "landing")
    else:
        grounded = np.ones(k, dtype=bool)
    if "pelvis" in at:
        p = at["pelvis"]
        standing = np.nanpercentile(y[:, p], 98)
        idx, kinds = events["pelvis"]
        bottoms = [(int(i), "pelvis", "V", -y[i, p]) for i, kd in zip(idx, kinds)
                   if kd == VALLEY and y[i, p] <= standing - DEPTH_M and grounded[i]]
        tops = [(int(i), "pelvis", "P", y[i, p]) for i, kd in zip(idx, kinds) for a, b, ok in flights
                if kd == PEAK and ok and a <= i <= b]
        moments += _merge(bottoms, rate_hz, "bottom") + _merge(tops, rate_hz, "top")
    moments += _swing(joints, pos, rate_hz, events)
    return sorted(moments, key=lambda m: (m.frame, m.name))


def _swing(joints: tuple[str, ...], pos: np.ndarray, rate_hz: float,
           events: dict[str, tuple[np.ndarray, np.ndarray]]) -> list[KeyMoment]:
    """The top of the backswing and the impact of a two-handed swing (see the module)."""
    need = ("r_wrist", "l_wrist", "r_shoulder", "l_shoulder")
    if not all(j in joints for j in need):
        return []
    r, l, rs, ls = (joints.index(j) for j in need)
    together = np.linalg.norm(pos[:, r] - pos[:, l], axis=1) <= GRIP_M
    shoulders = (pos[:, rs, Y] + pos[:, ls, Y]) / 2
    speed = np.linalg.norm(np.gradient(pos[:, [r, l]], 1.0 / rate_hz, axis=0), axis=2).max(axis=1)
    tops, lows = [], []
    for w in (r, l):
        for i, kd in zip(*events[joints[w]]):
            if not together[i]:
                continue
            if kd == PEAK and pos[i, w, Y] > shoulders[i]:
                tops.append((int(i), joints[w], "P", pos[i, w, Y]))
            elif kd == VALLEY and speed[i] >= IMPACT_SPEED:
                lows.append((int(i), joints[w], "V", -pos[i, w, Y]))
    top = _merge(tops, rate_hz, "top")
    out = []
    for n, t in enumerate(top):   # the lowest fast point of the hands after each top, before the next
        end = top[n + 1].frame if n + 1 < len(top) else len(pos)
        after = [c for c in lows if t.frame < c[0] < end]
        if after:                  # a top without an impact after it is the finish, not a swing's top
            f, joint, kind, _ = max(after, key=lambda c: c[3])
            out += [t, KeyMoment("impact", int(f), joint, kind)]
    return out


def repetition_key_frames(moments: Sequence[KeyMoment], expert_frames: Sequence[int]) -> list[KeyFrame]:
    """The moments a repetition reached, with its frame aligned nearest to each: ``expert_frames``
    are the repetition's frames' ``Feedback.expert_frame`` in time order.  A moment outside
    ``min..max`` of them is left out; of equally near frames the first wins."""
    ef = np.asarray(expert_frames, dtype=np.int64)
    if not len(ef):
        return []
    lo, hi = int(ef.min()), int(ef.max())
    out = []
    for m in moments:
        if lo <= m.frame <= hi:
            i = int(np.argmin(np.abs(ef - m.frame)))
            out.append(KeyFrame(m, i, int(ef[i])))
    return out



@dataclass
class FreezeFrame:
    """What one freeze frame shows: the moment's name, the expert at the moment's frame and the
    learner at the frame aligned to it (its ``frame`` and ``time_s``), as mannequins, with the
    implements they hold (``implement.Implements.shafts``: "expert" / "learner" → (name, ends))."""

    moment: str
    expert_frame: int
    learner_frame: int
    time_s: float
    expert: Body
    learner: Body
    implements: dict = field(default_factory=dict)


class FreezeFrames:
    """The freeze frames of the repetition a recorded feedback belongs to (the one under way,
    else the last finished: ``source.repetition_frames``), from the expert clip's key moments
    (found once per clip); the frames are built again only when the moments shown or their
    learner frames change (while a recording plays they stay the same for seconds)."""

    def __init__(self) -> None:
        self._clip: object = None
        self._moments: list[KeyMoment] = []
        self._key: object = None
        self._frames: list[FreezeFrame] = []

    def moments(self, clip: ExpertClip) -> list[KeyMoment]:
        """The clip's key moments (:func:`expert_moments`), cached for the last clip."""
        if clip is not self._clip:
            self._clip = clip
            self._moments = expert_moments(clip.joints, clip.positions, clip.rate_hz, clip.profile)
        return self._moments

    def frames(self, fb: Feedback, source: object, clip: ExpertClip | None) -> list[FreezeFrame]:
        """``fb``'s repetition's freeze frames in time order; none live (no recorded repetition
        to look back on) or without the expert's motion."""
        of_rep = getattr(source, "repetition_frames", None)
        if of_rep is None or clip is None or tuple(clip.joints) != tuple(fb.joints):
            return []
        rep = of_rep(fb)
        keys = repetition_key_frames(self.moments(clip), [f.expert_frame for f in rep])
        joints = tuple(fb.joints)
        implements = getattr(source, "implements", None)
        key = (id(clip), id(source), joints, tuple((k.moment, id(rep[k.index])) for k in keys))
        if key == self._key:
            return self._frames
        out = []
        for k in keys:
            learner, expert = rep[k.index], clip.positions[k.moment.frame]
            held = ({} if implements is None else
                    implements.shafts(learner.time_s, joints, learner.learner, k.moment.frame, expert))
            out.append(FreezeFrame(k.moment.name, k.moment.frame, learner.frame, learner.time_s,
                                   build_body(joints, expert, BODY_RGB), build_body(joints, learner.learner, BODY_RGB),
                                   held))
        self._key, self._frames = key, out
        return out
