"""BVH forward kinematics against a pose worked out by hand, and BVH input errors."""

from __future__ import annotations

import numpy as np
import pytest

from coach_live.errors import FormatError
from coach_live.io import load_motion

BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT RightUpLeg
  {
    OFFSET -10 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT RightLeg
    {
      OFFSET 0 -45 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT RightFoot
      {
        OFFSET 0 -42 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        End Site
        {
          OFFSET 0 0 15
        }
      }
    }
  }
  JOINT Spine2
  {
    OFFSET 0 40 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Head
    {
      OFFSET 0 25 0
      CHANNELS 3 Zrotation Xrotation Yrotation
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.01
0 100 0 0 0 0  0 0 0  0 0 0  0 0 0  0 0 0  0 0 0
5 100 0 90 0 0  0 90 0  0 0 0  0 0 0  0 0 0  0 0 0
"""


def test_forward_kinematics_known_pose(tmp_path):
    p = tmp_path / "pose.bvh"
    p.write_text(BVH)
    m = load_motion(p)
    assert m.joints == ("chest", "head", "pelvis", "r_hip", "r_knee", "r_ankle", "r_toe")
    assert m.rate_hz == pytest.approx(100.0) and m.meta["units"] == "cm"
    f0 = dict(zip(m.joints, m.positions[0]))
    assert np.allclose(f0["pelvis"], [0, 1.0, 0]) and np.allclose(f0["r_hip"], [-0.1, 1.0, 0])
    assert np.allclose(f0["r_knee"], [-0.1, 0.55, 0]) and np.allclose(f0["r_ankle"], [-0.1, 0.13, 0])
    assert np.allclose(f0["r_toe"], [-0.1, 0.13, 0.15]) and np.allclose(f0["head"], [0, 1.65, 0])
    # Frame 1: root moved 5 cm along X and turned 90° about Z (X -> Y, Y -> -X); the hip flexed
    # 90° about its X axis, so the thigh (0,-45,0) turns to (0,0,-45) in the pelvis frame.
    f1 = dict(zip(m.joints, m.positions[1]))
    rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    hip = np.array([0.05, 1.0, 0]) + rz @ [-0.1, 0, 0]
    assert np.allclose(f1["r_hip"], hip)
    assert np.allclose(f1["r_knee"], hip + rz @ [0, 0, -0.45])
    assert np.allclose(f1["r_ankle"], hip + rz @ [0, 0, -0.87])
    # The toe's end-site offset (0,0,15) in the flexed thigh frame: Rx(90) turns it to (0,-15,0).
    assert np.allclose(f1["r_toe"], hip + rz @ [0, -0.15, -0.87])
    assert np.allclose(f1["head"], np.array([0.05, 1.0, 0]) + rz @ [0, 0.65, 0])


def test_truncated_bvh_is_a_clear_error(tmp_path):
    p = tmp_path / "cut.bvh"
    p.write_text(BVH[: BVH.index("5 100")])
    with pytest.raises(FormatError, match="truncated"):
        load_motion(p)
    q = tmp_path / "half.bvh"
    q.write_text(BVH[:200])
    with pytest.raises(FormatError, match="truncated"):
        load_motion(q)
