"""The motion model shared by every layer: skeleton, motion, and the data that crosses processes.

Conventions (everywhere in coach_live): SI units (metres, seconds, radians), right-handed
coordinates with **Y up**, float64 arrays, joint names in lower snake case.  Timestamps taken
at capture come from ``time.monotonic_ns()``.

This module holds plain data only: no file formats, no signal processing, no sockets.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Iterator, Sequence

import numpy as np

#: The 19 joint centres of the source design, plus the derived ``chest`` (core, the root)
#: and ``pelvis`` (mid-hips).  This order is the canonical order of every array.
JOINTS: tuple[str, ...] = (
    "chest",
    "head",
    "r_shoulder", "r_elbow", "r_wrist", "r_hand",
    "l_shoulder", "l_elbow", "l_wrist", "l_hand",
    "pelvis",
    "r_hip", "r_knee", "r_ankle", "r_heel", "r_toe",
    "l_hip", "l_knee", "l_ankle", "l_heel", "l_toe",
)

#: Parent of each joint in the body tree; the root (``chest``) has none.
PARENTS: dict[str, str | None] = {
    "chest": None,
    "head": "chest",
    "r_shoulder": "chest", "r_elbow": "r_shoulder", "r_wrist": "r_elbow", "r_hand": "r_wrist",
    "l_shoulder": "chest", "l_elbow": "l_shoulder", "l_wrist": "l_elbow", "l_hand": "l_wrist",
    "pelvis": "chest",
    "r_hip": "pelvis", "r_knee": "r_hip", "r_ankle": "r_knee", "r_heel": "r_ankle", "r_toe": "r_ankle",
    "l_hip": "pelvis", "l_knee": "l_hip", "l_ankle": "l_knee", "l_heel": "l_ankle", "l_toe": "l_ankle",
}

#: Joints that lie on the trunk; used to fit rigid placements (they move least relative to each other).
TORSO_JOINTS: tuple[str, ...] = ("chest", "r_shoulder", "l_shoulder", "pelvis", "r_hip", "l_hip")

#: Aggregation levels, finest first.  Each level maps a group name to the joints it averages.
#: ``joint`` is the identity level; ``segment`` follows the source design's examples
#: (forearm = elbow + wrist); ``limb`` gives one arrow per limb.
GROUP_LEVELS: tuple[str, ...] = ("joint", "segment", "limb")

_SEGMENT_GROUPS: dict[str, tuple[str, ...]] = {
    "head": ("head",),
    "torso": ("chest", "pelvis"),
    "shoulders": ("r_shoulder", "l_shoulder"),
    "hips": ("r_hip", "l_hip"),
}
_LIMB_GROUPS: dict[str, tuple[str, ...]] = {
    "head": ("head",),
    "torso": ("chest", "r_shoulder", "l_shoulder", "pelvis", "r_hip", "l_hip"),
}
for _s in ("r", "l"):
    _SEGMENT_GROUPS.update({
        f"{_s}_upper_arm": (f"{_s}_shoulder", f"{_s}_elbow"),
        f"{_s}_forearm": (f"{_s}_elbow", f"{_s}_wrist"),
        f"{_s}_hand": (f"{_s}_wrist", f"{_s}_hand"),
        f"{_s}_thigh": (f"{_s}_hip", f"{_s}_knee"),
        f"{_s}_shank": (f"{_s}_knee", f"{_s}_ankle"),
        f"{_s}_foot": (f"{_s}_ankle", f"{_s}_heel", f"{_s}_toe"),
    })
    _LIMB_GROUPS.update({
        f"{_s}_arm": (f"{_s}_shoulder", f"{_s}_elbow", f"{_s}_wrist", f"{_s}_hand"),
        f"{_s}_leg": (f"{_s}_hip", f"{_s}_knee", f"{_s}_ankle", f"{_s}_heel", f"{_s}_toe"),
    })

GROUPS: dict[str, dict[str, tuple[str, ...]]] = {
    "joint": {j: (j,) for j in JOINTS},
    "segment": _SEGMENT_GROUPS,
    "limb": _LIMB_GROUPS,
}


@dataclass(frozen=True)
class Skeleton:
    """A set of joint centres (a subset of :data:`JOINTS`, in canonical order) and their tree.

    A marker set that lacks a joint yields a skeleton without it; a missing parent is bridged
    to the nearest present ancestor so the tree stays connected.
    """

    joints: tuple[str, ...] = JOINTS

    def __post_init__(self) -> None:
        unknown = [j for j in self.joints if j not in PARENTS]
        if unknown:
            raise ValueError(f"unknown joint names {unknown}; known joints: {', '.join(JOINTS)}")
        ordered = tuple(j for j in JOINTS if j in set(self.joints))
        object.__setattr__(self, "joints", ordered)

    def __len__(self) -> int:
        return len(self.joints)

    def __contains__(self, name: object) -> bool:
        return name in self.joints

    def index(self, name: str) -> int:
        """Position of ``name`` in this skeleton's arrays."""
        return self.joints.index(name)

    def parent(self, name: str) -> str | None:
        """Nearest ancestor of ``name`` that this skeleton carries (None for the root)."""
        p = PARENTS[name]
        while p is not None and p not in self.joints:
            p = PARENTS[p]
        return p

    def parent_indices(self) -> np.ndarray:
        """Index of each joint's parent (-1 for roots), aligned with :attr:`joints`."""
        out = np.full(len(self.joints), -1, dtype=np.int64)
        for i, j in enumerate(self.joints):
            p = self.parent(j)
            if p is not None:
                out[i] = self.index(p)
        return out

    def bones(self) -> list[tuple[str, str]]:
        """(parent, child) pairs, parents before children (root-outward order)."""
        return [(p, j) for j in self.joints if (p := self.parent(j)) is not None]

    def intersection(self, other: "Skeleton") -> "Skeleton":
        """The joints both skeletons carry: what a comparison between them can use."""
        return Skeleton(tuple(j for j in self.joints if j in other.joints))

    def groups(self, level: str) -> dict[str, tuple[str, ...]]:
        """Aggregation groups at ``level`` restricted to the joints present (empty groups dropped)."""
        if level not in GROUPS:
            raise ValueError(f"unknown aggregation level {level!r}; choose one of {', '.join(GROUP_LEVELS)}")
        out = {}
        for name, members in GROUPS[level].items():
            present = tuple(m for m in members if m in self.joints)
            if present:
                out[name] = present
        return out


@dataclass
class Motion:
    """Joint-centre trajectories of one performer.

    ``positions`` is (T, J, 3) float64 in metres, Y up; ``valid`` (T, J) marks samples that were
    measured (or gap-filled, see ``meta['filled']``); invalid samples hold NaN.
    """

    times: np.ndarray
    positions: np.ndarray
    valid: np.ndarray
    joints: tuple[str, ...]
    rate_hz: float
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.times = np.asarray(self.times, dtype=np.float64)
        self.positions = np.asarray(self.positions, dtype=np.float64)
        self.valid = np.asarray(self.valid, dtype=bool)
        self.joints = tuple(self.joints)
        t, j = len(self.times), len(self.joints)
        if self.positions.shape != (t, j, 3):
            raise ValueError(f"positions has shape {self.positions.shape}, expected {(t, j, 3)}")
        if self.valid.shape != (t, j):
            raise ValueError(f"valid has shape {self.valid.shape}, expected {(t, j)}")

    @property
    def skeleton(self) -> Skeleton:
        return Skeleton(self.joints)

    @property
    def n_frames(self) -> int:
        return len(self.times)

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0]) if len(self.times) > 1 else 0.0

    @property
    def performer_id(self) -> str:
        return str(self.meta.get("performer_id", "p1"))

    def joint(self, name: str) -> np.ndarray:
        """(T, 3) trajectory of one joint."""
        return self.positions[:, self.joints.index(name)]

    def select(self, joints: Sequence[str]) -> "Motion":
        """The same motion restricted to ``joints`` (kept in canonical order)."""
        keep = [j for j in JOINTS if j in set(joints) and j in self.joints]
        idx = [self.joints.index(j) for j in keep]
        return replace(self, positions=self.positions[:, idx], valid=self.valid[:, idx],
                       joints=tuple(keep), meta=dict(self.meta))

    def slice_time(self, start: float | None = None, stop: float | None = None) -> "Motion":
        """Frames with ``start <= time <= stop`` (seconds, in this motion's own time base)."""
        m = np.ones(len(self.times), dtype=bool)
        if start is not None:
            m &= self.times >= start - 1e-9
        if stop is not None:
            m &= self.times <= stop + 1e-9
        return replace(self, times=self.times[m], positions=self.positions[m], valid=self.valid[m],
                       meta=dict(self.meta))

    def frames(self, performer_id: str | None = None, seq_start: int = 0) -> Iterator["Frame"]:
        """The motion as a stream of :class:`Frame` s, as a driver would deliver it."""
        pid = performer_id or self.performer_id
        t0 = self.times[0] if len(self.times) else 0.0
        for k in range(len(self.times)):
            yield Frame(performer_id=pid, seq=seq_start + k, time_s=float(self.times[k] - t0),
                        capture_ns=0, joints=self.joints, positions=self.positions[k],
                        valid=self.valid[k], source="file")


#: Where a frame came from (travels in the wire header).
SOURCE_KINDS: dict[str, int] = {"unknown": 0, "file": 1, "optical": 2, "inertial": 3, "replay": 4, "synthetic": 5}


@dataclass
class Frame:
    """One sample of one performer's joint centres, as delivered by a driver.

    ``time_s`` is the sample time in the source's own time base (seconds, monotonic within a
    stream; it drives resampling); ``capture_ns`` is ``time.monotonic_ns()`` at the earliest
    point of capture on this host (0 when unknown, e.g. offline files), used for latency.
    ``estimated`` marks joints that were not measured (e.g. a segment without a sensor).
    ``calibration`` counts the body calibrations an inertial driver's frames were solved with
    (0 for sources without one); it stays in the driver process, whose publisher ends the
    performer's stream when it changes (the engine then measures the learner afresh).
    """

    performer_id: str
    seq: int
    time_s: float
    capture_ns: int
    joints: tuple[str, ...]
    positions: np.ndarray
    valid: np.ndarray
    source: str = "unknown"
    estimated: np.ndarray | None = None
    calibration: int = 0


#: Timing states of a joint, as written in CSV files and shown in the viewer.
TIMING_OK, TIMING_FAST, TIMING_SLOW = 0, 1, -1
TIMING_NAMES: dict[int, str] = {TIMING_OK: "ok", TIMING_FAST: "fast", TIMING_SLOW: "slow"}


@dataclass
class RepetitionEvent:
    """A repetition started or ended (``kind`` is ``"start"`` or ``"end"``)."""

    performer_id: str
    rep_id: int
    kind: str
    time_s: float
    start_s: float
    end_s: float | None = None
    distance: float | None = None
    score: float | None = None


@dataclass
class Arrow:
    """One aggregated difference arrow: drawn from ``origin`` along ``vector`` (metres)."""

    name: str
    origin: np.ndarray
    vector: np.ndarray
    visible: bool


class ArrowSet(Sequence[Arrow]):
    """The arrows of one feedback frame as arrays: ``names`` (G,), ``origins`` and ``vectors``
    (G, 3), ``visible`` (G,).  A sequence of :class:`Arrow`, built only when one is looked at:
    the engine makes a set every frame, while most consumers (the wire, a recorder) only read
    the arrays.  Equal to any sequence of equal arrows."""

    __slots__ = ("names", "origins", "vectors", "visible", "_items")

    def __init__(self, names: Sequence[str], origins: np.ndarray, vectors: np.ndarray, visible: np.ndarray) -> None:
        self.names, self.origins, self.vectors, self.visible = names, origins, vectors, visible
        self._items: list[Arrow] | None = None

    def _arrows(self) -> list[Arrow]:
        if self._items is None:
            self._items = list(map(Arrow, self.names, list(self.origins), list(self.vectors), self.visible.tolist()))
        return self._items

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, index):  # type: ignore[override]   (int -> Arrow, slice -> list)
        return self._arrows()[index]

    def __iter__(self) -> Iterator[Arrow]:
        return iter(self._arrows())

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Sequence):
            return NotImplemented
        return len(self) == len(other) and all(_same_arrow(a, b) for a, b in zip(self, other))

    def __repr__(self) -> str:
        return f"ArrowSet({self._arrows()!r})"


def _same_arrow(a: Arrow, b: object) -> bool:
    return (isinstance(b, Arrow) and a.name == b.name and bool(a.visible) == bool(b.visible)
            and np.array_equal(a.origin, b.origin) and np.array_equal(a.vector, b.vector))


@dataclass
class Feedback:
    """The engine's verdict for one output frame of one performer.

    Positions are in the expert's frame after normalisation: ``learner`` is the learner frame
    as compared, ``expert`` the expert pose at the aligned frame, ``expert_velocity`` the
    expert's own movement (m/s) there.  ``diff`` = expert - learner per joint (the direction
    the learner should move).  ``timing`` holds ``TIMING_*`` codes per joint.

    ``tempo`` / ``timing`` are per joint (each body part on its own timing); ``body_tempo`` /
    ``body_timing`` are the whole-body summary (the one body path's tempo and its verdict).

    ``cue`` is empty while the learner is inside a repetition.  Between repetitions the engine
    sets it to one short instruction for the whole body (e.g. "1.2 m back to the start"),
    ``expert`` then holds whichever of the expert's end and start poses the learner is nearer,
    and every arrow is hidden: per-joint arrows toward a pose the learner is not performing
    would only be noise.
    """

    performer_id: str
    seq: int
    frame: int
    time_s: float
    capture_ns: int
    expert_frame: int
    joints: tuple[str, ...]
    learner: np.ndarray
    expert: np.ndarray
    expert_velocity: np.ndarray
    diff: np.ndarray
    distance: np.ndarray
    tempo: np.ndarray
    timing: np.ndarray
    enabled: np.ndarray
    rep_id: int = -1
    progress: float = 0.0
    score: float = float("nan")
    level: str = "joint"
    sensitivity: float = 0.0
    arrows: Sequence[Arrow] = field(default_factory=list)
    directive: str = ""
    events: list[RepetitionEvent] = field(default_factory=list)
    cue: str = ""
    body_tempo: float = 1.0
    body_timing: int = 0

    def timing_names(self) -> list[str]:
        return [TIMING_NAMES[int(c)] for c in self.timing]


@dataclass
class ImuSample:
    """One reading of one inertial sensor, in the sensor's own frame, SI units.

    ``acc`` is specific force (m/s², includes gravity's reaction), ``gyr`` angular rate (rad/s),
    ``mag`` magnetic field (µT, or None), ``quat`` the device's own orientation estimate as
    (w, x, y, z) sensor-to-world (or None when the device reports raw signals only).
    ``time_s`` is the device's sample time (seconds); ``capture_ns`` is ``time.monotonic_ns()``
    when the host received it.
    """

    sensor_id: str
    time_s: float
    capture_ns: int
    acc: np.ndarray | None = None
    gyr: np.ndarray | None = None
    mag: np.ndarray | None = None
    quat: np.ndarray | None = None
    counter: int | None = None
