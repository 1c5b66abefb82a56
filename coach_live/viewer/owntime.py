"""The expert in its own time: the expert view plays the expert at its own tempo from the start
of the learner's current repetition, and the HUD says how far ahead or behind the learner is.

By default the expert view follows the learner through the alignment (``Feedback.expert_frame``),
so the two move together and a slow learner sees a slow expert.  The source design plays the
expert beside the learner at the expert's own tempo instead.  A repetition's *anchor* is the
first feedback of it (the one that carries its ``start`` event): its time ``t0`` and aligned
expert frame ``f0``, where the learner was in the expert's motion when the repetition began.
From there the expert runs on its own clock: at feedback time ``t`` it is at canonical frame
``f0 + round((t - t0) * rate)`` (held at its last frame once done), while the learner, whose
place in the expert's motion is its aligned frame, is

    lag = (t - t0) - (expert_frame - f0) / rate     seconds behind (negative: ahead),

so a learner at the expert's tempo reads 0 throughout.  Own time runs from a repetition's start
to its end; between repetitions (the ``end`` event, or a ``Feedback.cue``) the expert view shows
the aligned pose again.  Only the expert view changes: the ghost in the learner's view stays at
the aligned frame, because the learner's arrows point at it.  The viewer loads no experts itself
(it sits above the engine): the CLI hands it an :class:`ExpertClip`, or a function that makes one
from the expert name the engine reports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..errors import CoachLiveError
from ..model import Feedback
from .hud import HudInfo
from .moments import FreezeFrames
from .recent import Recent
from .scene import ExpertPose, Scene, ViewState, build_scene

#: A lag smaller than this (s) reads "on time".
ON_TIME_S = 0.05


@dataclass(frozen=True)
class ExpertClip:
    """The expert's canonical motion, as the engine compares with it: ``positions`` and
    ``velocity`` (K, J, 3, metres and m/s, NaN read as 0 like the engine does) in ``joints``
    order at ``rate_hz``; ``profile``, when known, its extremum events (``Expert.profile``), from
    which the key moments are named (``moments.py``; found again from the motion otherwise)."""

    joints: tuple[str, ...]
    positions: np.ndarray
    velocity: np.ndarray
    rate_hz: float
    profile: dict | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        k = len(self.positions)
        shape = (k, len(self.joints), 3)
        if k == 0 or np.shape(self.positions) != shape or np.shape(self.velocity) != shape:
            raise ValueError(f"expert clip: positions {np.shape(self.positions)} and velocity "
                             f"{np.shape(self.velocity)} must both be (frames > 0, {len(self.joints)}, 3)")
        if not self.rate_hz > 0:
            raise ValueError(f"expert clip: rate {self.rate_hz} Hz must be > 0")
        object.__setattr__(self, "joints", tuple(self.joints))
        object.__setattr__(self, "positions", np.nan_to_num(np.asarray(self.positions, dtype=np.float64)))
        object.__setattr__(self, "velocity", np.nan_to_num(np.asarray(self.velocity, dtype=np.float64)))

    @property
    def n_frames(self) -> int:
        return len(self.positions)

    def frame_at(self, start_frame: int, elapsed_s: float) -> int:
        """Canonical frame ``elapsed_s`` seconds after ``start_frame`` at the expert's own rate,
        within the motion."""
        k = start_frame + math.floor(elapsed_s * self.rate_hz + 0.5)
        return int(min(max(k, 0), self.n_frames - 1))


@dataclass(frozen=True)
class OwnTime:
    """What the expert view shows in own time: its ``frame``, that ``pose``, and the learner's
    ``lag_s`` (> 0: behind the expert, < 0: ahead)."""

    frame: int
    pose: ExpertPose
    lag_s: float


def own_time(fb: Feedback, clip: ExpertClip, anchor: tuple[float, int]) -> OwnTime:
    """The expert on its own clock for ``fb``, whose repetition's anchor is ``(t0, f0)``."""
    t0, f0 = anchor
    elapsed = fb.time_s - t0
    frame = clip.frame_at(f0, elapsed)
    lag = elapsed - (fb.expert_frame - f0) / clip.rate_hz
    return OwnTime(frame, ExpertPose(clip.positions[frame], clip.velocity[frame], frame), lag)


def lag_text(lag_s: float) -> str:
    """The HUD's indicator, e.g. ``"own time: learner 0.3 s behind"``."""
    if abs(lag_s) < ON_TIME_S:
        return "own time: learner on time"
    return f"own time: learner {abs(lag_s):.1f} s {'behind' if lag_s > 0 else 'ahead'}"


def repetition_anchor(fb: Feedback, source: object = None) -> tuple[float, int] | None:
    """``(t0, f0)`` of ``fb``'s repetition while it is under way: from the source
    (``source.rep_anchor(fb)``: it has seen the repetition's earlier feedback and events), else
    from ``fb`` itself when it carries the start; None between repetitions or when unknown."""
    lookup = getattr(source, "rep_anchor", None)
    if lookup is not None:
        return lookup(fb)
    starts = any(ev.kind == "start" and ev.rep_id == fb.rep_id for ev in fb.events)
    return (fb.time_s, fb.expert_frame) if starts else None


class ExpertTime:
    """Per frame: the scene, with the expert view in own time when the view state asks for it,
    and the HUD's indicator (``info.expert_time``, ``info.expert_lag_s``).

    ``clip`` is the expert's motion when the CLI knows it; otherwise ``resolve(name)`` makes one
    from the expert name the source reports (``source.expert_spec()``: the engine's status, a
    recorded session's), again whenever that name changes.
    """

    def __init__(self, clip: ExpertClip | None = None,
                 resolve: Callable[[str], ExpertClip] | None = None) -> None:
        self.clip = clip
        self.resolve = resolve
        self._spec: str | None = None     # the name the resolved clip (or failure) belongs to
        self._problem = ""
        self.freeze = FreezeFrames()

    def _clip_for(self, source: object) -> ExpertClip | None:
        spec_of = getattr(source, "expert_spec", None)
        spec = spec_of() if spec_of is not None else None
        if self.resolve is not None and spec and spec != self._spec:
            self._spec = spec
            try:
                self.clip, self._problem = self.resolve(spec), ""
            except (CoachLiveError, ValueError) as exc:
                self.clip, self._problem = None, f"own time: cannot load expert '{spec}' here ({exc})"
        return self.clip

    def choose(self, fb: Feedback, source: object = None) -> tuple[OwnTime | None, str]:
        """(own-time view, indicator text); the view is None (show the aligned expert) when the
        expert's motion is unknown, does not fit the feedback, or no repetition is under way."""
        clip = self._clip_for(source)
        if clip is None:
            return None, self._problem or "own time: expert motion unknown (coach-live view --expert NAME)"
        if clip.joints != tuple(fb.joints) or not 0 <= fb.expert_frame < clip.n_frames:
            return None, "own time: the expert motion does not match the engine's expert"
        if fb.cue:
            return None, "own time: between repetitions"
        anchor = repetition_anchor(fb, source)
        if anchor is None:
            return None, "own time: waiting for a repetition to start"
        own = own_time(fb, clip, anchor)
        return own, lag_text(own.lag_s)

    def scene(self, fb: Feedback | None, state: ViewState, info: HudInfo, source: object = None,
              recent: Recent | None = None) -> Scene | None:
        """The scene to draw for ``fb`` (None: nothing to show) and the indicator in ``info``;
        ``recent`` (the frames drawn before) adds the expert's path, the learner's stillness
        and the expert motion the default view is chosen from; a recorded source adds the
        repetition's freeze frames (``moments.py``) when the view state shows them, and the
        held implements it knows (``source.implements``, ``implement.py``)."""
        info.expert_time, info.expert_lag_s = "", float("nan")
        if fb is None:
            return None
        pose, frame = None, fb.expert_frame
        if state.expert_time == "own":
            own, info.expert_time = self.choose(fb, source)
            if own is not None:
                info.expert_lag_s, pose, frame = own.lag_s, own.pose, own.frame
        clip = self._clip_for(source)
        if recent is None:
            scene = build_scene(fb, state, pose)
        else:
            recent.clip = clip if clip is not None and clip.joints == tuple(fb.joints) else None
            recent.observe(fb)
            scene = build_scene(fb, state, pose, recent)
        if state.show_key_frames:
            scene.key_frames = self.freeze.frames(fb, source, clip)
        implements = getattr(source, "implements", None)
        if implements is not None:
            scene.implements = implements.shafts(fb.time_s, tuple(fb.joints), fb.learner, frame, scene.expert.centres)
        if recent is None:
            return scene
        clip = recent.clip
        if clip is not None:
            scene.expert_motion, scene.motion_key = (lambda: clip.positions), ("clip", id(clip))
        else:
            scene.expert_motion, scene.motion_key = recent.expert_poses, ("recent", fb.performer_id, fb.rep_id)
        return scene
