"""Real suit recordings to joint centres (``load_motion`` on a folder of MT Manager exports or Xsens
DOT CSVs, an orientation ``.sto``), checked against oracles computed from the raw sensor
orientations independently of the body model:

- the knee angle from the joint centres follows the rotation of the tibia sensor relative to the
  femur sensor, taken relative to the still pose (about 0° standing, 55-70° in each swing of the
  OpenSense MTw walk);
- left and right steps alternate; no segment flips (each knee flexes one way about the pelvis's
  right axis; hips above knees above ankles);
- the DOT recording, with 157 of LFemur's packets lost, gives a plausible lower body.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import shared_file
from coach_live.cli import main as cli_main
from coach_live.inertial.calibration import NoStillPeriodError
from coach_live.inertial.recording import load_imu_motion
from coach_live.inertial.rotations import quat_to_matrix
from coach_live.inertial.suit import Suit
from coach_live.io import load_motion
from coach_live.io.imu_files import align_tracks, read_imu_recording

MTW = "imu/opensense-xsens-mtw/IMUData/MT_012005D6_009-001_00B42279.txt"
DOT = "imu/xsens-dot/Pelvis_20210820_202113_836.csv"
STO = "imu/opensense-xsens-mtw/MT_012005D6_009-quaternions_RHJCSwinger.sto"


@pytest.fixture(scope="module")
def mtw():
    folder = shared_file(MTW).parent
    return folder, load_motion(folder)


@pytest.fixture(scope="module")
def dot():
    folder = shared_file(DOT).parent
    return folder, load_motion(folder)


def knee_from_joints(m, side: str) -> np.ndarray:
    """Knee flexion (degrees) from the joint centres: 180° minus the hip-knee-ankle angle."""
    hip, knee, ankle = (m.joint(f"{side}_{j}") for j in ("hip", "knee", "ankle"))
    a, b = hip - knee, ankle - knee
    c = np.einsum("ij,ij->i", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    return 180.0 - np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def knee_from_sensors(folder, side: str, still: slice) -> np.ndarray:
    """Rotation angle (degrees) of the shank sensor relative to the thigh sensor, taken relative
    to their mean relative orientation over the still period: the raw files' own knee angle."""
    aligned = align_tracks(read_imu_recording(folder))
    thigh, shank = (quat_to_matrix(aligned.quats[f"{side}_{s}"]) for s in ("thigh", "shank"))
    rel = np.transpose(thigh, (0, 2, 1)) @ shank
    u, _, vt = np.linalg.svd(rel[still].mean(axis=0))
    d = (u @ vt).T @ rel
    return np.degrees(np.arccos(np.clip((np.trace(d, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)))


def swing_peaks(angle: np.ndarray, above: float = 30.0) -> list[tuple[int, float]]:
    """(frame, peak) of every stretch where the knee flexes beyond ``above`` degrees."""
    peaks, start = [], None
    for k, bent in enumerate(np.append(angle > above, False)):
        if bent and start is None:
            start = k
        elif not bent and start is not None:
            peaks.append((start + int(np.argmax(angle[start:k])), float(angle[start:k].max())))
            start = None
    return peaks


def still_slice(m) -> slice:
    w = m.meta["calibration"]["still_window"]
    return slice(w["start_index"], w["end_index"] + 1)


# ----------------------------------------------------------------------------- OpenSense MTw walk

def test_mtw_calibrates_from_the_recording_not_from_a_mounting_rule(mtw):
    folder, m = mtw
    cal = m.meta["calibration"]
    assert m.n_frames == 2432 and m.rate_hz == 100.0 and m.valid.all()
    w = cal["still_window"]
    assert w["start_s"] == 0.0 and 2.0 <= w["end_s"] - w["start_s"] and w["end_s"] <= 5.0
    assert cal["phase"] == "final" and cal["heading_source"] == "movement"
    # this pelvis sensor's +x does not point to the performer's right: the old rule is far off
    pelvis_rule = load_imu_motion(folder, suit=Suit(heading="pelvis")).meta["calibration"]["heading_deg"]
    off = abs((cal["heading_deg"] - pelvis_rule + 180.0) % 360.0 - 180.0)
    assert off > 45.0, (cal["heading_deg"], pelvis_rule)


@pytest.mark.parametrize("side", ["r", "l"])
def test_mtw_knee_angle_follows_the_sensors(mtw, side, record_property):
    folder, m = mtw
    ours, theirs = knee_from_joints(m, side), knee_from_sensors(folder, side, still_slice(m))
    rms = float(np.sqrt(np.mean((ours - theirs) ** 2)))
    corr = float(np.corrcoef(ours, theirs)[0, 1])
    record_property(f"mtw_{side}_knee_rms_deg", float(rms))
    record_property(f"mtw_{side}_knee_corr", float(corr))
    print(f"MTw {side} knee: RMS {rms:.2f} deg, correlation {corr:.4f} against the sensors' relative rotation")
    assert rms < 7.0 and corr > 0.96
    assert np.abs(ours[still_slice(m)]).max() < 2.0                 # about 0° standing
    peaks = [p for _, p in swing_peaks(ours)]
    assert len(peaks) >= 10
    assert all(50.0 <= p <= 75.0 for p in peaks) and 55.0 <= float(np.median(peaks)) <= 70.0


def test_mtw_left_and_right_steps_alternate(mtw):
    _, m = mtw
    swings = sorted([(k, "r") for k, _ in swing_peaks(knee_from_joints(m, "r"))] +
                    [(k, "l") for k, _ in swing_peaks(knee_from_joints(m, "l"))])
    sides = [s for _, s in swings]
    assert len(sides) >= 20
    assert all(a != b for a, b in zip(sides, sides[1:])), sides


def test_mtw_no_segment_flips(mtw):
    """Each knee flexes one way about the pelvis's right axis, never bends backwards, and the
    legs hang below the hips in every frame (the walk turns around several times)."""
    _, m = mtw
    right = m.joint("r_hip") - m.joint("l_hip")
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    for side in "rl":
        hip, knee, ankle = (m.joint(f"{side}_{j}") for j in ("hip", "knee", "ankle"))
        thigh, shank = knee - hip, ankle - knee
        signed = np.degrees(np.arctan2(np.einsum("ij,ij->i", np.cross(thigh, shank), right),
                                       np.einsum("ij,ij->i", thigh, shank)))
        bent = np.abs(signed) > 20.0
        assert bent.sum() > 300 and (signed[bent] < 0).all()         # flexion is a negative turn about right
        assert signed.max() < 15.0                                    # no knee bent backwards
        assert ((hip[:, 1] > knee[:, 1]) & (knee[:, 1] > ankle[:, 1])).all()


# ----------------------------------------------------------------------------- Xsens DOT, lost packets

def test_dot_plausible_lower_body_despite_lost_packets(dot):
    folder, m = dot
    assert m.meta["gaps"]["LFemur"] == {"missing": 157, "gaps": 138, "bridged": 157, "left": 0}
    assert all(g["missing"] == 0 for sid, g in m.meta["gaps"].items() if sid != "LFemur")
    assert m.valid.all() and np.isfinite(m.positions).all() and m.rate_hz == pytest.approx(60.0)
    legs = ("hip", "knee", "ankle")
    for side in "rl":
        hip, knee, ankle = (m.joint(f"{side}_{j}") for j in legs)
        assert ((hip[:, 1] > knee[:, 1]) & (knee[:, 1] > ankle[:, 1])).all()
        ours = knee_from_joints(m, side)
        theirs = knee_from_sensors(folder, side, still_slice(m))
        assert np.sqrt(np.mean((ours - theirs) ** 2)) < 3.0
        assert ours.max() < 100.0 and np.abs(np.diff(ours)).max() < 10.0   # smooth across the bridged gaps
    speed = np.linalg.norm(np.diff(m.positions, axis=0), axis=2) * m.rate_hz
    assert speed.max() < 5.0                                          # m/s: no joint jumps


def test_dot_knees_that_disagree_keep_the_provisional_heading_and_say_why(dot):
    """The DOT legs' flexion axes point opposite ways (about 180° apart), so no heading can be
    read from them: the stage keeps the provisional one and its note says what to check."""
    _, m = dot
    cal = m.meta["calibration"]
    assert cal["phase"] == "provisional" and cal["heading_source"] == "pelvis"
    assert cal["evidence"]["knee_disagreement_deg"] > 150.0
    assert "apart" in cal["note"] and "mapped" in cal["note"]


# ----------------------------------------------------------------------------- OpenSim .sto

def test_sto_needs_a_still_period_and_reads_with_a_shorter_one(shared):
    path = shared(STO)
    with pytest.raises(NoStillPeriodError, match=r"longest stretch .* lasted 0\.\d\d s; stand still"):
        load_motion(path)
    m = load_imu_motion(path, suit=Suit(calibration_s=0.5))
    assert m.n_frames == 1401 and m.rate_hz == 100.0 and m.valid.all()
    assert sorted(m.meta["sensors"]) == ["l_foot", "l_shank", "l_thigh", "pelvis", "r_foot", "r_shank",
                                         "r_thigh", "trunk"]


# ----------------------------------------------------------------------------- the CLI

def test_inspect_and_convert_a_suit_folder(mtw, tmp_path, capsys):
    folder, m = mtw
    assert cli_main(["inspect", str(folder), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == "mtmanager" and info["frames"] == 2432
    assert info["suit"]["sensors"]["r_shank"] == "00B4227D" and info["suit"]["heading_source"] == "movement"
    assert info["suit"]["packets"]["00B4227D"] == {"missing": 0, "gaps": 0, "bridged": 0, "left": 0}
    out = tmp_path / "walk.csv"
    assert cli_main(["convert", str(folder), "-o", str(out)]) == 0
    back = load_motion(out)
    np.testing.assert_allclose(back.positions, m.positions, atol=1e-6)
    assert cli_main(["expert", "add", str(folder), "--name", "walk"]) == 0
    diff = tmp_path / "diff.csv"
    assert cli_main(["compare", "walk", str(folder), "-o", str(diff), "--summary", str(tmp_path / "s.json")]) == 0
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["frames"] > 2000 and diff.stat().st_size > 0
    assert cli_main(["inspect", str(folder), "--markerset", "cmu41"]) == 2
    assert "marker files" in capsys.readouterr().err.strip().splitlines()[-1]
