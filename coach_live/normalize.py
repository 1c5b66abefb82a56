"""Body-proportion normalisation: make a learner comparable with an expert of another build.

Three steps (after ``algorithms.md`` §8), the same on a stream (:class:`Normalizer`) and on a
whole motion (:func:`normalize_motion`):

1. **Bone lengths** of the learner are the medians over a calibration window (the first
   ``calibration_s`` seconds); the expert's are the medians over its whole motion.
2. **Retarget** the learner root-outward onto the expert's bone lengths:
   ``p'_child = p'_parent + L_expert · unit(p_child − p_parent)``.  Every segment direction
   (joint angle) is kept exactly; only lengths change.  A joint whose parent chain is invalid in
   a frame is invalid too (its direction is unknown).
3. **Rigid placement**: translation of the root plus a rotation about the vertical (Y) only,
   from a 2-D Kabsch fit on the torso joints' root-relative horizontal components (a proper
   rotation, gravity kept).  ``placement="repetition"`` (the engine's default for optical
   learners) leaves the placement to the comparator, which refits it at the start of every
   repetition on the aligned frames and scales the body's path to the expert's size
   (:mod:`coach_live.engine.placement`); this stage then only retargets, and its calibration
   holds the first guess (the ``"once"`` fit).  ``"once"`` fits it once, over the calibration
   window, so real differences of the whole-body path (a lower jump, a drifting stance) still
   show, but the window must show the same pose as the expert's first half second;
   ``"per_frame"`` re-fits every frame (root centred on the expert's calibration root
   position, yaw aligned); ``"none"`` keeps the learner where it is.

The expert must go through the same pipeline onto itself (``normalize_motion(expert, expert)``)
so both sides carry the same constant bone lengths; that makes a learner that *is* the expert
(or a rescaled, rotated, moved copy of it) come back equal to the expert to rounding.
Invalid joints are skipped in the fits and stay invalid (NaN) in the output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from .jit import kernel
from .stage import Stage
from .model import TORSO_JOINTS, Frame, Motion, Skeleton

PLACEMENTS = ("repetition", "once", "per_frame", "none")


@dataclass
class ExpertReference:
    """What the normaliser needs from the expert: plain arrays (saveable with :meth:`as_arrays`)."""

    joints: tuple[str, ...]
    parents: np.ndarray            # (J,) parent index per joint, -1 for the root
    lengths: np.ndarray            # (n_bones,) expert median bone lengths, bones = Skeleton(joints).bones()
    torso_template: np.ndarray     # (J, 3) mean root-relative position of torso joints over the window (NaN elsewhere)
    root_position: np.ndarray      # (3,) mean root position over the calibration window
    calibration_s: float

    def as_arrays(self, prefix: str = "ref_") -> dict[str, np.ndarray]:
        """The reference as named arrays, e.g. for an ``.npz`` file."""
        return {prefix + "joints": np.array(self.joints), prefix + "parents": self.parents,
                prefix + "lengths": self.lengths, prefix + "torso_template": self.torso_template,
                prefix + "root_position": self.root_position,
                prefix + "calibration_s": np.array(self.calibration_s)}

    @classmethod
    def from_arrays(cls, arrays, prefix: str = "ref_") -> "ExpertReference":
        """Inverse of :meth:`as_arrays`."""
        return cls(joints=tuple(str(j) for j in arrays[prefix + "joints"]),
                   parents=np.asarray(arrays[prefix + "parents"], dtype=np.int64),
                   lengths=np.asarray(arrays[prefix + "lengths"], dtype=np.float64),
                   torso_template=np.asarray(arrays[prefix + "torso_template"], dtype=np.float64),
                   root_position=np.asarray(arrays[prefix + "root_position"], dtype=np.float64),
                   calibration_s=float(arrays[prefix + "calibration_s"]))


@dataclass
class Calibration:
    """What the normaliser learned about the learner; plain arrays, saveable."""

    joints: tuple[str, ...]
    lengths: np.ndarray            # (n_bones,) learner median bone lengths over the window
    rotation: np.ndarray           # (3, 3) yaw-only rotation applied after retargeting
    translation: np.ndarray        # (3,)
    #: the rigid part is applied here ("once"), or is only the comparator's first guess ("repetition")
    applied: bool = True


# -- array kernels shared by the stream and the batch ------------------------------------------

def _bone_pairs(parents: np.ndarray) -> list[tuple[int, int]]:
    """(parent, child) index pairs root-outward (the order of ``Skeleton.bones()``)."""
    return [(int(p), c) for c, p in enumerate(parents) if p >= 0]


def bone_lengths(positions: np.ndarray, valid: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """(T, n_bones) bone lengths, NaN where either end is invalid."""
    pairs = _bone_pairs(parents)
    out = np.full((positions.shape[0], len(pairs)), np.nan)
    for b, (p, c) in enumerate(pairs):
        ok = valid[:, p] & valid[:, c]
        out[ok, b] = np.linalg.norm(positions[ok, c] - positions[ok, p], axis=1)
    return out


def _median_lengths(positions: np.ndarray, valid: np.ndarray, parents: np.ndarray) -> np.ndarray:
    lengths = bone_lengths(positions, valid, parents)
    out = np.full(lengths.shape[1], np.nan)
    for b in range(lengths.shape[1]):
        col = lengths[:, b]
        col = col[np.isfinite(col)]
        if col.size:
            out[b] = np.median(col)
    return out




class _Tree:
    """Precomputed chains of a skeleton: each joint's root and its (J, J) path matrix
    (``path[c, b]`` = 1 when joint b's bone to its parent lies between c's root and c)."""

    def __init__(self, parents: np.ndarray, lengths: np.ndarray):
        n = len(parents)
        self.root = np.arange(n)
        self.path = np.zeros((n, n))
        for c in range(n):
            j = c
            while parents[j] >= 0:
                self.path[c, j] = 1.0
                j = int(parents[j])
            self.root[c] = j
        self.has_parent = parents >= 0
        self.roots = np.flatnonzero(~self.has_parent)
        self.parent = np.where(self.has_parent, parents, np.arange(n))
        self.bone_len = np.zeros(n)
        self.bone_len[self.has_parent] = lengths
        self.all_finite = bool(np.isfinite(self.bone_len).all())
        depth = self.path.sum(axis=1)
        self.order = np.argsort(depth, kind="stable")      # every parent before its children


def retarget(positions: np.ndarray, valid: np.ndarray, parents: np.ndarray,
             lengths: np.ndarray, tree: _Tree | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Root-outward retargeting of (T, J, 3) onto ``lengths``; directions kept exactly.

    Every bone's new vector ``L · unit(child − parent)`` is computed at once; each joint is its
    root plus the sum of the new bone vectors along its chain (one matrix product).
    """
    tr = tree if tree is not None else _Tree(parents, lengths)
    d = positions - positions[:, tr.parent]
    n = np.sqrt(np.einsum("tjk,tjk->tj", d, d))
    if tr.all_finite and valid.all() and (n[:, tr.has_parent] > 0).all():     # the common case, fewer steps
        n[:, tr.roots] = 1.0
        v = d * (tr.bone_len / n)[..., None]
        return positions[:, tr.root] + np.einsum("cb,tbk->tck", tr.path, v), valid.copy()
    bone = valid & valid[:, tr.parent] & (n > 0) & np.isfinite(tr.bone_len) & tr.has_parent
    good = bone | (valid & ~tr.has_parent)
    scale = np.where(bone, tr.bone_len / np.where(bone, n, 1.0), 0.0)
    v = np.where(bone[..., None], d, 0.0) * scale[..., None]
    out = np.where(valid[:, tr.root, None], positions[:, tr.root], 0.0) + np.einsum("cb,tbk->tck", tr.path, v)
    ok = (np.einsum("cb,tb->tc", tr.path, (~good).astype(np.float64)) == 0.0) & valid[:, tr.root]
    out[~ok] = np.nan
    return out, ok


#: The bones whose summed length is a body's size for scaling its path: thigh and shank per side.
LEG_BONES: tuple[tuple[str, str, str], ...] = (("r_hip", "r_knee", "r_ankle"), ("l_hip", "l_knee", "l_ankle"))


def leg_chains(joints: Sequence[str]) -> np.ndarray:
    """(sides, 3) indices (hip, knee, ankle) into ``joints`` of the legs it has (maybe none)."""
    return np.array([[joints.index(n) for n in chain] for chain in LEG_BONES
                     if all(n in joints for n in chain)], dtype=np.int64).reshape(-1, 3)


def leg_length(positions: np.ndarray, valid: np.ndarray, chains: np.ndarray) -> np.ndarray:
    """Leg length (hip → knee → ankle, mean of the sides seen) of poses (..., J, 3), NaN where no
    leg is seen: the body-size measure by which a learner's path is scaled to the expert's
    (:mod:`coach_live.engine.placement`).  Leg length rather than height because it is what
    sets how far a body travels and how high its root is, and the joint centres give it in any
    pose, not only standing."""
    pos = np.asarray(positions, dtype=np.float64)
    total = np.zeros(pos.shape[:-2])
    sides = np.zeros(pos.shape[:-2])
    for hip, knee, ankle in chains:
        ok = valid[..., hip] & valid[..., knee] & valid[..., ankle]
        seg = (np.linalg.norm(pos[..., knee, :] - pos[..., hip, :], axis=-1)
               + np.linalg.norm(pos[..., ankle, :] - pos[..., knee, :], axis=-1))
        ok &= np.isfinite(seg)
        total += np.where(ok, seg, 0.0)
        sides += ok
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(sides > 0, total / np.maximum(sides, 1), np.nan)


@kernel
def leg_length_one(pos: np.ndarray, valid: np.ndarray, chains: np.ndarray) -> float:
    """:func:`leg_length` of one pose (J, 3) in one compiled call (the normaliser's every frame)."""
    total, sides = 0.0, 0
    for s in range(chains.shape[0]):
        h, k, a = chains[s, 0], chains[s, 1], chains[s, 2]
        if not (valid[h] and valid[k] and valid[a]):
            continue
        seg = (math.sqrt((pos[k, 0] - pos[h, 0]) ** 2 + (pos[k, 1] - pos[h, 1]) ** 2 + (pos[k, 2] - pos[h, 2]) ** 2)
               + math.sqrt((pos[a, 0] - pos[k, 0]) ** 2 + (pos[a, 1] - pos[k, 1]) ** 2 + (pos[a, 2] - pos[k, 2]) ** 2))
        if np.isfinite(seg):
            total += seg
            sides += 1
    return total / sides if sides else math.nan


def _root_relative_torso(positions: np.ndarray, valid: np.ndarray, root: int,
                         torso: np.ndarray) -> np.ndarray:
    """(T, J, 3) root-relative positions of torso joints, NaN where unusable."""
    rel = np.full_like(positions, np.nan)
    use = valid & torso[None, :] & valid[:, root:root + 1]
    use[:, root] = False
    rel[use] = (positions - positions[:, root:root + 1])[use]
    return rel


def _yaw(template: np.ndarray, rel: np.ndarray) -> np.ndarray:
    """Yaw angles (T,) rotating ``rel`` (T, J, 3) onto ``template`` (J, 3): 2-D Kabsch on (x, z)."""
    both = np.isfinite(template[None, :, 0]) & np.isfinite(rel[..., 0])
    xe = np.where(both, template[None, :, 0], 0.0)
    ze = np.where(both, template[None, :, 2], 0.0)
    xl = np.where(both, rel[..., 0], 0.0)
    zl = np.where(both, rel[..., 2], 0.0)
    a = np.sum(xe * xl + ze * zl, axis=1)
    b = np.sum(xe * zl - ze * xl, axis=1)
    return np.arctan2(b, a)


def yaw_matrix(theta: float) -> np.ndarray:
    """Rotation by ``theta`` about +Y (right-handed): (3, 3)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _window_mean(x: np.ndarray) -> np.ndarray:
    """Mean over axis 0 of the finite entries (NaN where none)."""
    fin = np.isfinite(x)
    n = fin.sum(axis=0)
    s = np.where(fin, x, 0.0).sum(axis=0)
    return np.where(n > 0, s / np.maximum(n, 1), np.nan)


def _torso_mask(joints: tuple[str, ...]) -> np.ndarray:
    return np.array([j in TORSO_JOINTS for j in joints], dtype=bool)


def _root_index(parents: np.ndarray) -> int:
    return int(np.flatnonzero(parents < 0)[0])


def _window_count(times: np.ndarray, calibration_s: float) -> int:
    """Frames in the calibration window ``[t0, t0 + calibration_s)``, at least one."""
    if len(times) == 0:
        return 0
    return max(1, int(np.count_nonzero(times - times[0] < calibration_s)))


# -- the expert side ---------------------------------------------------------------------------

def expert_reference(expert: Motion, joints: Sequence[str] | None = None,
                     calibration_s: float = 0.5) -> ExpertReference:
    """The expert's bone lengths (medians over its whole motion) and calibration-window torso pose.

    ``joints`` restricts the reference to a comparison's joint set (default: all the expert's).
    The torso pose is taken after retargeting the expert onto its own lengths, which is what a
    learner is compared against.
    """
    m = expert.select(joints if joints is not None else expert.joints)
    sk = Skeleton(m.joints)
    parents = sk.parent_indices()
    lengths = _median_lengths(m.positions, m.valid, parents)
    n = _window_count(m.times, calibration_s)
    pos, ok = retarget(m.positions[:n], m.valid[:n], parents, lengths)
    root = _root_index(parents)
    rel = _root_relative_torso(pos, ok, root, _torso_mask(m.joints))
    return ExpertReference(joints=m.joints, parents=parents, lengths=lengths,
                           torso_template=_window_mean(rel),
                           root_position=_window_mean(np.where(ok[:, root:root + 1], pos[:, root], np.nan)),
                           calibration_s=float(calibration_s))


# -- the learner side --------------------------------------------------------------------------

@kernel
def _retarget_place(pos: np.ndarray, valid: np.ndarray, parent: np.ndarray, order: np.ndarray,
                    bone_len: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
                    out: np.ndarray, ok: np.ndarray) -> bool:
    """One frame retargeted root-outward onto ``bone_len`` and placed (rotation, translation)
    into ``out``, with :func:`retarget`'s validity into ``ok``: a joint is placed when it, its
    ancestors and its root are valid (an occluded joint takes its subtree with it, NaN in
    ``out``).  False (``out`` and ``ok`` undefined) for the cases :func:`retarget` handles in
    full: a valid joint not finite, a zero bone between two valid joints."""
    j = pos.shape[0]
    shaped = np.empty((j, 3))
    for c in order:
        ok[c] = False
        if not valid[c]:
            continue
        for k in range(3):
            if not np.isfinite(pos[c, k]):
                return False
        p = parent[c]
        if p == c:                                  # a root stays where it is
            for k in range(3):
                shaped[c, k] = pos[c, k]
            ok[c] = True
            continue
        if not valid[p]:                            # its parent occluded: no chain to the root
            continue
        d0, d1, d2 = pos[c, 0] - pos[p, 0], pos[c, 1] - pos[p, 1], pos[c, 2] - pos[p, 2]
        n = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if not n > 0 or not np.isfinite(n):
            return False
        if not ok[p]:                               # an ancestor further up occluded
            continue
        f = bone_len[c] / n
        shaped[c, 0] = shaped[p, 0] + d0 * f
        shaped[c, 1] = shaped[p, 1] + d1 * f
        shaped[c, 2] = shaped[p, 2] + d2 * f
        ok[c] = True
    for c in range(j):
        if not ok[c]:
            for r in range(3):
                out[c, r] = np.nan
            continue
        for r in range(3):
            out[c, r] = (shaped[c, 0] * rotation[r, 0] + shaped[c, 1] * rotation[r, 1]
                         + shaped[c, 2] * rotation[r, 2]) + translation[r]
    return True


@kernel
def normalize_one(pos: np.ndarray, valid: np.ndarray, parent: np.ndarray, order: np.ndarray,
                  bone_len: np.ndarray, rotation: np.ndarray, translation: np.ndarray, chains: np.ndarray,
                  out: np.ndarray, ok: np.ndarray) -> tuple[bool, float]:
    """:func:`_retarget_place` into ``out`` and ``ok`` and, when it succeeds, the raw pose's
    :func:`leg_length_one`: a stream's every frame in one compiled call.  (False, NaN) when
    the frame needs the full path (a valid joint not finite, a zero bone)."""
    if not _retarget_place(pos, valid, parent, order, bone_len, rotation, translation, out, ok):
        return False, math.nan
    return True, leg_length_one(pos, valid, chains)


_EYE, _ZERO = np.eye(3), np.zeros(3)
#: Joint lists whose order a normaliser remembers (a stream has one, a restarted driver another).
_MAX_ORDERS = 64


class _Kernel:
    """Calibrate on a window of frames, then apply to any frames (shared by stream and batch)."""

    def __init__(self, reference: ExpertReference, placement: str, retarget_bones: bool):
        if placement not in PLACEMENTS:
            raise ValueError(f"unknown placement {placement!r}; choose one of {', '.join(PLACEMENTS)}")
        self.ref = reference
        self.placement = placement
        self.retarget_bones = retarget_bones
        self.root = _root_index(reference.parents)
        self.torso = _torso_mask(reference.joints)
        self.tree = _Tree(reference.parents, reference.lengths)
        #: a complete frame is retargeted and placed in one compiled call (:meth:`apply_one`)
        self.compiled = placement in ("once", "repetition") and retarget_bones and self.tree.all_finite

    def rigid(self, cal: Calibration) -> tuple[np.ndarray, np.ndarray]:
        """The rotation and translation applied after retargeting: the calibration's when it is
        applied here ("once"), else none."""
        return (cal.rotation, cal.translation) if cal.applied else (_EYE, _ZERO)

    def _shape(self, pos: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.retarget_bones:
            return retarget(pos, valid, self.ref.parents, self.ref.lengths, self.tree)
        return np.where(valid[..., None], pos, np.nan), valid.copy()

    def calibrate(self, pos: np.ndarray, valid: np.ndarray) -> Calibration:
        lengths = _median_lengths(pos, valid, self.ref.parents)
        rotation, translation = np.eye(3), np.zeros(3)
        if self.placement in ("once", "repetition"):
            shaped, ok = self._shape(pos, valid)
            rel = _root_relative_torso(shaped, ok, self.root, self.torso)
            theta = float(_yaw(self.ref.torso_template, _window_mean(rel)[None])[0])
            rotation = yaw_matrix(theta)
            root_mean = _window_mean(np.where(ok[:, self.root:self.root + 1], shaped[:, self.root], np.nan))
            if np.all(np.isfinite(root_mean)) and np.all(np.isfinite(self.ref.root_position)):
                translation = self.ref.root_position - rotation @ root_mean
        return Calibration(joints=self.ref.joints, lengths=lengths, rotation=rotation, translation=translation,
                           applied=self.placement == "once")

    def apply_one(self, cal: Calibration, pos: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``apply`` on one frame (J, 3), (J,): the same numbers up to rounding, in one compiled
        call in the common case (placement once or repetition, every valid joint finite and
        every bone between valid joints non-zero), falling back to ``apply`` off it."""
        tr = self.tree
        if self.compiled:
            out, ok = np.empty_like(pos), np.empty(len(valid), dtype=bool)
            if _retarget_place(pos, valid, tr.parent, tr.order, tr.bone_len, *self.rigid(cal), out, ok):
                return out, ok
        out, ok = self.apply(cal, pos[None], valid[None])
        return out[0], ok[0]

    def apply(self, cal: Calibration, pos: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        shaped, ok = self._shape(pos, valid)
        if self.placement == "once":
            out = shaped @ cal.rotation.T + cal.translation
        elif self.placement == "per_frame":
            rel = _root_relative_torso(shaped, ok, self.root, self.torso)
            theta = _yaw(self.ref.torso_template, rel)
            c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
            r = self.root
            local = shaped - shaped[:, r:r + 1]
            out = np.empty_like(shaped)
            out[..., 0] = c * local[..., 0] + s * local[..., 2]
            out[..., 1] = local[..., 1]
            out[..., 2] = -s * local[..., 0] + c * local[..., 2]
            out = out + self.ref.root_position
            ok = ok & ok[:, r:r + 1]                 # nothing is placed without its root
        else:
            out = shaped
        out = np.where(ok[..., None], out, np.nan)
        return out, ok


class Normalizer(Stage):
    """Per-frame normalisation of a learner stream onto an :class:`ExpertReference`.

    ``update(frame)`` returns ``[]`` while the calibration window (the first ``calibration_s``
    seconds of ``frame.time_s``) is being collected; the first frame past it calibrates, then
    the buffered frames and that frame come out normalised; afterwards one frame out per frame
    in.  Output frames carry exactly ``reference.joints``; a joint missing from an input frame
    is invalid.  ``calibration`` holds what was learned (None until calibrated).  ``sizes``
    holds the :func:`leg_length` of the raw (not retargeted) frames the last ``update`` or
    ``finish`` returned, in the same order: the learner's body size, which retargeting removes.
    """

    def __init__(self, reference: ExpertReference, *, calibration_s: float = 0.5,
                 placement: str = "once", retarget: bool = True):
        self.reference = reference
        self.calibration_s = float(calibration_s)
        self.placement = placement
        self.retarget = retarget
        self._kernel = _Kernel(reference, placement, retarget)
        self._index_cache: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray]] = {}
        self._same: object = None          # the last joints tuple seen equal to the reference's
        self._legs = leg_chains(reference.joints)
        self._pose_shape = (len(reference.joints), 3)
        self._bound: tuple | None = None     # normalize_one's arguments ...
        self._bound_to: Calibration | None = None   # ... for this calibration (see _bind)
        self.sizes: list[float] = []
        self.reset()

    def reset(self) -> None:
        self.calibration: Calibration | None = None
        self._buffer: list[tuple[Frame, np.ndarray, np.ndarray]] = []
        self._t0: float | None = None

    def _in_order(self, joints: object) -> bool:
        """Are ``joints`` the reference's, in its order (remembered: the same tuple comes again)?"""
        if joints is self._same or (isinstance(joints, tuple) and joints == self.reference.joints):
            self._same = joints
            return True
        return False

    def _order(self, joints: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """(index, present): where each reference joint is in ``joints`` (0 where absent) and
        whether it is there, remembered per joint list."""
        key = joints if type(joints) is tuple else tuple(joints)
        found = self._index_cache.get(key)
        if found is None:
            lookup = {j: i for i, j in enumerate(key)}
            idx = np.array([lookup.get(j, -1) for j in self.reference.joints], dtype=np.int64)
            found = (np.where(idx < 0, 0, idx), idx >= 0)
            if len(self._index_cache) < _MAX_ORDERS:      # bounded: a stream renaming its joints cannot grow it
                self._index_cache[key] = found
        return found

    def _gather(self, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        """The frame's positions/valid in the reference's joint order (missing joints invalid)."""
        if self._in_order(frame.joints):                 # no gather needed
            pos = np.array(frame.positions, dtype=np.float64)
            if math.isfinite(pos.sum()):                 # all finite (an overflow only takes the long way)
                return pos, np.array(frame.valid, dtype=bool)
            return pos, np.asarray(frame.valid, dtype=bool) & np.all(np.isfinite(pos), axis=1)
        idx, present = self._order(frame.joints)
        pos = np.asarray(frame.positions, dtype=np.float64)[idx]
        valid = np.asarray(frame.valid, dtype=bool)[idx] & present & np.all(np.isfinite(pos), axis=1)
        return pos, valid

    def _emit(self, frame: Frame, pos: np.ndarray, valid: np.ndarray) -> Frame:
        self.sizes.append(leg_length_one(pos, valid, self._legs))
        out, ok = self._kernel.apply_one(self.calibration, pos, valid)
        est = None if frame.estimated is None else self._estimated(frame)
        return Frame(frame.performer_id, frame.seq, frame.time_s, frame.capture_ns, self.reference.joints,
                     out, ok, frame.source, est)

    def _emit_complete(self, frame: Frame, args: tuple) -> Frame | None:
        """:meth:`_emit` of a calibrated stream's usual frame in one compiled call (``args`` from
        :meth:`compiled_args`); None when :func:`normalize_one` refuses it, and it takes the full
        path (the same numbers)."""
        out, ok = np.empty(self._pose_shape), np.empty(self._pose_shape[0], dtype=bool)
        done, size = normalize_one(*args, out, ok)
        if not done:
            return None
        self.sizes = [size]
        est = None if frame.estimated is None else self._estimated(frame)
        return Frame(frame.performer_id, frame.seq, frame.time_s, frame.capture_ns, self.reference.joints,
                     out, ok, frame.source, est)

    def compiled_args(self, frame: Frame) -> tuple | None:
        """:func:`normalize_one`'s arguments but its outputs, ``(positions, valid, *constants)``,
        for a frame of a calibrated stream (and a placement that :attr:`_Kernel.compiled`
        covers), occluded joints or not, its joints in the reference's order or gathered into
        it (a joint the frame lacks is invalid, one the reference lacks is left out); None for
        any other frame, which takes the full path (:meth:`normalised`).  ``normalize_one`` may
        still refuse the frame (a valid joint not finite, a zero bone): the full path then gives
        the same numbers.  Public for a caller that runs ``normalize_one`` inside its own
        compiled call (the comparator's input step)."""
        if self.calibration is None:
            return None
        if self.calibration is not self._bound_to:
            self._bind(self.calibration)
        args = self._bound
        if args is None:
            return None
        pos = np.asarray(frame.positions, dtype=np.float64)
        valid = np.asarray(frame.valid, dtype=bool)
        joints = frame.joints
        if joints is self._same or self._in_order(joints):
            shape = self._pose_shape
            if pos.shape != shape or valid.shape != shape[:1]:
                return None
            return (pos, valid, *args)
        n = len(joints)
        if pos.shape != (n, 3) or valid.shape != (n,):
            return None
        idx, present = self._order(joints)
        return (pos[idx], valid[idx] & present, *args)

    def _bind(self, cal: Calibration) -> None:
        """The constant arguments of :func:`normalize_one` under calibration ``cal`` (None when
        the placement takes the full path), bound once per calibration."""
        kern = self._kernel
        tr = kern.tree
        self._bound = (tr.parent, tr.order, tr.bone_len, *kern.rigid(cal), self._legs) if kern.compiled else None
        self._bound_to = cal

    def _estimated(self, frame: Frame) -> np.ndarray:
        """The frame's ``estimated`` flags in the reference's joint order (missing joints: not estimated)."""
        if self._in_order(frame.joints):
            return np.array(frame.estimated, dtype=bool)
        idx, present = self._order(frame.joints)
        return np.asarray(frame.estimated, dtype=bool)[idx] & present

    def _calibrate_and_release(self) -> list[Frame]:
        pos = np.array([p for _, p, _ in self._buffer])
        valid = np.array([v for _, _, v in self._buffer])
        self.calibration = self._kernel.calibrate(pos, valid)
        out = [self._emit(f, p, v) for f, p, v in self._buffer]
        self._buffer = []
        return out

    def update(self, frame: Frame) -> list[Frame]:
        return self.normalised(frame, self.compiled_args(frame))

    def normalised(self, frame: Frame, args: tuple | None) -> list[Frame]:
        """:meth:`update` for a caller that already has the frame's :meth:`compiled_args`
        (``args``, None when refused): the compiled call when they cover the frame, else the
        calibration window, or the frame gathered and normalised in full."""
        if args is not None:
            out = self._emit_complete(frame, args)
            if out is not None:
                return [out]
        self.sizes = []
        pos, valid = self._gather(frame)
        if self.calibration is not None:
            return [self._emit(frame, pos, valid)]
        if self._t0 is None:
            self._t0 = float(frame.time_s)
        if self._buffer and float(frame.time_s) - self._t0 >= self.calibration_s:
            out = self._calibrate_and_release()
            return out + [self._emit(frame, pos, valid)]
        self._buffer.append((frame, pos, valid))
        if self.calibration_s <= 0.0:          # the window is the first frame alone
            return self._calibrate_and_release()
        return []

    def finish(self) -> list[Frame]:
        self.sizes = []
        if self.calibration is None and self._buffer:
            return self._calibrate_and_release()
        return []

    def batch(self, items: list) -> list[Frame]:
        if not items:
            return []
        gathered = [self._gather(f) for f in items]
        pos = np.array([g[0] for g in gathered])
        valid = np.array([g[1] for g in gathered])
        times = np.array([float(f.time_s) for f in items])
        n = _window_count(times, self.calibration_s)
        cal = self._kernel.calibrate(pos[:n], valid[:n])
        out, ok = self._kernel.apply(cal, pos, valid)
        res = []
        for k, f in enumerate(items):
            est = None if f.estimated is None else self._estimated(f)
            res.append(replace(f, joints=self.reference.joints, positions=out[k], valid=ok[k], estimated=est))
        return res

    @classmethod
    def _unit_test_params(cls) -> list[dict]:
        ref = expert_reference(_demo_motion(np.random.default_rng(7), 80, 0.0), calibration_s=0.2)
        return [{"reference": ref, "calibration_s": 0.2},
                {"reference": ref, "calibration_s": 0.1, "placement": "per_frame"},
                {"reference": ref, "calibration_s": 0.3, "placement": "none", "retarget": False}]

    @classmethod
    def _conformance_inputs(cls, params: dict, n: int, rng: np.random.Generator) -> list:
        m = _demo_motion(rng, n, 0.4)
        m.valid[rng.uniform(size=m.valid.shape) < 0.03] = False
        m.positions[~m.valid] = np.nan
        return list(m.frames())


def _demo_motion(rng: np.random.Generator, n: int, yaw: float) -> Motion:
    """A small synthetic full-skeleton motion (for the conformance suite's inputs)."""
    sk = Skeleton()
    parents = sk.parent_indices()
    offsets = rng.normal(0.0, 0.15, (len(sk), 3))
    t = np.arange(n) / 100.0
    pos = np.zeros((n, len(sk), 3))
    pos[:, 0] = np.array([0.1, 1.3, -0.2]) + 0.05 * np.sin(t)[:, None]
    for c, p in enumerate(parents):
        if p >= 0:
            wiggle = 0.05 * np.sin(2.0 * t[:, None] + rng.uniform(0, 6, 3))
            pos[:, c] = pos[:, p] + offsets[c] + wiggle
    pos = pos @ yaw_matrix(yaw).T
    return Motion(times=t, positions=pos, valid=np.ones((n, len(sk)), bool), joints=sk.joints, rate_hz=100.0)


def normalize_motion(learner: Motion, expert: Motion, *, calibration_s: float = 0.5,
                     placement: str = "once", retarget: bool = True) -> Motion:
    """A whole learner motion normalised onto ``expert`` (joints: those both carry).

    Same numbers (to rounding) as streaming ``learner.frames()`` through a :class:`Normalizer`.
    ``normalize_motion(expert, expert)`` gives the expert's own canonical skeleton.
    """
    joints = Skeleton(learner.joints).intersection(Skeleton(expert.joints)).joints
    ref = expert_reference(expert, joints, calibration_s)
    m = learner.select(joints)
    kernel = _Kernel(ref, placement, retarget)
    valid = m.valid & np.all(np.isfinite(m.positions), axis=2)
    n = _window_count(m.times, calibration_s)
    cal = kernel.calibrate(m.positions[:n], valid[:n])
    pos, ok = kernel.apply(cal, m.positions, valid)
    meta = dict(m.meta)
    meta["normalized"] = {"placement": placement, "retarget": retarget, "calibration_s": calibration_s,
                          "rotation": cal.rotation.tolist(), "translation": cal.translation.tolist(),
                          "lengths": cal.lengths.tolist()}
    return replace(m, positions=pos, valid=ok, meta=meta)
