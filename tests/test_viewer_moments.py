"""Key moments as freeze frames (issue 15): moments named from the expert's extremum events,
the learner frame aligned to each inside a repetition, and the row of freeze frames drawn with
real GL (pixels read back, the scene JSON checked against them) on real recordings."""

from __future__ import annotations

import argparse
import json
from functools import cache

import numpy as np
import pytest

from _viewer_util import _STANDING, feedback, write_session
from conftest import shared_file
from coach_live.model import JOINTS, RepetitionEvent
from coach_live.viewer.controls import handle_key
from coach_live.viewer.hud import HudInfo
from coach_live.viewer.moments import KeyMoment, expert_moments, repetition_key_frames
from coach_live.viewer.owntime import ExpertTime
from coach_live.viewer.renderer import KEY_BACK_RGB
from coach_live.viewer.sources import Timeline

OPENCAP = "optical/opencap-subject4/{}.trc"
GOLF = "optical/golf-gears/C3D_TA_{}.c3d"


@cache
def _expert(path: str, start: float | None = None, stop: float | None = None):
    from coach_live.engine.expert import Expert
    from coach_live.io import load_motion

    return Expert.build(load_motion(path), "expert", start=start, stop=stop)


def _moments(ex) -> list[KeyMoment]:
    return expert_moments(ex.joints, ex.positions, ex.rate_hz, ex.profile)


# ----------------------------------------------------------------------------- naming by hand

def _jump() -> tuple[tuple[str, ...], np.ndarray]:
    """A countermovement jump at 100 Hz, 200 frames, from the standing pose: the pelvis dips to
    0.7 m at frame 60, rises to 1.3 m at frame 100 and dips to 0.8 m at frame 140; every foot
    joint leaves the floor at frame 80 on a parabola 0.3 m high at frame 100, back at 120."""
    f = np.arange(200, dtype=np.float64)
    base = np.array([_STANDING[j] for j in JOINTS], dtype=np.float64)
    pos = np.repeat(base[None], 200, axis=0)
    pelvis = np.interp(f, [0, 60, 100, 140, 199], [1.0, 0.7, 1.3, 0.8, 1.0])
    pos[:, :, 1] += (pelvis - 0.98)[:, None] * np.array([j not in ("r_heel", "l_heel", "r_toe", "l_toe", "r_ankle",
                                                                   "l_ankle") for j in JOINTS])
    lift = np.where((f > 80) & (f < 120), 0.3 * (1 - ((f - 100) / 20) ** 2), 0.0)
    for j in ("r_ankle", "r_heel", "r_toe", "l_ankle", "l_heel", "l_toe"):
        pos[:, JOINTS.index(j), 1] += lift
    return JOINTS, pos


def test_a_jump_by_hand_bottom_take_off_top_landing_bottom():
    """Worked out by hand from the module's rules: the pelvis valleys at 60 and 140 are more
    than 8 cm below its standing height with the feet down (bottom); the pelvis peak at 100 is
    in the flight (top); the feet are within 4 cm of the floor where 0.3·(1 − (f−100)²/400) ≤
    0.04, i.e. |f − 100| ≥ 18.6: back at f = 119 (landing), and the last frame on it before
    the flight is f = 81 (take-off: 0.3·(1 − 19²/400) = 0.029 m).  Wrists apart: no swing."""
    joints, pos = _jump()
    got = [(m.name, m.frame) for m in expert_moments(joints, pos, 100.0)]
    assert got == [("bottom", 60), ("take-off", 81), ("top", 100), ("landing", 119), ("bottom", 140)]
    pos[72:80, :, 1] -= np.isin(JOINTS, ["r_toe", "l_toe"])[None, :] * np.linspace(0.0, 0.01, 8)[:, None]
    got = [(m.name, m.frame) for m in expert_moments(joints, pos, 100.0) if m.name == "take-off"]
    assert got == [("take-off", 81)]  # toes pressed 1 cm down first: their valley (79) is no take-off


def test_a_two_handed_swing_by_hand_top_and_impact():
    """The wrists together (5 cm apart): up above the shoulders (1.45 m) to a peak at frame 50,
    down to their lowest at frame 70 while sweeping forward at 2.5 m/s (there: 1.72 m/s
    vertical, central difference, so 3.0 m/s), up to a finish peak at frame 150 and slowly
    down, nothing fast after it.  Named: top (50), impact (70); the finish is no top."""
    f = np.arange(200, dtype=np.float64)
    base = np.array([_STANDING[j] for j in JOINTS], dtype=np.float64)
    pos = np.repeat(base[None], 200, axis=0)
    hands = np.interp(f, [0, 50, 70, 150, 199], [1.0, 1.7, 0.8, 1.65, 1.4])
    for j, x in (("r_wrist", -0.025), ("l_wrist", 0.025)):
        pos[:, JOINTS.index(j)] = np.column_stack([np.full(200, x), hands, np.interp(f, [50, 90], [0.3, 1.3])])
    got = [(m.name, m.frame, m.kind) for m in expert_moments(JOINTS, pos, 100.0)]
    assert got == [("top", 50, "P"), ("impact", 70, "V")]


def test_repetition_key_frames_by_hand():
    """Expert frames covered 20..70: the moment at 10 and at 90 are outside (left out); 50 is
    2 away from both 48 (index 2) and 52 (index 3): the first wins."""
    moments = [KeyMoment("a", 10, "pelvis", "V"), KeyMoment("b", 50, "pelvis", "V"), KeyMoment("c", 90, "pelvis", "P")]
    keys = repetition_key_frames(moments, [20, 30, 48, 52, 53, 70])
    assert [(k.moment.name, k.index, k.expert_frame) for k in keys] == [("b", 2, 48)]
    assert repetition_key_frames(moments, []) == []


def test_timeline_repetition_frames_under_way_finished_and_before():
    """The repetition under way (its compared frames up to now, cue frames left out), else the
    last finished one, else none."""
    joints, pose = tuple(_STANDING), np.array(list(_STANDING.values()))
    fbs = [feedback(joints, pose, pose, seq=i) for i in range(12)]
    fbs[0].cue = fbs[1].cue = "get into the start pose"
    fbs[2].events = [RepetitionEvent("p1", 0, "start", fbs[2].time_s, fbs[2].time_s)]
    fbs[6].events = [RepetitionEvent("p1", 0, "end", fbs[6].time_s, fbs[2].time_s, fbs[6].time_s, 0.1, 70.0)]
    fbs[7].cue = "back to the start"
    fbs[8].events = [RepetitionEvent("p1", 1, "start", fbs[8].time_s, fbs[8].time_s)]
    fbs[8].cue = "back to the start"
    tl = Timeline(fbs, "compare")
    assert tl.repetition_frames(fbs[1]) == []
    assert tl.repetition_frames(fbs[4]) == fbs[2:5]
    assert tl.repetition_frames(fbs[7]) == fbs[2:7]
    assert tl.repetition_frames(fbs[10]) == fbs[9:11]


# ----------------------------------------------------------------------------- real recordings

def test_squat_bottoms_are_the_recorded_minima():
    """squats1 as a whole: exactly five moments, all bottoms, at the pelvis minima the shared
    data's README gives (1.36, 3.93, 6.72, 9.39, 12.25 s) to 0.03 s."""
    ex = _expert(str(shared_file(OPENCAP.format("squats1"))))
    ms = _moments(ex)
    assert [m.name for m in ms] == ["bottom"] * 5
    assert np.allclose([m.frame / ex.rate_hz for m in ms], [1.36, 3.93, 6.72, 9.39, 12.25], atol=0.03)
    assert {m.joint for m in ms} == {"pelvis"} and {m.kind for m in ms} == {"V"}


def test_drop_jump_landing_bottom_take_off_top_against_the_recording():
    """DJ1: landing, bottom, take-off, top in that order.  Checked against the raw recording:
    the landing is within 0.05 s of the first frame a heel is within 4 cm of its floor height
    after the box (the README: heels at 0.36 m on the box, 0.05 m on the floor; the moments are
    found on the normalised expert, whose feet sit a few cm off the raw ones), the bottom within
    0.03 s of the raw pelvis minimum after it."""
    from coach_live.io import load_motion

    path = str(shared_file(OPENCAP.format("DJ1")))
    ex = _expert(path)
    ms = _moments(ex)
    assert [m.name for m in ms][:4] == ["landing", "bottom", "take-off", "top"], ms
    raw = load_motion(path)
    t = raw.times - raw.times[0]
    heels = np.nanmin(np.column_stack([raw.joint("r_heel")[:, 1], raw.joint("l_heel")[:, 1]]), axis=1)
    assert heels[0] > 0.3                                              # on the box
    first = int(np.argmax(heels <= np.nanpercentile(heels, 2) + 0.04))
    assert abs(ms[0].frame / ex.rate_hz - t[first]) <= 0.05, (ms[0], t[first])
    pelvis = raw.joint("pelvis")[:, 1]
    low = first + int(np.nanargmin(pelvis[first:]))
    assert abs(ms[1].frame / ex.rate_hz - t[low]) <= 0.03, (ms[1], t[low])


@pytest.mark.parametrize("name", ["DJ1", "DJ2", "DJ3", "DJAsym3"])
def test_drop_jump_take_off_is_the_feet_leaving_the_ground(name):
    """The take-off is after the countermovement's bottom and within 0.05 s of the last frame
    before the jump's flight (every foot joint 12 cm above its floor, its 2nd percentile
    height) with a foot joint within 4 cm of its floor, found here on the expert's motion the
    viewer draws (normalised: its toes rise with the heels; the raw DJ1 toe markers stay down
    to 2.16 s), and the pelvis is rising fast (over 1 m/s: the push-off, not the bottom)."""
    ex = _expert(str(shared_file(OPENCAP.format(name))))
    ms = _moments(ex)
    take_off = next(m for m in ms if m.name == "take-off")
    bottom = max(m.frame for m in ms if m.name == "bottom" and m.frame < take_off.frame)
    assert take_off.frame > bottom
    y = ex.positions[:, [ex.joints.index(j) for j in ("r_ankle", "r_heel", "r_toe", "l_ankle", "l_heel", "l_toe")], 1]
    h = y - np.nanpercentile(y, 2, axis=0)
    jump = int(np.flatnonzero((h >= 0.12).all(axis=1))[-1])           # the last airborne frame: the jump
    while (h[jump - 1] >= 0.12).all():
        jump -= 1                                                        # back to its flight's start
    contact = int(np.flatnonzero((h[:jump] <= 0.04).any(axis=1))[-1])
    assert abs(take_off.frame - contact) / ex.rate_hz <= 0.05, (take_off, contact)
    pelvis = ex.positions[:, ex.joints.index("pelvis"), 1]
    assert np.gradient(pelvis, 1.0 / ex.rate_hz)[take_off.frame] > 1.0


@pytest.mark.parametrize("club", ["Driver", "Iron"])
def test_golf_top_and_impact_at_the_club_speed_peak(club):
    """A Gears swing: the top of the backswing, then impact within 0.03 s of the club markers'
    speed peak the README gives (0-based frames 475-479, 1.32-1.33 s)."""
    ex = _expert(str(shared_file(GOLF.format(club))))
    ms = _moments(ex)
    assert [m.name for m in ms] == ["top", "impact"], ms
    assert ms[0].frame < ms[1].frame and abs(ms[1].frame / ex.rate_hz - 1.325) <= 0.03, ms


# ----------------------------------------------------------------------------- drawn

@cache
def _squat_compare():
    """squats1's first squat (0-2.6 s) as the expert, squatsAsym1's first 5.5 s as the learner."""
    from coach_live.cli.view import expert_clip
    from coach_live.engine.offline import compare_motion
    from coach_live.io import load_motion

    ex = _expert(str(shared_file(OPENCAP.format("squats1"))), 0.0, 2.6)
    fbs = compare_motion(ex, load_motion(str(shared_file(OPENCAP.format("squatsAsym1")))).slice_time(0.0, 5.5))
    return ex, expert_clip(ex), fbs


def _body_pixels(img: np.ndarray, rect) -> tuple[np.ndarray, np.ndarray]:
    """(xs, ys) window pixels inside ``rect`` that are not the thumbnail's ground."""
    x, y, w, h = (int(round(v)) for v in rect)
    sub = img[y:y + h, x:x + w].astype(float)
    ys, xs = np.nonzero(np.linalg.norm(sub - np.array(KEY_BACK_RGB) * 255, axis=2) > 40)
    return xs + x, ys + y


def test_freeze_frames_of_a_real_squat_drawn_and_described(gl):
    """At 4.5 s the learner is in its second repetition, past its bottom: one freeze frame,
    "bottom", the expert at its bottom frame and the learner at the frame aligned to it, which
    is the learner's own bottom (the README: squatsAsym1's minimum at 4.02 s) to 0.1 s.  Each
    thumbnail shows a body whose pixels its bbox holds within 4 px; the big views' bodies keep
    clear of the strip; K hides it (the thumbnails' dark ground is gone)."""
    from _viewer_util import draw_recorded_at, offscreen_viewer

    ex, clip, fbs = _squat_compare()
    tl = Timeline(fbs, "compare")
    (bottom,) = expert_moments(clip.joints, clip.positions, clip.rate_hz, clip.profile)
    v = offscreen_viewer((960, 540))
    try:
        v.expert_time = ExpertTime(clip)
        fb, img, desc = draw_recorded_at(v, tl, 4.5)
        (kf,) = desc["key_frames"]
        assert kf["moment"] == "bottom" and kf["expert_frame"] == bottom.frame
        learner = next(f for f in fbs if f.frame == kf["learner_frame"])
        assert abs(learner.time_s - 4.02) <= 0.1 and abs(kf["time_s"] - learner.time_s) < 1e-9
        assert abs(learner.expert_frame - bottom.frame) <= 2
        assert any(t.startswith("bottom  ") for t in desc["hud"])
        for role in ("expert", "learner"):
            xs, ys = _body_pixels(img, kf[f"{role}_rect"])
            assert len(xs) > 300, role
            x0, y0, x1, y1 = kf[f"{role}_bbox"]
            assert x0 - 1 <= xs.min() and xs.max() <= x1 + 1 and y0 - 1 <= ys.min() and ys.max() <= y1 + 1, role
            assert xs.min() - x0 < 4 and x1 - xs.max() < 4 and ys.min() - y0 < 4 and y1 - ys.max() < 4, role
        cx, cy, cw, ch = kf["rect"]
        for b in desc["bodies"]:
            x0, y0, x1, y1 = b["bbox"]
            assert y1 <= cy or x1 <= cx or x0 >= cx + cw, b
        handle_key("K", v.state, v.camera)
        _, img2, desc2 = draw_recorded_at(v, tl, 4.5)
        assert desc2["key_frames"] == []
        x, y, w, h = (int(round(c)) for c in kf["expert_rect"])
        dark = np.linalg.norm(img2[y:y + h, x:x + w].astype(float) - np.array(KEY_BACK_RGB) * 255, axis=2) < 6
        assert dark.mean() < 0.2
    finally:
        v.release()


def test_view_cli_golf_scene_has_top_and_impact_freeze_frames(tmp_path):
    """``coach-live view --compare DRIVER IRON --headless --scene`` after the swing: freeze
    frames "top" and "impact", the learner's impact within 0.05 s of the iron's club speed peak
    (1.32-1.33 s, the README)."""
    from coach_live.cli import view

    parser = argparse.ArgumentParser()
    view.add_arguments(parser)
    png, js = tmp_path / "golf.png", tmp_path / "golf.json"
    driver, iron = (str(shared_file(GOLF.format(c))) for c in ("Driver", "Iron"))
    args = parser.parse_args(["--compare", driver, iron, "--headless", "--snapshot", str(png), "--scene", str(js),
                              "--size", "960x540", "--at", "1.6"])
    assert view.run(args) == 0
    frames = json.loads(js.read_text())["key_frames"]
    assert [k["moment"] for k in frames] == ["top", "impact"], frames
    assert abs(frames[1]["time_s"] - 1.325) <= 0.05, frames


def test_view_cli_session_shows_the_freeze_frames_of_the_recorded_repetition(tmp_path):
    """``coach-live view --session FILE`` of the squat comparison recorded with the engine's
    status naming the expert (a stored file): at 4.5 s the same freeze frame as the comparison,
    "bottom" with the learner's frame aligned to the expert's bottom; between repetitions at
    5.3 s, the last finished repetition's."""
    from coach_live.cli import view

    ex, clip, fbs = _squat_compare()
    expert_file = ex.save(tmp_path / "squat.npz")
    path = tmp_path / "squats.session"
    write_session(path, expert_file, fbs)
    tl = Timeline(fbs, "compare")
    parser = argparse.ArgumentParser()
    view.add_arguments(parser)
    for at in (4.5, 5.3):
        js = tmp_path / f"at{at}.json"
        args = parser.parse_args(["--session", str(path), "--headless", "--snapshot", str(tmp_path / "s.png"),
                                  "--scene", str(js), "--size", "960x540", "--at", str(at)])
        assert view.run(args) == 0
        (kf,) = json.loads(js.read_text())["key_frames"]
        tl.scrub(at)
        rep = tl.repetition_frames(tl.poll(0.0))
        expected = min(rep, key=lambda f: abs(f.expert_frame - kf["expert_frame"]))
        assert kf["moment"] == "bottom" and kf["learner_frame"] == expected.frame
        assert abs(expected.time_s - 4.02) <= 0.1


def test_a_resized_freeze_frame_strip_releases_the_old_one(gl):
    """The strip is drawn into a framebuffer of its own size; when the window (so the strip)
    changes size a new one is made, and the old framebuffer, its colour texture and its depth
    buffer are all released (each resize leaked the texture and depth buffer before)."""
    from _viewer_util import draw_recorded_at, offscreen_viewer

    _, clip, fbs = _squat_compare()
    tl = Timeline(fbs, "compare")
    v = offscreen_viewer((960, 540))
    try:
        v.expert_time = ExpertTime(clip)
        fb, _, _ = draw_recorded_at(v, tl, 4.5)
        old = v.renderer._strip[1]
        parts = (old, *old.color_attachments, old.depth_attachment)
        assert len(parts) == 3 and not any(type(p.mglo).__name__ == "InvalidObject" for p in parts)
        v.size = (800, 450)                                  # a smaller window: a smaller strip
        v._render(fb, HudInfo(mode="compare"), tl)
        assert v.renderer._strip[1] is not old and v.renderer._strip[1].size != old.size
        assert [type(p.mglo).__name__ for p in parts] == ["InvalidObject"] * 3
    finally:
        v.release()
