"""What to draw for one :class:`~coach_live.model.Feedback`: bodies, ghost, arrows, colours.

This is the viewer's only piece of "logic", kept free of GL so it can be read and tested on
its own.  Arrows are re-derived here from ``Feedback.diff`` and the aggregation groups of
:mod:`coach_live.model`, so that a change of level, sensitivity or a clicked joint shows at
once, before the engine (told the same over its control socket) catches up.  When the
engine's own arrows are at the level shown, their origins and vectors are used as they are
and only the visibility is decided here.

Between repetitions (``Feedback.cue`` set) the learner gets no per-joint arrows, only one
*cue arrow* from its root toward where the expert's start pose (then ``Feedback.expert``)
puts that root.  In "expert in its own time" mode (``ViewState.expert_time == "own"``) the
expert view shows the pose that :mod:`coach_live.viewer.owntime` chose; the ghost stays at the
aligned frame, because the learner's arrows point at it.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from ..model import GROUP_LEVELS, TIMING_FAST, TIMING_SLOW, Feedback, Skeleton
from .angles import READOUT_ORDER, readout_for

#: What the expert view plays: the frame aligned to the learner, or the expert's own clock.
EXPERT_TIMES: tuple[str, ...] = ("aligned", "own")
#: Joints the cue arrow starts from, first present one wins (the body's root, then the core).
CUE_ROOTS: tuple[str, ...] = ("pelvis", "chest")

BODY_RGB = np.array([0.80, 0.77, 0.72])
FAST_RGB = np.array([0.95, 0.12, 0.10])
SLOW_RGB = np.array([0.12, 0.30, 1.00])
GHOST_RGBA = np.array([1.00, 0.82, 0.30, 0.45])
#: The expert's own motion: violet, its own hue (red on the learner means "too fast").
EXPERT_ARROW_RGBA = np.array([0.72, 0.42, 1.00, 1.0])
LEARNER_ARROW_RGBA = np.array([0.10, 0.90, 0.25, 1.0])

#: Joint sphere radii (m); joints not listed use the default.
JOINT_RADIUS = {"head": 0.10, "chest": 0.07, "pelvis": 0.07}
DEFAULT_JOINT_RADIUS = 0.048
#: Bone radii (m) by child joint; the trunk is thicker than the limbs.
BONE_RADIUS = {"pelvis": 0.085, "head": 0.04, "r_shoulder": 0.05, "l_shoulder": 0.05, "r_hip": 0.06, "l_hip": 0.06}
DEFAULT_BONE_RADIUS = 0.04
#: Expert movement arrows show where the expert goes in this many seconds.
EXPERT_ARROW_SECONDS = 0.15
#: Expert arrows shorter than this (m) are hidden: only parts moving faster than about 0.5 m/s
#: get one, so the arrows show the movement, not the capture's jitter.
MIN_EXPERT_ARROW = 0.075
#: Expert movement arrows are capped at this length (m): a fast hand would cross the panel.
MAX_EXPERT_ARROW = 0.25
#: The expert's recent path of one limb (the source design's aggregation): this many seconds.
PATH_SECONDS = 0.6
#: Below this speed (m/s) a learner part stands still: once the expert has finished
#: (``Feedback.progress`` at least :data:`EXPERT_DONE`) it is not tinted "too slow".
STILL_SPEED = 0.15
EXPERT_DONE = 0.98


@dataclass
class ViewState:
    """Everything the user can change in the viewer (no GL, no sockets)."""

    level: str = "joint"
    sensitivity: float = 0.03
    hidden_joints: set[str] = field(default_factory=set)
    layout: str = "stacked"  # expert above learner; "side" puts them side by side
    show_help: bool = False
    show_ghost: bool = True
    expert_time: str = "aligned"  # one of EXPERT_TIMES
    top_arrows: int = 0  # draw only the N longest difference arrows (0: all that pass the sensitivity)
    show_path: bool = True  # the expert's recent path of the limb with the largest difference
    show_key_frames: bool = True  # recorded: the repetition's key moments as freeze frames (key K)
    angle: str = ""  # the joint angle read out (``angles.READOUT_ORDER``, key A); "": the longest arrow's

    @classmethod
    def coach(cls) -> "ViewState":
        """The view a coach reads fastest: limb arrows, the three longest only, side by side."""
        return cls(level="limb", top_arrows=3, layout="side")

    def toggle_expert_time(self) -> None:
        """Aligned ⇄ own time."""
        self.expert_time = EXPERT_TIMES[(EXPERT_TIMES.index(self.expert_time) + 1) % len(EXPERT_TIMES)]

    def cycle_angle(self) -> None:
        """The next joint angle to read out (``angles.READOUT_ORDER``; "" follows the arrows)."""
        self.angle = READOUT_ORDER[(READOUT_ORDER.index(self.angle) + 1) % len(READOUT_ORDER)]

    def cycle_level(self) -> None:
        self.level = GROUP_LEVELS[(GROUP_LEVELS.index(self.level) + 1) % len(GROUP_LEVELS)]

    def toggle_joint(self, joint: str, joints: tuple[str, ...]) -> str | None:
        """Toggle the arrow that ``joint`` belongs to at the current level; returns that arrow's name."""
        for name, members in Skeleton(joints).groups(self.level).items():
            if joint in members:
                if set(members) <= self.hidden_joints:
                    self.hidden_joints -= set(members)
                else:
                    self.hidden_joints |= set(members)
                return name
        return None


@dataclass
class Arrow3D:
    name: str
    origin: np.ndarray
    vector: np.ndarray


@dataclass
class Body:
    """One mannequin: joint spheres and capsule bones with per-instance RGBA colours."""

    joints: tuple[str, ...]
    centres: np.ndarray      # (J, 3), NaN where invalid
    radii: np.ndarray        # (J,)
    colours: np.ndarray      # (J, 4)
    bone_a: np.ndarray       # (B, 3)
    bone_b: np.ndarray       # (B, 3)
    bone_radii: np.ndarray   # (B,)
    bone_colours: np.ndarray  # (B, 4)

    def centroid(self) -> np.ndarray | None:
        ok = np.isfinite(self.centres).all(axis=1)
        return self.centres[ok].mean(axis=0) if ok.any() else None


@dataclass
class Scene:
    expert: Body
    learner: Body
    ghost: Body
    expert_arrows: list[Arrow3D]
    learner_arrows: list[Arrow3D]
    cue: str = ""  # the between-repetitions instruction (Feedback.cue), drawn as a banner
    #: The expert's recent path (K, 3) of ``path_name`` (a limb) up to the aligned frame (where
    #: the ghost is), or None; the expert view draws ``expert_view_path`` instead when set: up to
    #: the frame it shows (own time).
    expert_path: np.ndarray | None = None
    path_name: str = ""
    expert_view_path: np.ndarray | None = None
    rep_id: int = -1          # the feedback's repetition and time: fit-to-panel keeps its box per repetition
    time_s: float = 0.0
    #: What gives the expert's (T, J, 3) motion the default view is chosen from
    #: (``framing.principal_view``; called only when needed, it may build the array), None when
    #: unknown, and what identifies it (a new key: the view is chosen again).
    expert_motion: Callable[[], np.ndarray | None] | None = None
    motion_key: object = None
    #: The joint angle read out (``angles.ANGLES`` key, "" for none) and its values over the
    #: repetition so far: (K, 3) time (s), learner and expert angle (rad), the last row now.
    angle: str = ""
    angle_series: np.ndarray | None = None
    #: Recorded: the key moments of the repetition as freeze frames (``moments.FreezeFrame``).
    key_frames: list = field(default_factory=list)
    #: Recorded: view name → (implement name, (2, 3) hands end and tip) of a held implement.
    implements: dict = field(default_factory=dict)

    def path_in(self, view: str) -> np.ndarray | None:
        """The expert path ``view`` ("expert" / "learner") draws."""
        if view == "expert" and self.expert_view_path is not None:
            return self.expert_view_path
        return self.expert_path


@dataclass(frozen=True)
class ExpertPose:
    """The pose the expert view shows when it is not the aligned one (``Feedback.expert``):
    (J, 3) positions and (J, 3) velocities (m/s) in the feedback's joint order."""

    positions: np.ndarray
    velocity: np.ndarray
    #: The expert's canonical frame it is (own time), None when not known.
    frame: int | None = None


def timing_colours(timing: np.ndarray, tempo: np.ndarray, not_slow: np.ndarray | None = None) -> np.ndarray:
    """Per-joint RGB: body colour, blended toward red (too fast) or blue (too slow).

    The blend grows with how far the tempo ratio is off, ``|log2(tempo)|`` (a ratio of 2 or 1/2
    is full colour); a flagged joint is always at least 45 % coloured so it never looks "ok".
    Joints in ``not_slow`` (see :func:`waiting_joints`) are never blue.
    """
    timing = np.asarray(timing)
    if not_slow is not None:
        timing = np.where(np.asarray(not_slow, dtype=bool) & (timing == TIMING_SLOW), 0, timing)
    tempo = np.asarray(tempo, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.abs(np.log2(tempo))
    off = np.where(np.isfinite(off), off, 0.6)
    amount = np.clip(0.45 + 0.55 * np.clip(off, 0.0, 1.0), 0.0, 1.0)[:, None]
    out = np.tile(BODY_RGB, (len(timing), 1))
    fast, slow = (timing == TIMING_FAST)[:, None], (timing == TIMING_SLOW)[:, None]
    out = np.where(fast, (1 - amount) * BODY_RGB + amount * FAST_RGB, out)
    out = np.where(slow, (1 - amount) * BODY_RGB + amount * SLOW_RGB, out)
    return out


def waiting_joints(fb: Feedback, learner_speed: np.ndarray | None) -> np.ndarray | None:
    """Joints that stand still (below :data:`STILL_SPEED`) after the expert has finished: the
    learner waits for the next repetition there, which is not "too slow".  None when the
    learner's speed is unknown (no earlier frame to tell it from)."""
    if learner_speed is None or fb.progress < EXPERT_DONE:
        return None
    return np.nan_to_num(np.asarray(learner_speed, dtype=np.float64), nan=np.inf) < STILL_SPEED


@functools.lru_cache(maxsize=32)
def _skeleton_parts(joints: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(joint radii, bone parent indices, bone child indices, bone radii) of ``joints``' mannequin
    (read-only): found once per skeleton instead of for each of the three bodies of every frame."""
    index = {j: i for i, j in enumerate(joints)}
    pairs = [(index[p], index[c]) for p, c in Skeleton(joints).bones()]
    parts = (np.array([JOINT_RADIUS.get(j, DEFAULT_JOINT_RADIUS) for j in joints], dtype=np.float64),
             np.array([p for p, _ in pairs], dtype=np.int64), np.array([c for _, c in pairs], dtype=np.int64),
             np.array([BONE_RADIUS.get(joints[c], DEFAULT_BONE_RADIUS) for _, c in pairs], dtype=np.float64))
    for a in parts:
        a.setflags(write=False)
    return parts


def build_body(joints: tuple[str, ...], positions: np.ndarray, rgb: np.ndarray) -> Body:
    """An opaque mannequin for ``positions`` (J, 3); ``rgb`` is (3,) or per joint (J, 3).  A bone
    is drawn only when both its joints are known; it takes its distal joint's (timing) colour."""
    joints = tuple(joints)
    pos = np.asarray(positions, dtype=np.float64)
    rgb = np.broadcast_to(np.asarray(rgb, dtype=np.float64), (len(joints), 3))
    colours = np.hstack([rgb, np.ones((len(joints), 1))])
    radii, parent, child, bone_radii = _skeleton_parts(joints)
    known = np.isfinite(pos).all(axis=1)
    drawn = known[parent] & known[child]
    pi, ci = parent[drawn], child[drawn]
    return Body(joints, pos, radii, colours, pos[pi], pos[ci], bone_radii[drawn], colours[ci])


def _recoloured(body: Body, rgba: np.ndarray) -> Body:
    """``body`` in one RGBA colour, sharing its geometry (the ghost is the expert's mannequin)."""
    return dataclasses.replace(body, colours=np.tile(rgba, (len(body.joints), 1)),
                               bone_colours=np.tile(rgba, (len(body.bone_radii), 1)))


@functools.lru_cache(maxsize=32)
def _groups(joints: tuple[str, ...], level: str) -> tuple[tuple[str, ...], tuple[frozenset[str], ...], np.ndarray]:
    """The aggregation groups of ``joints`` at ``level``: names, member sets and a (G, J) 0/1
    membership matrix (read-only), found once per skeleton and level instead of every frame."""
    groups = Skeleton(joints).groups(level)
    index = {j: i for i, j in enumerate(joints)}
    member = np.zeros((len(groups), len(joints)))
    for g, members in enumerate(groups.values()):
        member[g, [index[m] for m in members]] = 1.0
    member.setflags(write=False)
    return tuple(groups), tuple(frozenset(m) for m in groups.values()), member


def _group_means(member: np.ndarray, usable: np.ndarray, *values: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per group, the mean over its ``usable`` joints of each (J, 3) array in ``values`` (one
    matrix product each), and last a (G,) mask of the groups that have any usable joint."""
    weights = member * usable
    count = weights.sum(axis=1)
    has = count > 0
    scale = np.where(has, 1.0 / np.maximum(count, 1.0), np.nan)[:, None]
    keep = usable[:, None]
    return (*((weights @ np.where(keep, np.asarray(v, dtype=np.float64), 0.0)) * scale for v in values), has)


def cue_arrow(fb: Feedback, state: ViewState) -> list[Arrow3D]:
    """Between repetitions: one arrow from the learner's root (:data:`CUE_ROOTS`) to the same
    joint of the expert's start pose, if it is at least the sensitivity long."""
    for root in CUE_ROOTS:
        if root not in fb.joints:
            continue
        i = fb.joints.index(root)
        origin, target = np.asarray(fb.learner[i], float), np.asarray(fb.expert[i], float)
        if not (np.isfinite(origin).all() and np.isfinite(target).all()):
            continue
        vector = target - origin
        length = float(np.linalg.norm(vector))
        return [Arrow3D("cue", origin, vector)] if length > 1e-6 and length >= state.sensitivity else []
    return []


def learner_arrows(fb: Feedback, state: ViewState) -> list[Arrow3D]:
    """Green difference arrows at ``state.level`` that pass the sensitivity and are not hidden;
    between repetitions (a cue is set) only the :func:`cue_arrow`."""
    if fb.cue:
        return cue_arrow(fb, state)
    joints = tuple(fb.joints)
    usable = np.asarray(fb.enabled, dtype=bool) & np.isfinite(fb.diff).all(axis=1) & np.isfinite(fb.learner).all(axis=1)
    engine = {a.name: a for a in fb.arrows} if fb.arrows and fb.level == state.level else {}
    names, members, member = _groups(joints, state.level)
    origins, vectors, has = _group_means(member, usable, fb.learner, fb.diff)
    lengths = np.linalg.norm(vectors, axis=1)
    out = []
    for g, name in enumerate(names):
        if members[g] <= state.hidden_joints:
            continue
        if name in engine:
            origin, vector = np.asarray(engine[name].origin, float), np.asarray(engine[name].vector, float)
            length = float(np.linalg.norm(vector))
        elif has[g]:
            origin, vector, length = origins[g], vectors[g], float(lengths[g])
        else:
            continue
        if np.isfinite(length) and length > 1e-6 and length >= state.sensitivity:
            out.append(Arrow3D(name, origin, vector))
    if state.top_arrows > 0 and out:  # the longest first (equals in group order), the rest left out
        lengths = np.linalg.norm(np.array([a.vector for a in out], dtype=np.float64), axis=1)
        out = [out[k] for k in np.argsort(-lengths, kind="stable")[:state.top_arrows]]
    return out


def expert_arrows(joints: tuple[str, ...], positions: np.ndarray, velocity: np.ndarray,
                  state: ViewState) -> list[Arrow3D]:
    """Violet arrows on the expert: where each part is heading (velocity × EXPERT_ARROW_SECONDS,
    capped at MAX_EXPERT_ARROW)."""
    usable = np.isfinite(positions).all(axis=1) & np.isfinite(velocity).all(axis=1)
    names, members, member = _groups(tuple(joints), state.level)
    origins, vels, has = _group_means(member, usable, positions, velocity)
    vectors = vels * EXPERT_ARROW_SECONDS
    lengths = np.linalg.norm(vectors, axis=1)
    shown = has & (lengths >= MIN_EXPERT_ARROW)
    capped = vectors * np.minimum(1.0, MAX_EXPERT_ARROW / np.where(shown, lengths, 1.0))[:, None]
    return [Arrow3D(name, origins[g], capped[g]) for g, name in enumerate(names)
            if shown[g] and not members[g] <= state.hidden_joints]


class History(Protocol):
    """What the viewer remembers across frames (``recent.Recent``): the learner's speed, the
    expert's recent path and the readout angle over the repetition so far."""

    def learner_speed(self, fb: Feedback) -> np.ndarray | None: ...

    def expert_path(self, fb: Feedback, members: list[int], frame: int) -> np.ndarray | None: ...

    def angle_series(self, fb: Feedback, name: str) -> np.ndarray: ...


def longest_arrow(arrows: list[Arrow3D]) -> Arrow3D:
    """The longest of ``arrows`` (not empty; the first of equals)."""
    return arrows[int(np.argmax(np.linalg.norm(np.array([a.vector for a in arrows], dtype=np.float64), axis=1)))]


def path_limb(joints: tuple[str, ...], longest: Arrow3D | None, state: ViewState) -> tuple[str, list[int]] | None:
    """(limb name, joint indices) of the limb whose path is drawn: the ``longest`` difference
    arrow's own group at limb level, else the limb holding that group's outermost joint (None
    without an arrow)."""
    if longest is None:
        return None
    sk = Skeleton(joints)
    limbs = sk.groups("limb")
    name: str | None = longest.name
    if name not in limbs:
        outer = sk.groups(state.level).get(longest.name, (longest.name,))[-1]
        name = next((n for n, members in limbs.items() if outer in members), None)
    return None if name is None else (name, [joints.index(m) for m in limbs[name]])


def build_scene(fb: Feedback, state: ViewState, expert_pose: ExpertPose | None = None,
                history: History | None = None) -> Scene:
    """Everything both views draw for one feedback frame; ``expert_pose``, when given, is what
    the expert view shows instead of the aligned ``fb.expert`` (the ghost keeps that one).
    ``history`` adds the expert's recent path up to the aligned frame (where the ghost is, which
    the learner's arrows point at; in the expert view up to the frame it shows), the joint angle of that limb over the repetition so far,
    and the learner's speed (a still learner after the expert has finished is not "slow")."""
    joints = tuple(fb.joints)
    speed = history.learner_speed(fb) if history is not None else None
    learner_rgb = timing_colours(fb.timing, fb.tempo, waiting_joints(fb, speed))
    aligned = build_body(joints, fb.expert, BODY_RGB)
    shown = aligned if expert_pose is None else build_body(joints, expert_pose.positions, BODY_RGB)
    pose = expert_pose or ExpertPose(fb.expert, fb.expert_velocity)
    arrows = learner_arrows(fb, state)
    longest = longest_arrow(arrows) if (arrows and history is not None and not fb.cue) else None
    limb = path_limb(joints, longest, state)
    path = own_path = None
    if limb is not None and state.show_path:
        path = history.expert_path(fb, limb[1], fb.expert_frame)
        if expert_pose is not None and expert_pose.frame is not None and expert_pose.frame != fb.expert_frame:
            own_path = history.expert_path(fb, limb[1], expert_pose.frame)
    readout = readout_for(limb[0] if limb is not None else None, joints, longest.name if limb is not None else "",
                          state.angle if history is not None else "")
    series = None
    if readout is not None:
        series = history.angle_series(fb, readout)
    return Scene(
        expert=shown,
        learner=build_body(joints, fb.learner, learner_rgb),
        ghost=_recoloured(aligned, GHOST_RGBA),
        expert_arrows=expert_arrows(joints, pose.positions, pose.velocity, state),
        learner_arrows=arrows,
        cue=fb.cue,
        expert_path=path,
        path_name=limb[0] if path is not None else "",
        expert_view_path=own_path,
        rep_id=fb.rep_id,
        time_s=fb.time_s,
        angle=readout or "",
        angle_series=series,
    )
