"""Every optical file in the shared corpus loads with the right frame count and rate (README
tables) and plausible anatomy on the joints it carries; the files that cannot give joint
centres give the clear errors instead."""

from __future__ import annotations

import numpy as np
import pytest

from _formats_util import BONE_RANGES, bone_length, markers, median_pose, motion
from coach_live.errors import FormatError, MarkerSetError
from coach_live.model import Skeleton

# file, rate, frames, markers (README), marker set expected, joints that must be present
FILES = [
    ("opencap-subject4/DJ1.trc", 100, 269, 51, "opencap"),
    ("opencap-subject4/DJ2.trc", 100, 271, 51, "opencap"),
    ("opencap-subject4/DJ3.trc", 100, 256, 51, "opencap"),
    ("opencap-subject4/DJAsym1.trc", 100, 250, 51, "opencap"),
    ("opencap-subject4/DJAsym2.trc", 100, 242, 51, "opencap"),
    ("opencap-subject4/DJAsym3.trc", 100, 260, 51, "opencap"),
    ("opencap-subject4/squats1.trc", 100, 1346, 51, "opencap"),
    ("opencap-subject4/squatsAsym1.trc", 100, 1338, 51, "opencap"),
    ("hamner-subject04/run200.trc", 100, 237, 42, "hamner"),
    ("hamner-subject04/run300.trc", 100, 225, 42, "hamner"),
    ("hamner-subject04/run400.trc", 100, 209, 42, "hamner"),
    ("hamner-subject04/run500.trc", 100, 187, 41, "hamner"),
    ("sprinter-ja1/run0350cms.trc", 250, 836, 53, "sprinter"),
    ("sprinter-ja1/run0500cms.trc", 250, 569, 53, "sprinter"),
    ("sprinter-ja1/run0700cms.trc", 250, 413, 51, "sprinter"),
    ("sprinter-ja1/run0900cms.trc", 250, 323, 53, "sprinter"),
    ("sprinter-ja1/JA1Gait35.c3d", 250, 324, 53, "sprinter"),
    ("kineticstoolkit/racing_full.c3d", 69.99261474609375, 700, 46, "ktk_racing"),
    ("kineticstoolkit/sprintbasket.c3d", 120, 3678, 26, "ktk_sprintbasket"),
    ("golf-gears/C3D_TA_Driver.c3d", 360, 654, 38, "gears"),
    ("golf-gears/C3D_TA_Iron.c3d", 359, 657, 38, "gears"),
    ("cmu/cmu_02_05.c3d", 120, 1854, 41, "cmu41"),
    ("cmu/cmu_dribble_shoot_basketball.c3d", 120, 494, 41, "cmu41"),
    ("formats/Qualisys.c3d", 200, 340, 55, "qualisys_cast"),
    ("formats/C3DRotationExample.c3d", 85, 340, 21, "theia"),
    ("formats/sample34_Xsens_Basketball.c3d", 120, 774, 64, "xsens_mvn"),
]

ERROR_FILES = [
    # (file, rate, frames, markers, error class, text in the message)
    ("formats/Optotrak.c3d", 30, 29, 54, MarkerSetError, "unnamed"),
    ("kineticstoolkit/walkingOptiTrack.c3d", 160, 3361, 12, MarkerSetError, "no marker set uses these labels"),
]


@pytest.mark.parametrize("rel, rate, frames, n_markers, setname", FILES, ids=[f[0] for f in FILES])
def test_file_loads_with_plausible_anatomy(rel, rate, frames, n_markers, setname):
    d = markers(rel)
    assert d.n_frames == frames and len(d.labels) == n_markers
    assert d.rate_hz == pytest.approx(rate, rel=1e-12)
    assert np.allclose(np.diff(d.times), 1.0 / rate, rtol=1e-6)
    m = motion(rel)
    assert m.meta["markerset"] == setname
    assert m.n_frames == frames and m.rate_hz == pytest.approx(rate, rel=1e-12)
    assert m.positions.dtype == np.float64 and m.valid.mean() > 0.3  # sprintbasket: 39 % of samples missing
    Skeleton(m.joints)  # canonical subset of the joint model
    pose = median_pose(m)
    y = {j: p[1] for j, p in pose.items()}
    for s in ("r", "l"):
        if {f"{s}_hip", f"{s}_knee", f"{s}_ankle"} <= set(m.joints):
            assert y[f"{s}_hip"] > y[f"{s}_knee"] > y[f"{s}_ankle"], f"{s} knee not between hip and ankle"
        if {f"{s}_shoulder", f"{s}_hip"} <= set(m.joints):
            assert y[f"{s}_shoulder"] > y[f"{s}_hip"]
    if {"head", "pelvis"} <= set(y):  # upper-body-only files: a racing athlete lies flat, head low
        assert y["head"] > y["pelvis"] and y["head"] > y.get("chest", -np.inf)
    if {"chest", "pelvis"} <= set(y):
        assert y["chest"] > y["pelvis"]
    for (a, b), (lo, hi) in BONE_RANGES.items():
        if a in m.joints and b in m.joints:
            assert lo <= bone_length(m, a, b) <= hi, f"{a}-{b} length {bone_length(m, a, b):.3f} m"


@pytest.mark.parametrize("rel", [f[0] for f in FILES if f[4] not in ("ktk_racing", "ktk_sprintbasket")])
def test_right_side_is_on_the_right(rel):
    """A proper rotation to Y up: the right hip lies to the right of the walking direction."""
    m = motion(rel)
    fwd = np.nanmean(m.joint("r_toe") - m.joint("r_ankle") + m.joint("l_toe") - m.joint("l_ankle"), axis=0)
    right = np.cross(fwd, [0.0, 1.0, 0.0])
    assert np.dot(np.nanmean(m.joint("r_hip") - m.joint("l_hip"), axis=0), right) > 0


@pytest.mark.parametrize("rel, rate, frames, n_markers, err, text", ERROR_FILES, ids=[f[0] for f in ERROR_FILES])
def test_files_without_joint_centres_give_clear_errors(rel, rate, frames, n_markers, err, text):
    d = markers(rel)
    assert (d.n_frames, len(d.labels)) == (frames, n_markers) and d.rate_hz == rate
    with pytest.raises(err, match=text) as info:
        motion(rel)
    assert "\n" not in str(info.value)


def test_all_invalid_simi_file_has_no_usable_frames():
    with pytest.raises(FormatError, match="no usable frames") as info:
        markers("formats/sample16_golf.c3d")
    assert "\n" not in str(info.value) and "2877" in str(info.value)


def test_opencap_drop_jump_heights():
    """README oracle: heels start on the box at ~0.36 m and land at ~0.05 m."""
    m = motion("opencap-subject4/DJ1.trc")
    heel = m.joint("l_heel")[:, 1]
    assert heel[0] == pytest.approx(0.36, abs=0.03)
    assert np.nanmin(heel) == pytest.approx(0.05, abs=0.03)


def test_units_detected_per_file():
    assert motion("opencap-subject4/DJ1.trc").meta["units"] == "m"
    assert motion("hamner-subject04/run200.trc").meta["units"] == "mm"
    assert motion("golf-gears/C3D_TA_Driver.c3d").meta["units"] == "m"
    assert motion("cmu/cmu_02_05.c3d").meta["units"] == "mm"


def test_up_axis_detected():
    assert motion("cmu/cmu_02_05.c3d").meta["up"] == "+Z"
    assert motion("formats/Qualisys.c3d").meta["up"] == "+Z"  # file's Y_SCREEN says -Z: the pose wins
    assert motion("golf-gears/C3D_TA_Driver.c3d").meta["up"] == "+Y"
    assert motion("opencap-subject4/DJ1.trc").meta["up"] == "+Y"


def test_cmu_subject_stays_in_place():
    """README: the CMU 02_05 pelvis moves < 0.2 m."""
    pel = motion("cmu/cmu_02_05.c3d").joint("pelvis")
    horiz = pel[:, [0, 2]] - np.nanmean(pel[:, [0, 2]], axis=0)
    assert np.nanmax(np.linalg.norm(horiz, axis=1)) < 0.2


def test_theia_segments_nan_frames_invalid():
    """README: Theia's pelvis/leg segments are NaN in frames 0 and 336-339."""
    m = motion("formats/C3DRotationExample.c3d")
    hip = m.joints.index("r_hip")
    assert not m.valid[[0, 336, 337, 338, 339], hip].any() and m.valid[1:336, hip].all()


def test_squat_minima_match_readme():
    """README: squats1 has 5 repetitions with pelvis minima at t = 1.36, 3.93, 6.72, 9.39, 12.25 s."""
    from scipy.signal import find_peaks
    m = motion("opencap-subject4/squats1.trc")
    y = m.joint("pelvis")[:, 1]
    peaks, _ = find_peaks(-y, prominence=0.15)
    assert np.allclose(m.times[peaks], [1.36, 3.93, 6.72, 9.39, 12.25], atol=0.08)


@pytest.mark.parametrize("rel, speed", [("sprinter-ja1/run0350cms.trc", 3.53), ("sprinter-ja1/run0900cms.trc", 9.47),
                                        ("sprinter-ja1/JA1Gait35.c3d", 9.47)])
def test_sprinter_runs_along_plus_x(rel, speed):
    """README: net pelvis speed along +X (TRC) / +Y (C3D file axes, i.e. +X once Y is up)."""
    m = motion(rel)
    pel = m.joint("pelvis")
    ok = np.flatnonzero(m.valid[:, m.joints.index("pelvis")])
    v = (pel[ok[-1]] - pel[ok[0]]) / (m.times[ok[-1]] - m.times[ok[0]])
    assert v[0] == pytest.approx(speed, abs=0.15) and abs(v[2]) < 0.5
