"""Directive text: the largest difference in the athlete's body frame (forward, left/right, up)."""

from __future__ import annotations

import numpy as np

from coach_live.engine.directive import BodyFrame, pretty_name
from coach_live.model import JOINTS


def _pose(yaw_deg: float) -> np.ndarray:
    """A standing pose facing +Z (left = +X), turned by ``yaw_deg`` about Y."""
    pose = np.zeros((len(JOINTS), 3))
    for side, x in (("l", 0.2), ("r", -0.2)):
        pose[JOINTS.index(f"{side}_shoulder")] = [x, 1.4, 0.0]
        pose[JOINTS.index(f"{side}_hip")] = [x * 0.6, 0.9, 0.0]
    a = np.radians(yaw_deg)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    return pose @ rot.T, rot


def test_body_axes_follow_the_athlete():
    for yaw in (0.0, 90.0, -135.0):
        pose, rot = _pose(yaw)
        axes = BodyFrame(JOINTS).axes(pose)
        assert np.allclose(axes[0], rot @ [0, 0, 1], atol=1e-12)      # forward
        assert np.allclose(axes[1], rot @ [1, 0, 0], atol=1e-12)      # left
        assert np.allclose(axes[2], [0, 1, 0])


def _say(name: str, pose: np.ndarray, vector: np.ndarray, min_m: float = 0.01) -> str:
    """The directive for one visible arrow ``vector`` of part ``name`` on ``pose``."""
    vectors = np.asarray(vector, dtype=np.float64)[None]
    return BodyFrame(JOINTS).largest([name], pose, vectors, np.linalg.norm(vectors, axis=1),
                                     np.ones(1, bool), min_m=min_m)


def test_text_in_body_frame_largest_first():
    for yaw in (0.0, 70.0, 180.0):
        pose, rot = _pose(yaw)
        vec = rot @ np.array([-0.03, 0.08, 0.0304])       # 3 cm right, 8 cm up, 3 cm forward
        text = _say("r_wrist", pose, vec)
        assert text == "right wrist: 8 cm higher, 3 cm forward, 3 cm to the right"


def test_small_components_left_out_and_nothing_says_nothing():
    pose, _ = _pose(0.0)
    assert _say("l_knee", pose, [0.004, -0.05, -0.02]) == "left knee: 5 cm lower, 2 cm back"
    assert _say("l_knee", pose, [0.004, -0.05, -0.02], min_m=0.03) == "left knee: 5 cm lower"
    assert _say("l_knee", pose, [0.001, 0.002, 0.0]) == ""


def test_names():
    assert pretty_name("r_upper_arm") == "right upper arm"
    assert pretty_name("torso") == "torso"
