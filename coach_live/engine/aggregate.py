"""Spatial differences and their aggregation into arrows.

Per joint the difference is expert(aligned frame) − learner (eq. 4.7 of the source design): the
direction the learner should move, in metres.  Arrows are weighted averages over the groups of
:meth:`Skeleton.groups` at the chosen level (joint → segment → limb, e.g. elbow + wrist →
forearm), drawn from the averaged learner position along the averaged difference.  An arrow is
visible when it is at least the sensitivity long and its group has an enabled joint; disabled
joints drop out of the averages.  Level, sensitivity, weights and enabled joints can all change
while the stream runs.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from ..jit import kernel
from ..model import ArrowSet, Skeleton
from ..stage import Stage


@kernel
def _group_arrows(matrix: np.ndarray, identity: bool, live: np.ndarray, sensitivity_m: float,
                  learner: np.ndarray, diff: np.ndarray, origin: np.ndarray, vector: np.ndarray,
                  length: np.ndarray, visible: np.ndarray) -> None:
    """Group averages (``matrix`` rows, or the joints themselves at joint level with every joint
    enabled) of the learner positions and differences, their lengths and visibility; a
    non-finite joint adds nothing.  A zero threshold still hides zero-length arrows."""
    g_n, j_n = matrix.shape
    for g in range(g_n):
        for k in range(3):
            if identity:
                o, v = learner[g, k], diff[g, k]
                o = o if np.isfinite(o) else 0.0
                v = v if np.isfinite(v) else 0.0
            else:
                o = v = 0.0
                for j in range(j_n):
                    w = matrix[g, j]
                    if w != 0.0:
                        if np.isfinite(learner[j, k]):
                            o += w * learner[j, k]
                        if np.isfinite(diff[j, k]):
                            v += w * diff[j, k]
            origin[g, k], vector[g, k] = o, v
        n = math.sqrt(vector[g, 0] * vector[g, 0] + vector[g, 1] * vector[g, 1] + vector[g, 2] * vector[g, 2])
        length[g] = n
        visible[g] = live[g] and n >= sensitivity_m and n > 0.0


class Aggregator(Stage):
    """``update((learner (J,3), diff (J,3)))`` → ``[ArrowSet]``, one arrow per group."""

    def __init__(self, joints: Sequence[str], *, level: str = "joint", sensitivity_m: float = 0.03,
                 enabled: Mapping[str, bool] | None = None,
                 weights: Mapping[str, float] | None = None) -> None:
        self.skeleton = Skeleton(tuple(joints))
        if self.skeleton.joints != tuple(joints):
            raise ValueError("joints must be in canonical order (coach_live.model.JOINTS)")
        self.joints = self.skeleton.joints
        self._init = (level, float(sensitivity_m), dict(enabled or {}), dict(weights or {}))
        self.reset()

    def reset(self) -> None:
        level, sens, enabled, weights = self._init
        self.sensitivity_m = sens
        self.enabled = np.array([bool(enabled.get(j, True)) for j in self.joints])
        self.weights = np.array([float(weights.get(j, 1.0)) for j in self.joints])
        self.set_level(level)

    # --- run-time controls ---------------------------------------------------------------
    def set_level(self, level: str) -> None:
        self.groups = self.skeleton.groups(level)     # raises ValueError naming the levels
        self.level = level
        self._rebuild()

    def set_sensitivity(self, metres: float) -> None:
        if not metres >= 0:
            raise ValueError(f"sensitivity must be zero or more metres, got {metres!r}")
        self.sensitivity_m = float(metres)

    def set_joint_enabled(self, name: str, enabled: bool) -> None:
        if name not in self.joints:
            raise ValueError(f"unknown joint {name!r}; this comparison has {', '.join(self.joints)}")
        self.enabled[self.joints.index(name)] = bool(enabled)
        self._rebuild()

    def _rebuild(self) -> None:
        """Averaging matrix (G, J): each row the group's normalised weights over enabled joints
        (all members when none is enabled, so a hidden arrow still has a place)."""
        names = list(self.groups)
        mat = np.zeros((len(names), len(self.joints)))
        live = np.zeros(len(names), dtype=bool)
        for g, name in enumerate(names):
            idx = [self.joints.index(j) for j in self.groups[name]]
            on = [i for i in idx if self.enabled[i]]
            live[g] = bool(on)
            use = on or idx
            w = self.weights[use]
            mat[g, use] = w / w.sum() if w.sum() > 0 else 1.0 / len(use)
        self.names, self.matrix, self.live = names, mat, live
        self._identity = mat.shape[0] == mat.shape[1] and bool((mat == np.eye(len(mat))).all())

    # --- stream ----------------------------------------------------------------------------
    def arrays(self, learner: np.ndarray, diff: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(origins (G,3), vectors (G,3), visible (G,), lengths (G,)) without building Arrow objects.
        Joints not measured this frame (NaN) count as no difference at the learner's origin."""
        g = len(self.names)
        origin, vector = np.empty((g, 3)), np.empty((g, 3))
        length, visible = np.empty(g), np.empty(g, dtype=bool)
        _group_arrows(self.matrix, self._identity, self.live, self.sensitivity_m,
                      learner, diff, origin, vector, length, visible)
        return origin, vector, visible, length

    def update(self, item: tuple[np.ndarray, np.ndarray]) -> list[ArrowSet]:
        origin, vector, visible, _ = self.arrays(*item)
        return [ArrowSet(self.names, origin, vector, visible)]

    def batch(self, items: list) -> list[ArrowSet]:
        """The independent reference: every frame at once as one matrix product per quantity
        (numpy), non-finite coordinates counted as 0 as the kernel leaves them out."""
        if not items:
            return []
        zero = dict(nan=0.0, posinf=0.0, neginf=0.0)
        learner = np.nan_to_num(np.array([x for x, _ in items], dtype=np.float64), **zero)   # (T, J, 3)
        diff = np.nan_to_num(np.array([d for _, d in items], dtype=np.float64), **zero)
        origin = np.einsum("gj,tjk->tgk", self.matrix, learner)
        vector = np.einsum("gj,tjk->tgk", self.matrix, diff)
        length = np.linalg.norm(vector, axis=2)
        visible = self.live & (length >= self.sensitivity_m) & (length > 0.0)
        return [ArrowSet(self.names, origin[t], vector[t], visible[t]) for t in range(len(items))]

    @classmethod
    def _unit_test_params(cls) -> list[dict]:
        from ..model import JOINTS
        return [dict(joints=JOINTS, level="limb", sensitivity_m=0.05),
                dict(joints=JOINTS[:6], level="segment", enabled={"r_elbow": False})]

    @classmethod
    def _conformance_inputs(cls, params: dict, n: int, rng: np.random.Generator) -> list:
        j = len(params["joints"])
        items = [(rng.normal(size=(j, 3)), rng.normal(scale=0.05, size=(j, 3))) for _ in range(n)]
        for k in range(0, n, 7):                       # now and then a joint not measured
            items[k][k % 2][k % j, k % 3] = np.nan
        return items

