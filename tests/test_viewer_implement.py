"""A held implement (issue 15): the marker set's ``[implement]``, its ends carried onto the drawn
poses, and the club drawn as a shaft in both views of a real golf comparison (real GL, pixels
read back, the scene JSON checked against them)."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from conftest import shared_file
from coach_live.errors import MarkerSetError
from coach_live.markersets import MarkerSet, load_markerset
from coach_live.viewer.implement import carry

IRON = "optical/golf-gears/C3D_TA_Iron.c3d"
DRIVER = "optical/golf-gears/C3D_TA_Driver.c3d"


def _cluster(data, prefix: str) -> np.ndarray:
    return np.mean([data.points[:, list(data.labels).index(f"{prefix}{i}")] for i in (1, 2, 3)], axis=0)


def test_the_gears_club_ends_are_its_marker_clusters_and_the_tip_is_the_head():
    """grip and tip are the means of Marker_3:3:1-3 and Marker_2:2:1-3 (computed here with numpy);
    the tip is the club head: its frame-to-frame speed peaks above 35 m/s at 0-based frames
    470-482 (the README: about 43 m/s around frames 475-479, impact)."""
    from coach_live.io import load_markers

    data = load_markers(shared_file(IRON))
    name, ends, ok = load_markerset("gears").implement_track(data.labels, data.points, data.valid)
    assert name == "club" and ends.shape == (data.n_frames, 2, 3) and ok.mean() > 0.99
    both = ok.all(axis=1)
    assert np.allclose(ends[both, 0], _cluster(data, "Marker_3:3:")[both])
    assert np.allclose(ends[both, 1], _cluster(data, "Marker_2:2:")[both])
    speed = np.linalg.norm(np.diff(ends[:, 1], axis=0), axis=1) * data.rate_hz
    peak = int(np.nanargmax(speed))
    assert 470 <= peak <= 482 and speed[peak] > 35, (peak, speed[peak])


def test_the_implement_leaves_the_joints_unchanged(tmp_path):
    """The driver's joint centres with the gears set are bit for bit those of the same set
    without its [implement] table, which then leaves no implement in the motion."""
    from coach_live.io import load_motion

    text = load_markerset("gears").path.read_text()
    bare = tmp_path / "gears_bare.toml"
    bare.write_text(text[:text.index("\n[implement]\n")])
    with_club, without = load_motion(shared_file(DRIVER)), load_motion(shared_file(DRIVER), markerset=bare)
    assert with_club.joints == without.joints
    assert np.array_equal(with_club.positions, without.positions, equal_nan=True)
    assert np.array_equal(with_club.valid, without.valid)
    assert with_club.meta["implement"]["name"] == "club" and "implement" not in without.meta
    assert "implement" not in load_motion(shared_file("optical/opencap-subject4/squats1.trc")).meta


def test_a_bad_implement_table_is_one_line_and_missing_markers_mean_no_implement():
    base = {"name": "t", "joints": {"pelvis": "P", "chest": "C", "head": "H"}}
    with pytest.raises(MarkerSetError, match=r"\[implement\]: needs a name and the markers of both ends"):
        MarkerSet.from_dict({**base, "implement": {"name": "bat", "grip": "G"}}, "set 't'")
    with pytest.raises(MarkerSetError, match="implement"):
        MarkerSet.from_dict({**base, "implement": {"name": "bat", "grip": "G", "tip": "T", "head": "X"}}, "set 't'")
    ms = MarkerSet.from_dict({**base, "implement": {"name": "bat", "grip": "G", "tip": ["T1", "T2"]}}, "set 't'")
    pts, valid = np.zeros((2, 4, 3)), np.ones((2, 4), dtype=bool)
    assert ms.implement_track(("P", "C", "H", "G"), pts, valid) is None          # no T1, T2
    name, ends, ok = ms.implement_track(("G", "T1", "T2", "P"), np.arange(24.0).reshape(2, 4, 3), valid)
    assert name == "bat" and ends[0].tolist() == [[0, 1, 2], [4.5, 5.5, 6.5]] and ok.all()


def test_carry_by_hand_a_quarter_turn_and_a_shift():
    """The drawn pose is the recorded one turned 90° about Y ((x, y, z) → (z, y, −x)) and moved
    by (1, 0, 2): the wrists' midpoint (0, 1, 0) lands on (1, 1, 2), grip (0, 0.8, 0.2) on
    (1.2, 0.8, 2), tip (0, 0.2, 0.6) on (1.6, 0.2, 2).  The axis (0.4, −0.6, 0) passes the
    hands nearest at s = ((−0.2, 0.2, 0)·axis)/0.52 = −0.2/0.52 from the grip:
    (1.2 − 0.4·0.2/0.52, 0.8 + 0.6·0.2/0.52, 2)."""
    joints = ("r_wrist", "l_wrist", "pelvis", "head")
    raw = np.array([[0.1, 1.0, 0.0], [-0.1, 1.0, 0.0], [0.0, 0.9, 0.3], [0.0, 1.6, 0.0]])
    drawn = np.column_stack([raw[:, 2], raw[:, 1], -raw[:, 0]]) + [1.0, 0.0, 2.0]
    ends = carry(np.array([[0.0, 0.8, 0.2], [0.0, 0.2, 0.6]]), joints, raw, joints, drawn)
    s = 0.2 / 0.52
    assert np.allclose(ends, [[1.2 - 0.4 * s, 0.8 + 0.6 * s, 2.0], [1.6, 0.2, 2.0]], atol=1e-9)
    assert carry(ends, joints[:2], raw[:2], joints[:2], drawn[:2]) is None       # < 3 shared joints


def test_the_club_is_drawn_in_both_views_of_a_real_golf_comparison(gl):
    """``--compare DRIVER IRON`` at 1.33 s (impact): the scene names a club in both panels,
    most of the projected shaft's pixels are its light cyan, the learner's club head is within
    0.2 m of the floor, and the club sits in the drawn hands as recorded: the distance from the
    drawn wrists' midpoint to the drawn tip is the recording's own, to 1 mm."""
    from _viewer_util import draw_recorded_at, offscreen_viewer

    from coach_live.cli import view

    parser = argparse.ArgumentParser()
    view.add_arguments(parser)
    args = parser.parse_args(["--compare", str(shared_file(DRIVER)), str(shared_file(IRON))])
    source, expert_time = view._source(args)
    v = offscreen_viewer((960, 540))
    try:
        v.expert_time = expert_time
        fb, img, desc = draw_recorded_at(v, source, 1.33)
        shafts = {s["panel"]: s for s in desc["implements"]}
        assert set(shafts) == {"expert", "learner"} and {s["name"] for s in shafts.values()} == {"club"}
        for s in shafts.values():
            a, b = np.array(s["grip"]), np.array(s["tip"])
            along = [a + (b - a) * f for f in np.linspace(0.1, 0.9, 17)]
            pix = [img[int(round(p[1])), int(round(p[0]))] / 255.0 for p in along]
            cyan = [c[2] > c[0] + 0.3 and c[1] > c[0] + 0.3 for c in pix]
            assert np.mean(cyan) >= 0.6, (s["panel"], np.round(pix, 2))
        assert shafts["learner"]["tip_m"][1] < 0.2
        track = source.implements.learner
        k = track.sample(fb.time_s)
        def wrists(joints, pos):
            return np.mean([pos[joints.index(j)] for j in ("r_wrist", "l_wrist")], axis=0)

        recorded = np.linalg.norm(track.ends[k, 1] - wrists(track.joints, track.positions[k]))
        drawn = np.linalg.norm(np.array(shafts["learner"]["tip_m"]) - wrists(fb.joints, np.asarray(fb.learner)))
        assert abs(recorded - drawn) < 1e-3, (recorded, drawn)
    finally:
        v.release()


def test_sample_is_the_nearest_sample_within_half_a_step():
    """By hand on samples at 0, 0.01, 0.02, 0.03 s: 0.015 is as near 0.01 as 0.02 (the first
    wins), 0.016 is 0.02's; half a step (0.005 s) beyond the ends still counts, 0.006 s does not.
    And on 2,000 times with a dropped sample, the same answer as an argmin over every sample
    with the median interval (what each call computed before)."""
    from coach_live.viewer.implement import ImplementTrack

    def track(times):
        n = len(times)
        return ImplementTrack("club", np.asarray(times, dtype=np.float64), np.zeros((n, 2, 3)), ("pelvis",),
                              np.zeros((n, 1, 3)))

    t = track([0.0, 0.01, 0.02, 0.03])
    assert [t.sample(x) for x in (0.015, 0.016, -0.004, -0.006, 0.034, 0.036)] == [1, 2, 0, None, 3, None]
    times = np.delete(np.arange(2000) / 240.0, 700)
    t = track(times)
    step = float(np.median(np.diff(times)))
    for x in np.random.default_rng(3).uniform(-0.1, times[-1] + 0.1, 500):
        k = int(np.argmin(np.abs(times - x)))
        assert t.sample(x) == (k if abs(times[k] - x) <= 0.5 * step + 1e-9 else None), x
    assert track([]).sample(0.0) is None and track([0.5]).sample(0.5) == 0
