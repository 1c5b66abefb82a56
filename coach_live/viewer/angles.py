"""Joint angles for the readout: knee, hip and elbow flexion and trunk lean, learner and expert.

Flexion is 180° minus the angle at the joint between its two segments (0 = straight): the
knee between thigh (knee → hip) and shank (knee → ankle), the elbow between upper arm and
forearm, the hip between the trunk (hip → chest) and the thigh (hip → knee).  Trunk lean is
the angle of pelvis → chest from vertical.  Radians here (SI); the HUD writes degrees.  The
joint read out is the one the user selected (key ``A`` cycles through :data:`READOUT_ORDER`),
else the one the picture is about: the hip when the longest difference arrow is a hip's or a
thigh's, else, of the limb whose path is drawn, the knee of a leg, the elbow of an arm, the
trunk for the torso or head.
"""

from __future__ import annotations

import numpy as np

#: Readout name → (label, the three joints: proximal end, vertex, distal end).  ``trunk`` is
#: the lean of its first two joints (pelvis → chest) from vertical.
ANGLES: dict[str, tuple[str, tuple[str, ...]]] = {
    "r_knee": ("right knee", ("r_hip", "r_knee", "r_ankle")),
    "l_knee": ("left knee", ("l_hip", "l_knee", "l_ankle")),
    "r_elbow": ("right elbow", ("r_shoulder", "r_elbow", "r_wrist")),
    "l_elbow": ("left elbow", ("l_shoulder", "l_elbow", "l_wrist")),
    "r_hip": ("right hip", ("chest", "r_hip", "r_knee")),
    "l_hip": ("left hip", ("chest", "l_hip", "l_knee")),
    "trunk": ("trunk lean", ("pelvis", "chest")),
}
#: The limb (``model`` limb group) → the angle read out for it.
LIMB_ANGLE = {"r_leg": "r_knee", "l_leg": "l_knee", "r_arm": "r_elbow", "l_arm": "l_elbow",
              "torso": "trunk", "head": "trunk"}
#: An arrow's group at joint or segment level that the hip's angle reads (the hip moves the thigh).
GROUP_ANGLE = {"r_hip": "r_hip", "r_thigh": "r_hip", "l_hip": "l_hip", "l_thigh": "l_hip"}
#: What key ``A`` cycles through: "" (the joint the picture is about), then each readout.
READOUT_ORDER: tuple[str, ...] = ("", "r_knee", "l_knee", "r_hip", "l_hip", "r_elbow", "l_elbow", "trunk")


def angle(joints: tuple[str, ...], poses: np.ndarray, name: str) -> np.ndarray:
    """The angle ``name`` (radians) of ``poses`` ((J, 3) → scalar array, or (T, J, 3) → (T,));
    NaN where a joint is missing or invalid."""
    p = np.asarray(poses, dtype=np.float64)
    members = ANGLES[name][1]
    if any(m not in joints for m in members):
        return np.full(p.shape[:-2], np.nan)
    pts = [p[..., joints.index(m), :] for m in members]
    if name == "trunk":
        v = pts[1] - pts[0]
        cos = v[..., 1] / np.linalg.norm(v, axis=-1)
        return np.arccos(np.clip(cos, -1.0, 1.0))
    a, b = pts[0] - pts[1], pts[2] - pts[1]
    cos = np.einsum("...i,...i", a, b) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.pi - np.arccos(np.clip(cos, -1.0, 1.0))


def readout_for(limb: str | None, joints: tuple[str, ...], group: str = "", selected: str = "") -> str | None:
    """The angle read out: ``selected`` (an :data:`ANGLES` key, "" for none), else the one of
    the longest arrow's ``group`` (:data:`GROUP_ANGLE`), else ``limb``'s; None when there is
    none or its joints are missing."""
    for name in (selected, GROUP_ANGLE.get(group), LIMB_ANGLE.get(limb or "")):
        if name:
            return name if all(m in joints for m in ANGLES[name][1]) else None
    return None
