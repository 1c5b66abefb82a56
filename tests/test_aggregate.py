"""Aggregation of per-joint differences into arrows: weighted group averages, sensitivity, enabled joints."""

from __future__ import annotations

import numpy as np
import pytest

from coach_live.engine.aggregate import Aggregator
from coach_live.engine.directive import Directive
from coach_live.model import JOINTS, Skeleton


def _data(seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(len(JOINTS), 3)), rng.normal(scale=0.05, size=(len(JOINTS), 3))


def test_joint_level_is_the_identity():
    learner, diff = _data()
    arrows = Aggregator(JOINTS, sensitivity_m=0.0).update((learner, diff))[0]
    assert [a.name for a in arrows] == list(JOINTS)
    for i, a in enumerate(arrows):
        assert np.allclose(a.origin, learner[i]) and np.allclose(a.vector, diff[i])


@pytest.mark.parametrize("level", ["segment", "limb"])
def test_groups_are_weighted_averages(level):
    learner, diff = _data(1)
    weights = {"r_wrist": 3.0, "r_hip": 2.0}
    arrows = Aggregator(JOINTS, level=level, sensitivity_m=0.0, weights=weights).update((learner, diff))[0]
    groups = Skeleton(JOINTS).groups(level)
    assert [a.name for a in arrows] == list(groups)
    for a in arrows:
        idx = [JOINTS.index(j) for j in groups[a.name]]
        w = np.array([weights.get(JOINTS[i], 1.0) for i in idx])
        assert np.allclose(a.vector, (w[:, None] * diff[idx]).sum(0) / w.sum())
        assert np.allclose(a.origin, (w[:, None] * learner[idx]).sum(0) / w.sum())


def test_sensitivity_hides_short_arrows_and_can_change_while_running():
    learner = np.zeros((len(JOINTS), 3))
    diff = np.zeros((len(JOINTS), 3))
    diff[JOINTS.index("r_wrist")] = [0.0, 0.08, 0.0]
    diff[JOINTS.index("l_knee")] = [0.02, 0.0, 0.0]
    agg = Aggregator(JOINTS, sensitivity_m=0.03)
    vis = {a.name for a in agg.update((learner, diff))[0] if a.visible}
    assert vis == {"r_wrist"}
    agg.set_sensitivity(0.01)
    assert {a.name for a in agg.update((learner, diff))[0] if a.visible} == {"r_wrist", "l_knee"}
    agg.set_sensitivity(0.1)
    assert not any(a.visible for a in agg.update((learner, diff))[0])
    with pytest.raises(ValueError):
        agg.set_sensitivity(-1.0)


def test_disabled_joints_leave_the_average_and_hide_their_arrow():
    learner, diff = _data(2)
    agg = Aggregator(JOINTS, level="segment", sensitivity_m=0.0)
    agg.set_joint_enabled("r_elbow", False)
    arrows = {a.name: a for a in agg.update((learner, diff))[0]}
    assert np.allclose(arrows["r_forearm"].vector, diff[JOINTS.index("r_wrist")])   # elbow dropped
    agg.set_joint_enabled("r_wrist", False)
    arrows = {a.name: a for a in agg.update((learner, diff))[0]}
    assert not arrows["r_forearm"].visible and arrows["r_upper_arm"].visible
    agg.set_level("joint")
    assert not {a.name: a for a in agg.update((learner, diff))[0]}["r_elbow"].visible
    agg.reset()
    assert all(a.visible for a in agg.update((learner, diff))[0])


def test_the_directive_speaks_of_a_visible_arrow_only():
    learner, diff = _data(3)
    diff[JOINTS.index("head")] = [0.0, 0.5, 0.0]
    agg = Aggregator(JOINTS, sensitivity_m=0.0)
    directive = Directive(JOINTS)

    def said() -> str:
        origin, vector, visible, length = agg.arrays(learner, diff)
        return directive.say(0.0, learner, np.zeros_like(learner), agg.matrix, agg.names, vector, length,
                             visible, min_m=0.0)

    assert said().startswith("head: 50 cm higher")
    agg.set_joint_enabled("head", False)
    text = said()
    assert text and not text.startswith("head")
    agg.set_sensitivity(10.0)                    # nothing visible: nothing to say
    assert said() == ""


def test_subset_skeleton_drops_empty_groups():
    joints = tuple(j for j in JOINTS if j not in ("head", "r_hand", "l_hand"))
    names = [a.name for a in Aggregator(joints, level="limb").update(
        (np.zeros((len(joints), 3)), np.zeros((len(joints), 3))))[0]]
    assert "head" not in names and "r_arm" in names
