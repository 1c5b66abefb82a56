"""A held implement (a golf club, a bat) drawn as a thin shaft with the mannequin that holds it.

A marker set's ``[implement]`` gives the implement's two ends (grip and tip) wherever a
recording has its markers (``Motion.meta["implement"]``, :mod:`coach_live.io`).  The engine
compares joints only, and the poses it sends are normalised (retargeted, placed), so the ends
are carried onto each drawn pose here: the rotation that best maps the recording's own joint
centres at that instant onto the drawn ones (Kabsch, least squares over the joints both have),
pivoting at the wrists' midpoint, so the implement stays in the hands exactly as recorded.  The
shaft is drawn from where the hands hold it (the point of the implement's axis nearest the
wrists: the grip markers may sit lower on the shaft) to the tip.

Recorded modes only (``--compare``): the learner's ends come from the learner recording at the
feedback's time, the expert's from the expert's source recording at the canonical frame shown.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model import Motion

#: The joints whose midpoint the implement pivots on (and whose nearest axis point is the grip).
HANDS: tuple[str, ...] = ("r_wrist", "l_wrist")


@dataclass(frozen=True)
class ImplementTrack:
    """One recording's implement: ``name``, sample ``times`` (s from the recording's first frame),
    ``ends`` (T, 2, 3) grip and tip (NaN where not seen), and the recording's own ``joints`` /
    ``positions`` (T, J, 3) at the same samples, to carry the ends onto a drawn pose."""

    name: str
    times: np.ndarray
    ends: np.ndarray
    joints: tuple[str, ...]
    positions: np.ndarray
    #: The median sample interval (s), found once: ``sample`` runs every drawn frame.
    step: float = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "step", float(np.median(np.diff(self.times))) if len(self.times) > 1 else 0.0)

    @classmethod
    def from_motion(cls, motion: Motion) -> "ImplementTrack | None":
        """The implement of a loaded recording (or a slice of one), None without one."""
        imp = motion.meta.get("implement")
        if imp is None or not len(motion.times):
            return None
        k = np.clip(np.searchsorted(imp["times"], motion.times - 1e-9), 0, len(imp["times"]) - 1)
        pos = np.where(motion.valid[:, :, None], motion.positions, np.nan)
        return cls(str(imp["name"]), motion.times - motion.times[0], np.asarray(imp["points"])[k],
                   tuple(motion.joints), pos)

    def sample(self, t: float) -> int | None:
        """The sample nearest ``t`` (s), None when ``t`` is more than half a sample outside."""
        n = len(self.times)
        if not n:
            return None
        k = min(int(np.searchsorted(self.times, t)), n - 1)   # times ascend: the nearest is k - 1 or k
        if k > 0 and abs(self.times[k - 1] - t) <= abs(self.times[k] - t):
            k -= 1
        return k if abs(self.times[k] - t) <= 0.5 * self.step + 1e-9 else None

    def placed(self, t: float, joints: tuple[str, ...], drawn: np.ndarray) -> np.ndarray | None:
        """(2, 3) the shaft's ends at time ``t`` on the drawn pose ``drawn`` (J, 3) in ``joints``
        order: hands end first, then the tip; None where unseen or the poses share < 3 joints."""
        k = self.sample(t)
        if k is None or not np.isfinite(self.ends[k]).all():
            return None
        return carry(self.ends[k], self.joints, self.positions[k], joints, np.asarray(drawn, dtype=np.float64))


def carry(ends: np.ndarray, raw_joints: tuple[str, ...], raw: np.ndarray, joints: tuple[str, ...],
          drawn: np.ndarray) -> np.ndarray | None:
    """``ends`` (2, 3: grip, tip) of a pose ``raw`` moved with it onto ``drawn``: rotated by the
    best rigid rotation of the joints both poses have (no reflection), about the wrists'
    midpoint (else the joints' centroid), which lands on the drawn one; then the grip end moved
    along the shaft to the point nearest that midpoint.  None with fewer than 3 shared joints."""
    both = [(raw_joints.index(j), i) for i, j in enumerate(joints)
            if j in raw_joints and np.isfinite(raw[raw_joints.index(j)]).all() and np.isfinite(drawn[i]).all()]
    if len(both) < 3:
        return None
    a = raw[[r for r, _ in both]]
    b = drawn[[d for _, d in both]]
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    fix = np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T)) or 1.0])
    rot = vt.T @ fix @ u.T
    shared = [j for j in HANDS if j in raw_joints and j in joints
              and np.isfinite(raw[raw_joints.index(j)]).all() and np.isfinite(drawn[joints.index(j)]).all()]
    if len(shared) == len(HANDS):
        pa = raw[[raw_joints.index(j) for j in HANDS]].mean(axis=0)
        pb = drawn[[joints.index(j) for j in HANDS]].mean(axis=0)
    else:
        pa, pb = ca, cb
    out = (np.asarray(ends, dtype=np.float64) - pa) @ rot.T + pb
    axis = out[1] - out[0]
    n = float(axis @ axis)
    if len(shared) == len(HANDS) and n > 1e-12:
        out[0] = out[0] + ((pb - out[0]) @ axis) / n * axis
    return out


@dataclass(frozen=True)
class Implements:
    """The implements of a comparison: the ``learner``'s and the ``expert``'s tracks (either
    None), and the expert's canonical rate (its frame ``k`` is ``k / rate`` s into its source)."""

    learner: ImplementTrack | None
    expert: ImplementTrack | None
    expert_rate_hz: float

    def shafts(self, time_s: float, joints: tuple[str, ...], learner: np.ndarray, expert_frame: int,
               expert: np.ndarray) -> dict[str, tuple[str, np.ndarray]]:
        """View name → (implement name, (2, 3) ends) for the learner pose at ``time_s`` and the
        expert pose shown at canonical frame ``expert_frame``."""
        out = {}
        for view, track, t, pose in (("learner", self.learner, time_s, learner),
                                     ("expert", self.expert, expert_frame / self.expert_rate_hz, expert)):
            ends = track.placed(t, joints, pose) if track is not None else None
            if ends is not None:
                out[view] = (track.name, ends)
        return out
