"""Naming what NatNet streams: labelled-marker ids → marker labels, skeleton bones → joints.

NatNet frames carry labelled markers as ``id = model_id << 16 | marker_number`` and skeleton
bones as rigid bodies; only MODELDEF says what they are.  A labelled marker of model *m*,
marker *j* is marker *j* (1-based) of the marker set whose name is the name of the rigid body,
skeleton or asset with streaming id *m*; when no description has id *m* (plain marker sets, our
simulator) it is the *m*-th marker set other than Motive's ``all``.  Labels are the marker names,
prefixed ``Set:Marker`` only where a name occurs in more than one set.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from . import protocol as P

#: Motive skeleton bone name → the joint centre at the bone's origin (global coordinates).
BONE_JOINTS: dict[str, str] = {
    "Hip": "pelvis", "Chest": "chest", "Head": "head",
    "RUArm": "r_shoulder", "RFArm": "r_elbow", "RHand": "r_wrist", "RFinger": "r_hand",
    "LUArm": "l_shoulder", "LFArm": "l_elbow", "LHand": "l_wrist", "LFinger": "l_hand",
    "RThigh": "r_hip", "RShin": "r_knee", "RFoot": "r_ankle", "RHeel": "r_heel", "RToe": "r_toe",
    "LThigh": "l_hip", "LShin": "l_knee", "LFoot": "l_ankle", "LHeel": "l_heel", "LToe": "l_toe",
}


class MarkerTable:
    """Vectorised lookup from labelled-marker ids to columns of ``labels``."""

    def __init__(self, ids: list[int], labels: list[str]) -> None:
        self.labels = tuple(labels)
        ids_arr = np.asarray(ids, dtype=np.int64)
        self._order = np.argsort(ids_arr, kind="stable")
        self._sorted = ids_arr[self._order]
        self._seen_ids: np.ndarray | None = None          # the last frame's ids (usually repeat)
        self._seen: tuple[np.ndarray, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.labels)

    def columns(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(mask, cols)``: which of ``ids`` are known and their columns."""
        if not len(self._sorted):
            return np.zeros(len(ids), bool), np.zeros(0, np.int64)
        pos = np.searchsorted(self._sorted, ids)
        pos = np.minimum(pos, len(self._sorted) - 1)
        mask = self._sorted[pos] == ids
        return mask, self._order[pos[mask]]

    def points(self, labeled: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M, 3) float64 positions (NaN where missing or occluded) and (M,) valid of one frame."""
        m = len(self.labels)
        ids = labeled["id"]
        seen = self._seen_ids
        if seen is None or len(seen) != len(ids) or not np.array_equal(seen, ids):
            self._seen_ids = np.array(ids)
            self._seen = self.columns(self._seen_ids.astype(np.int64))
        mask, cols = self._seen
        pos = labeled["pos"]
        ok = (labeled["params"] & P.MARKER_OCCLUDED) == 0
        if not mask.all():
            pos, ok = pos[mask], ok[mask]
        ok &= np.isfinite(pos).all(axis=1)
        pts = np.full((m, 3), np.nan)
        valid = np.zeros(m, bool)
        cols = cols[ok]
        # to float64 by the assignment, finite values only: a signalling NaN (garbage on the
        # wire, never a tracker's) would make a cast of the whole field warn
        pts[cols] = pos[ok]
        valid[cols] = True
        return pts, valid


class LinearJoints:
    """Joint centres that are fixed weighted sums of labelled markers, read straight from a frame.

    The same result as :meth:`MarkerTable.points` followed by a marker set without non-linear
    (virtual) columns — ``weights`` (J, M) over the table's labels; a joint is valid when every
    marker it weighs is present, not occluded and finite — in one compiled call
    (:func:`.kernels.linear_joints`): the frame's id layout (which repeats from frame to frame)
    is compiled once into weights over the frame's own record order.  This is the driver's hot
    path, run right after each datagram wakes the process, when every extra call costs several
    times what it costs warm.
    """

    def __init__(self, table: MarkerTable, weights: np.ndarray) -> None:
        self._kernel = load_linear_joints()
        self.table = table
        self.weights = np.asarray(weights, dtype=np.float64)
        self._ids: bytes | None = None            # the id layout compiled (raw bytes)
        self._layout: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def _compile(self, ids: np.ndarray, raw: bytes) -> None:
        self._ids = raw
        mask, cols = self.table.columns(ids.astype(np.int64))
        if len(np.unique(cols)) != len(cols):
            self._layout = None                    # a label streamed twice: the general path decides
            return
        absent = np.ones(self.weights.shape[1], bool)
        absent[cols] = False
        missing = (self.weights[:, absent] != 0).any(axis=1)
        self._layout = (np.flatnonzero(mask), np.ascontiguousarray(self.weights[:, cols]), missing)

    def apply(self, labeled: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(J, 3) float64 joint positions (NaN where invalid) and (J,) valid; None when the
        frame streams a label twice (use the table and the marker set instead)."""
        ids = labeled["id"]
        raw = ids.tobytes()
        if raw != self._ids:
            self._compile(ids, raw)
        if self._layout is None:
            return None
        rows, w, missing = self._layout
        n = len(w)
        pos, valid = np.empty((n, 3)), np.empty(n, bool)
        self._kernel(labeled["pos"], labeled["params"], rows, w, missing, P.MARKER_OCCLUDED, pos, valid)
        return pos, valid


def load_linear_joints() -> Callable[..., None]:
    """:func:`.kernels.linear_joints`, loaded and warmed up (about 0.5 s the first time in a
    process: numba's import and cache; a compile on a machine's first run)."""
    from . import kernels

    kernels.warm_up()
    return kernels.linear_joints


def marker_table(model: P.ModelDef) -> MarkerTable:
    """Labels of every labelled marker MODELDEF describes."""
    sets = [d for d in model.of(P.MarkerSetDescription) if d.name.lower() != "all"]
    names_by_id: dict[int, str] = {}
    for d in model.descriptions:
        if isinstance(d, (P.RigidBodyDescription, P.SkeletonDescription, P.AssetDescription)):
            names_by_id.setdefault(d.id, d.name)
    count: dict[str, int] = {}
    for s in sets:
        for m in s.markers:
            count[m] = count.get(m, 0) + 1
    ids: list[int] = []
    labels: list[str] = []
    for index, s in enumerate(sets, start=1):
        model_ids = [mid for mid, name in names_by_id.items() if name == s.name] or [index]
        for mid in model_ids:
            for j, m in enumerate(s.markers, start=1):
                ids.append((mid << 16) | j)
                labels.append(m if count[m] == 1 else f"{s.name}:{m}")
    return MarkerTable(ids, labels)


def skeleton_bones(model: P.ModelDef, skeleton: str | None = None
                   ) -> tuple[int, dict[int, str]] | None:
    """``(skeleton id, {bone id: joint})`` of the first (or named) skeleton, or None.

    Bone ids are the low 16 bits: frames stream them as ``skeleton_id << 16 | bone_id``."""
    for d in model.of(P.SkeletonDescription):
        if skeleton and d.name != skeleton:
            continue
        out: dict[int, str] = {}
        for rb in d.rigid_bodies:
            bone = rb.name.rsplit("_", 1)[-1]
            joint = BONE_JOINTS.get(bone)
            if joint is not None:
                out[rb.id & 0xFFFF] = joint
        if out:
            return d.id, out
    return None
