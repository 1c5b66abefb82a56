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
from dataclasses import dataclass, field

import numpy as np

from ..model import GROUP_LEVELS, TIMING_FAST, TIMING_SLOW, Feedback, Skeleton

#: What the expert view plays: the frame aligned to the learner, or the expert's own clock.
EXPERT_TIMES: tuple[str, ...] = ("aligned", "own")
#: Joints the cue arrow starts from, first present one wins (the body's root, then the core).
CUE_ROOTS: tuple[str, ...] = ("pelvis", "chest")

BODY_RGB = np.array([0.80, 0.77, 0.72])
FAST_RGB = np.array([0.95, 0.12, 0.10])
SLOW_RGB = np.array([0.12, 0.30, 1.00])
GHOST_RGBA = np.array([1.00, 0.82, 0.30, 0.45])
EXPERT_ARROW_RGBA = np.array([0.95, 0.10, 0.08, 1.0])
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

    def toggle_expert_time(self) -> None:
        """Aligned ⇄ own time."""
        self.expert_time = EXPERT_TIMES[(EXPERT_TIMES.index(self.expert_time) + 1) % len(EXPERT_TIMES)]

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


@dataclass(frozen=True)
class ExpertPose:
    """The pose the expert view shows when it is not the aligned one (``Feedback.expert``):
    (J, 3) positions and (J, 3) velocities (m/s) in the feedback's joint order."""

    positions: np.ndarray
    velocity: np.ndarray


def timing_colours(timing: np.ndarray, tempo: np.ndarray) -> np.ndarray:
    """Per-joint RGB: body colour, blended toward red (too fast) or blue (too slow).

    The blend grows with how far the tempo ratio is off, ``|log2(tempo)|`` (a ratio of 2 or 1/2
    is full colour); a flagged joint is always at least 45 % coloured so it never looks "ok".
    """
    timing = np.asarray(timing)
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


def build_body(joints: tuple[str, ...], positions: np.ndarray, rgb: np.ndarray) -> Body:
    """An opaque mannequin for ``positions`` (J, 3); ``rgb`` is (3,) or per joint (J, 3)."""
    pos = np.asarray(positions, dtype=np.float64)
    rgb = np.broadcast_to(np.asarray(rgb, dtype=np.float64), (len(joints), 3))
    colours = np.hstack([rgb, np.ones((len(joints), 1))])
    radii = np.array([JOINT_RADIUS.get(j, DEFAULT_JOINT_RADIUS) for j in joints])
    sk = Skeleton(joints)
    index = {j: i for i, j in enumerate(joints)}
    pairs = [(index[p], index[c]) for p, c in sk.bones()
             if np.isfinite(pos[index[p]]).all() and np.isfinite(pos[index[c]]).all()]
    pi = np.array([p for p, _ in pairs], dtype=np.int64)
    ci = np.array([c for _, c in pairs], dtype=np.int64)
    bone_r = np.array([BONE_RADIUS.get(joints[c], DEFAULT_BONE_RADIUS) for c in ci])
    bone_col = (colours[pi] + colours[ci]) / 2.0 if len(pairs) else np.zeros((0, 4))
    if len(pairs):
        bone_col[:, :3] = colours[ci, :3]  # a limb part takes its distal joint's timing colour
    return Body(tuple(joints), pos, radii, colours, pos[pi].reshape(-1, 3), pos[ci].reshape(-1, 3),
                bone_r, bone_col.reshape(-1, 4))


def _recoloured(body: Body, rgba: np.ndarray) -> Body:
    """``body`` in one RGBA colour, sharing its geometry (the ghost is the expert's mannequin)."""
    return dataclasses.replace(body, colours=np.tile(rgba, (len(body.joints), 1)),
                               bone_colours=np.tile(rgba, (len(body.bone_radii), 1)))


def _group_means(values: np.ndarray, members: list[int], usable: np.ndarray) -> np.ndarray | None:
    idx = [i for i in members if usable[i]]
    if not idx:
        return None
    return values[idx].mean(axis=0)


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
    index = {j: i for i, j in enumerate(joints)}
    usable = np.asarray(fb.enabled, dtype=bool) & np.isfinite(fb.diff).all(axis=1) & np.isfinite(fb.learner).all(axis=1)
    engine = {a.name: a for a in fb.arrows} if fb.arrows and fb.level == state.level else {}
    out = []
    for name, members in Skeleton(joints).groups(state.level).items():
        if set(members) <= state.hidden_joints:
            continue
        if name in engine:
            origin, vector = np.asarray(engine[name].origin, float), np.asarray(engine[name].vector, float)
        else:
            idx = [index[m] for m in members]
            origin = _group_means(fb.learner, idx, usable)
            vector = _group_means(fb.diff, idx, usable)
            if origin is None or vector is None:
                continue
        length = float(np.linalg.norm(vector))
        if np.isfinite(length) and length > 1e-6 and length >= state.sensitivity:
            out.append(Arrow3D(name, origin, vector))
    return out


def expert_arrows(joints: tuple[str, ...], positions: np.ndarray, velocity: np.ndarray,
                  state: ViewState) -> list[Arrow3D]:
    """Red arrows on the expert: where each part is heading (velocity × EXPERT_ARROW_SECONDS)."""
    index = {j: i for i, j in enumerate(joints)}
    usable = np.isfinite(positions).all(axis=1) & np.isfinite(velocity).all(axis=1)
    out = []
    for name, members in Skeleton(joints).groups(state.level).items():
        if set(members) <= state.hidden_joints:
            continue
        idx = [index[m] for m in members]
        origin = _group_means(positions, idx, usable)
        vel = _group_means(velocity, idx, usable)
        if origin is None or vel is None:
            continue
        vector = vel * EXPERT_ARROW_SECONDS
        if float(np.linalg.norm(vector)) >= MIN_EXPERT_ARROW:
            out.append(Arrow3D(name, origin, vector))
    return out


def build_scene(fb: Feedback, state: ViewState, expert_pose: ExpertPose | None = None) -> Scene:
    """Everything both views draw for one feedback frame; ``expert_pose``, when given, is what
    the expert view shows instead of the aligned ``fb.expert`` (the ghost keeps that one)."""
    joints = tuple(fb.joints)
    learner_rgb = timing_colours(fb.timing, fb.tempo)
    aligned = build_body(joints, fb.expert, BODY_RGB)
    shown = aligned if expert_pose is None else build_body(joints, expert_pose.positions, BODY_RGB)
    pose = expert_pose or ExpertPose(fb.expert, fb.expert_velocity)
    return Scene(
        expert=shown,
        learner=build_body(joints, fb.learner, learner_rgb),
        ghost=_recoloured(aligned, GHOST_RGBA),
        expert_arrows=expert_arrows(joints, pose.positions, pose.velocity, state),
        learner_arrows=learner_arrows(fb, state),
        cue=fb.cue,
    )
