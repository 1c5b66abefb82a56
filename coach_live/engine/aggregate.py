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

from typing import Mapping, Sequence

import numpy as np

from ..model import Arrow, Skeleton
from ..stage import Stage


_ONES3 = np.ones(3)          # sums the coordinates of (G, 3) squares in one product


class Aggregator(Stage):
    """``update((learner (J,3), diff (J,3)))`` → ``[list[Arrow]]``, one arrow per group."""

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
    def arrays(self, learner: np.ndarray, diff: np.ndarray, *,
               finite: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(origins (G,3), vectors (G,3), visible (G,), lengths (G,)) without building Arrow objects.
        NaN joints (not measured this frame) count as no difference at the learner's origin;
        ``finite=True`` says the caller knows both arrays are finite (skips the check)."""
        if not finite and not (np.isfinite(learner).all() and np.isfinite(diff).all()):
            learner, diff = np.nan_to_num(learner), np.nan_to_num(diff)
        if self._identity:                              # joint level, every joint enabled: no averaging
            origin, vector = learner.copy(), diff.copy()
        else:
            origin, vector = self.matrix @ learner, self.matrix @ diff
        length = vector * vector
        length = np.sqrt(length @ _ONES3)
        visible = length >= self.sensitivity_m
        visible &= self.live
        if not self.sensitivity_m > 0:                 # a zero threshold still hides zero-length arrows
            visible &= length > 0
        return origin, vector, visible, length

    def update(self, item: tuple[np.ndarray, np.ndarray]) -> list[list[Arrow]]:
        origin, vector, visible, _ = self.arrays(*item)
        return [[Arrow(n, o, v, s) for n, o, v, s in zip(self.names, origin, vector, visible.tolist())]]

    @classmethod
    def _unit_test_params(cls) -> list[dict]:
        from ..model import JOINTS
        return [dict(joints=JOINTS, level="limb", sensitivity_m=0.05),
                dict(joints=JOINTS[:6], level="segment", enabled={"r_elbow": False})]

    @classmethod
    def _conformance_inputs(cls, params: dict, n: int, rng: np.random.Generator) -> list:
        j = len(params["joints"])
        return [(rng.normal(size=(j, 3)), rng.normal(scale=0.05, size=(j, 3))) for _ in range(n)]


def largest(arrows: list[Arrow]) -> Arrow | None:
    """The longest visible arrow (the one the directive talks about), or None."""
    best, best_len = None, -1.0
    for a in arrows:
        if a.visible:
            n = float(np.dot(a.vector, a.vector))
            if n > best_len:
                best, best_len = a, n
    return best
