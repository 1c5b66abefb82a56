"""The picture a coach reads in two seconds (issue 15) and the live expert capture key (issue 16).

Real GL (Mesa EGL offscreen, pixels read back), real recordings compared by the real engine:
the bundled CMU 02_05 (its first strike as the expert, the trial as the learner) always, and the
shared OpenCap squats and drop jumps and the Gears golf swings where present.  The scene
description (``--scene``) is checked against the pixels it describes, and then used to check
the layout rules (fit to panel, HUD clear of the bodies)."""

from __future__ import annotations

import argparse
import json
import threading
import time
from functools import cache

import numpy as np
import pytest
import zmq

from _viewer_util import feedback, green_mask, real_pose, rgb_at
from conftest import shared_file
from coach_live.model import TIMING_SLOW
from coach_live.viewer.controls import Panel, ask_capture, capture_name, handle_key
from coach_live.viewer.hud import HudInfo, score_text, status_lines
from coach_live.viewer.owntime import ExpertTime
from coach_live.viewer.scene import (EXPERT_ARROW_RGBA, FAST_RGB, MAX_EXPERT_ARROW, SLOW_RGB, ViewState,
                                     waiting_joints)

SMALL = (640, 400)        # side by side: two 320 x 360 panels
WIDE = (960, 540)         # a wide window, side by side
SQUATS = "optical/opencap-subject4/{}.trc"


# ----------------------------------------------------------------------------- real pairs

@cache
def _pair(expert: str, learner: str, expert_span: tuple[float, float] | None = None,
          learner_span: tuple[float, float] | None = None):
    """(expert, its clip, feedback list) of a learner recording compared with an expert one."""
    from coach_live.cli.view import expert_clip
    from coach_live.engine.expert import Expert
    from coach_live.engine.offline import compare_motion
    from coach_live.io import load_motion

    em, lm = load_motion(expert), load_motion(learner)
    kw = {"start": expert_span[0], "stop": expert_span[1]} if expert_span else {}
    ex = Expert.build(em, "expert", **kw)
    part = lm.slice_time(*learner_span) if learner_span else lm
    return ex, expert_clip(ex), compare_motion(ex, part)


def strike_pair():
    """CMU 02_05: the first strike (0.74-2.21 s) as the expert, the first 6 s as the learner."""
    from coach_live.cli.demo import first_strike
    from coach_live.io import load_motion
    from coach_live.paths import bundled_data_dir

    path = str(bundled_data_dir() / "cmu_02_05.c3d")
    m = load_motion(path)
    span = first_strike(m.times, m.joint("r_hand"), m.rate_hz)
    return _pair(path, path, tuple(float(v) for v in span), (0.0, 6.0))


def squat_pair():
    """squatsAsym1 (learner, its first two repetitions) against squats1's first repetition."""
    return _pair(str(shared_file(SQUATS.format("squats1"))), str(shared_file(SQUATS.format("squatsAsym1"))),
                 (0.0, 2.6), (0.0, 5.5))


def at(fbs, t: float):
    return min(fbs, key=lambda f: abs(f.time_s - t))


@pytest.fixture
def make_viewer():
    """Fresh offscreen viewers (EGL) in the coach's default view, released at the end."""
    from _viewer_util import offscreen_viewer

    made = []

    def make(size=SMALL, clip=None):
        v = offscreen_viewer(size)
        v.expert_time = ExpertTime(clip)
        made.append(v)
        return v

    yield make
    for v in made:
        v.release()


def _mask_rects(mask: np.ndarray, rects, pad: int = 2) -> np.ndarray:
    out = mask.copy()
    for x, y, w, h in rects:
        out[max(0, int(y) - pad):int(y + h) + pad + 1, max(0, int(x) - pad):int(x + w) + pad + 1] = False
    return out


def _overlay_rects(desc: dict) -> list:
    return ([t["rect"] for t in desc["hud_text"]] + [b["rect"] for b in desc["hud_boxes"]]
            + [e["rect"] for e in desc["legend"]])


def _inside(box, rect, tol: float = 0.0) -> bool:
    x, y, w, h = rect
    return box[0] >= x - tol and box[1] >= y - tol and box[2] <= x + w + tol and box[3] <= y + h + tol


def _overlaps(a, b) -> bool:
    """Rect [x, y, w, h] a against bbox [x0, y0, x1, y1] b."""
    return a[0] < b[2] and a[0] + a[2] > b[0] and a[1] < b[3] and a[1] + a[3] > b[1]


# ----------------------------------------------------------------------------- the scene JSON

def test_scene_json_body_boxes_enclose_the_body_pixels_tightly(make_viewer):
    """Each body's bbox holds every pixel of that body's colour in its panel and is within 4 px
    of them on every side (bodies alone: no ghost, arrows or path)."""
    _, clip, fbs = strike_pair()
    v = make_viewer(SMALL, clip)
    v.state.show_ghost, v.state.sensitivity, v.state.show_path = False, 10.0, False
    v.state.expert_time = "aligned"
    fb = at(fbs, 1.5)                                         # mid-strike
    img = v.draw(fb, HudInfo(mode="compare"))
    desc = v.describe()
    f = img.astype(float)
    bg = np.array([[0.13, 0.14, 0.17], [0.10, 0.12, 0.14]]) * 255
    grid = np.array([0.35, 0.37, 0.40]) * 255
    far = lambda c: np.linalg.norm(f - c, axis=2) > 22       # noqa: E731
    body = far(bg[0]) & far(bg[1]) & far(grid)
    body = _mask_rects(body, _overlay_rects(desc))
    for entry in desc["bodies"]:
        x, y, w, h = next(p["rect"] for p in desc["panels"] if p["name"] == entry["panel"])
        sub = np.zeros_like(body)
        sub[y:y + h, x:x + w] = body[y:y + h, x:x + w]
        ys, xs = np.nonzero(sub)
        assert len(xs) > 500, entry
        x0, y0, x1, y1 = entry["bbox"]
        assert x0 - 1 <= xs.min() and xs.max() <= x1 + 1 and y0 - 1 <= ys.min() and ys.max() <= y1 + 1, entry
        assert xs.min() - x0 < 4 and x1 - xs.max() < 4 and ys.min() - y0 < 4 and y1 - ys.max() < 4, \
            (entry["bbox"], (xs.min(), ys.min(), xs.max(), ys.max()))


def test_view_cli_writes_the_scene_json_of_its_snapshot(tmp_path):
    """``coach-live view --headless --snapshot --scene`` on a real comparison: exactly the keys
    issue 15 names (and a few more), panels side by side, and each arrow's end pixel in the PNG
    is the arrow's colour: green differences, violet expert motion."""
    from PIL import Image

    from coach_live.cli import view
    from coach_live.paths import bundled_data_dir

    expert = strike_pair()[0].save(tmp_path / "strike.npz")
    src = bundled_data_dir() / "cmu_02_05.c3d"
    parser = argparse.ArgumentParser()
    view.add_arguments(parser)
    png, js = tmp_path / "shot.png", tmp_path / "shot.json"
    args = parser.parse_args(["--compare", str(expert), str(src), "--headless", "--snapshot", str(png),
                              "--scene", str(js), "--size", "640x400", "--at", "2.9", "--sensitivity", "0"])
    assert view.run(args) == 0
    desc = json.loads(js.read_text())
    assert {"panels", "bodies", "arrows", "hud", "camera"} <= set(desc)
    assert desc["panels"] == [{"name": "expert", "rect": [0, 0, 320, 360]}, {"name": "learner", "rect": [320, 0, 320, 360]}]
    assert {b["role"] for b in desc["bodies"]} == {"expert", "learner", "ghost"}
    assert desc["hud"][0].startswith("rep ") and all(isinstance(t, str) for t in desc["hud"])
    assert {"view", "resolved", "yaw_deg", "pitch_deg", "expert", "learner"} <= set(desc["camera"])
    img = np.asarray(Image.open(png).convert("RGB"))
    roles = {a["role"] for a in desc["arrows"]}
    assert roles == {"difference", "expert_motion"}, desc["arrows"]
    for a in desc["arrows"]:
        start, end = np.array(a["start"]), np.array(a["end"])
        d = end - start
        if np.linalg.norm(d) < 10:                            # a few pixels long: all head, no tip to probe
            continue
        near_tip = end - 3.0 * d / max(np.linalg.norm(d), 1e-9)    # the cone's last pixels, 3 px in
        c = rgb_at(img, near_tip, r=0)
        if a["role"] == "difference":
            assert c[1] > c[0] + 0.2 and c[1] > c[2] + 0.2, (a, c)
        else:
            assert c[2] > c[1] + 0.2 and c[0] > c[1] + 0.1, (a, c)      # violet, never red
        assert a["length_m"] > 0


def test_scene_requires_a_snapshot():
    from coach_live.cli import view
    from coach_live.errors import CoachLiveError

    parser = argparse.ArgumentParser()
    view.add_arguments(parser)
    with pytest.raises(CoachLiveError, match="--scene describes the --snapshot frame"):
        view.run(parser.parse_args(["--scene", "x.json"]))


# ----------------------------------------------------------------------------- fit to panel

def _play(v, fbs, step: int, info: HudInfo | None = None):
    """Draw every ``step``-th feedback in time order; yields (feedback, pixels, description)."""
    for fb in fbs[::step]:
        img = v.draw(fb, info or HudInfo(mode="compare"))
        yield fb, img, v.describe()


def _valley(values: list[float], tol: float = 0.002) -> bool:
    """Non-increasing up to the minimum, non-decreasing after it (to ``tol`` of the value, a
    fraction of a pixel): at most one zoom-in (the box easing back at a repetition's start)
    and then only zoom-outs, never in and out again."""
    k = int(np.argmin(values))
    return (all(b <= a * (1 + tol) for a, b in zip(values[:k], values[1:k + 1]))
            and all(b >= a * (1 - tol) for a, b in zip(values[k:], values[k + 1:])))


def test_fit_keeps_every_body_and_arrow_in_its_panel_and_is_stable_per_repetition(make_viewer):
    """The strike pair played through (every 8th frame, side by side): in every frame every
    body box and arrow end lies inside its panel; per repetition the fitted distance never
    pumps; the learner fills at least 60 % of its panel's height in the wide window."""
    _, clip, fbs = strike_pair()
    v = make_viewer(WIDE, clip)
    v.state.sensitivity = 0.0
    per_rep: dict[int, list[float]] = {}
    fill = []
    for fb, _img, desc in _play(v, fbs, 8):
        rects = {p["name"]: p["rect"] for p in desc["panels"]}
        for b in desc["bodies"]:
            assert _inside(b["bbox"], rects[b["panel"]]), (fb.time_s, b)
        for a in desc["arrows"]:
            for end in (a["start"], a["end"]):
                assert _inside(end + end, rects[a["panel"]]), (fb.time_s, a)
        per_rep.setdefault(fb.rep_id, []).append(desc["camera"]["learner"]["distance"])
        lb = next(b["bbox"] for b in desc["bodies"] if b["role"] == "learner")
        fill.append((lb[3] - lb[1]) / rects["learner"][3])
    assert len(per_rep) >= 3
    for rep, dist in per_rep.items():
        assert _valley(dist), (rep, np.round(dist, 3))
    assert max(fill) >= 0.6, max(fill)


def test_fit_fills_a_stacked_wide_panel_and_keeps_a_drop_jump_inside(make_viewer):
    """The issue's numbers: a squatting learner at its bottom was 0.40 of a 1280 x 340 panel;
    now, stacked, at least 0.47 at the bottom of its first squat (the learner's lowest pelvis;
    measured 0.51: within a repetition the box only grows, so the bottom is drawn at the
    standing scale; 0.42 while every HUD item across the panel's width took its band, before
    only those over the bodies' column counted) and 0.58 standing (measured 0.60), and the drop
    jump's take-off and landing stay inside."""
    _, clip, fbs = squat_pair()
    v = make_viewer((1280, 720), clip)
    v.state.layout = "stacked"
    pelvis = fbs[0].joints.index("pelvis")
    first = [f for f in fbs[:250] if f.rep_id == 0]
    bottom = min(first, key=lambda f: f.learner[pelvis][1])
    played = sorted({id(f): f for f in fbs[:250:15] + [bottom]}.values(), key=lambda f: f.time_s)
    fill = {}
    for fb, _img, desc in _play(v, played, 1):
        rect = next(p["rect"] for p in desc["panels"] if p["name"] == "learner")
        lb = next(b["bbox"] for b in desc["bodies"] if b["role"] == "learner")
        assert _inside(lb, rect)
        fill[fb.time_s] = (lb[3] - lb[1]) / rect[3]
    assert fill[bottom.time_s] >= 0.47, fill[bottom.time_s]
    assert fill[played[1].time_s] >= 0.58, fill                # standing, before the first squat
    _, dj_clip, dj = _pair(str(shared_file(SQUATS.format("DJ1"))), str(shared_file(SQUATS.format("DJAsym1"))))
    w = make_viewer(SMALL, dj_clip)
    for fb, _img, desc in _play(w, dj, 6):
        rects = {p["name"]: p["rect"] for p in desc["panels"]}
        for b in desc["bodies"]:
            assert _inside(b["bbox"], rects[b["panel"]]), (fb.time_s, b)


def test_free_region_counts_only_the_items_over_the_bodies_column_by_hand():
    """A 1280 x 340 view with the score at its top left (0, 0, 300, 40), the legend at its
    bottom left (0, 300, 500, 20): every item across the width takes its band, 40 + 4 px at the
    top and 340 − 300 + 4 = 44 px at the bottom, y in NDC from −1 + 2·44/340 to 1 − 2·44/340.
    A narrow body (width / height 0.3) is at most 0.3 · 1.15 · 340 / 2 + 12 ≈ 71 px either side
    of x = 640: neither item is over that column, so the whole height is free; a directive
    centred at the top (540, 0, 200, 30) is, and takes 34 px.  A wide box (3.0) spans the panel
    at any free height above the banded one (252 px), so both bands stay."""
    from coach_live.viewer.renderer import Renderer

    vp = (0, 0, 1280, 340)
    score, legend, directive = (0, 0, 300, 40), (0, 300, 500, 20), (540, 0, 200, 30)
    banded = (-1.0, 1.0, -1.0 + 2 * 44 / 340, 1.0 - 2 * 44 / 340)
    assert np.allclose(Renderer.free_region(vp, [score, legend]), banded)
    assert np.allclose(Renderer.free_region(vp, [score, legend], 0.3), (-1.0, 1.0, -1.0, 1.0), atol=2 * 1.0 / 340)
    top = Renderer.free_region(vp, [score, legend, directive], 0.3)
    assert np.allclose(top, (-1.0, 1.0, -1.0, 1.0 - 2 * 34 / 340), atol=2 * 1.0 / 340)
    assert np.allclose(Renderer.free_region(vp, [score, legend], 3.0), banded)


# ----------------------------------------------------------------------------- views

def test_the_default_view_looks_perpendicular_to_the_experts_plane_of_motion():
    """Squat and drop jump: the side view (the camera on the body's left-right axis); a golf
    swing: face-on (the camera in front, on the golfer's forward axis)."""
    from coach_live.viewer.framing import facing, principal_view

    cases = [(squat_pair()[1], "side")]
    _, dj_clip, _ = _pair(str(shared_file(SQUATS.format("DJ1"))), str(shared_file(SQUATS.format("DJ2"))))
    cases.append((dj_clip, "side"))
    golf = str(shared_file("optical/golf-gears/C3D_TA_Driver.c3d"))
    cases.append((_pair(golf, golf)[1], "front"))
    for clip, want in cases:
        name, yaw, pitch = principal_view(clip.joints, clip.positions)
        forward, left = facing(clip.joints, clip.positions)
        eye = np.array([np.sin(yaw), 0.0, np.cos(yaw)])
        assert name == want, (want, name)
        axis = left if want == "side" else forward
        assert abs(float(eye @ axis)) > 0.9, (want, eye, axis)
        assert 0 < np.degrees(pitch) < 15


def test_live_without_a_clip_the_first_squat_is_seen_from_the_side():
    """Live, without the expert's clip, the default view comes from the aligned expert poses
    remembered so far: the first ~20 near-still frames must not pick a plane (they once gave a
    front view at 79° for the whole first repetition); until the plane is clear the view is the
    quarter view ("auto"), then side, and nothing else, through the first repetition."""
    from coach_live.viewer.framing import ViewChooser
    from coach_live.viewer.recent import Recent

    _, _, fbs = squat_pair()
    et, recent, chooser, state = ExpertTime(), Recent(), ViewChooser(), ViewState.coach()
    seen = []
    for fb in fbs:
        if fb.rep_id > 0:
            break
        s = et.scene(fb, state, HudInfo(), None, recent)
        seen.append(chooser.angles("auto", s.expert.joints, s.expert_motion, s.expert.centres, s.motion_key)[0])
    assert set(seen) == {"auto", "side"} and seen[-1] == "side", sorted(set(seen))


def test_an_undetermined_plane_is_looked_for_every_retry_frames_not_every_frame():
    """Live, an expert standing still gives no plane; reading its remembered poses (seconds of
    them) each frame cost the viewer about a millisecond per frame, so it is tried on the first
    frame and then once per RETRY_FRAMES frames: 3 tries in 3 · RETRY_FRAMES frames; a new key
    (repetition) tries at once."""
    from coach_live.viewer.framing import RETRY_FRAMES, ViewChooser

    joints, pose = real_pose()
    tries = []
    still = np.repeat(np.asarray(pose, dtype=np.float64)[None], 40, axis=0)

    def motion():
        tries.append(1)
        return still

    chooser = ViewChooser()
    for _ in range(3 * RETRY_FRAMES):
        assert chooser.angles("auto", tuple(joints), motion, pose, ("recent", "p1", 0))[0] == "auto"
    assert len(tries) == 3
    chooser.angles("auto", tuple(joints), motion, pose, ("recent", "p1", 1))
    assert len(tries) == 4


def test_a_plane_of_motion_only_when_the_motion_determines_it():
    """By hand: 1 cm jitter has variance 1e-4 m² < (3 cm)² (no plane); a 20 cm swing in X-Y
    with 1 cm jitter in Z has a plane, normal Z; a ball of 20 cm noise is no plane (its
    smallest/middle variance ratio is near 1, over 0.3)."""
    from coach_live.viewer.framing import motion_plane_normal

    rng = np.random.default_rng(1)
    jitter = rng.normal(0.0, 0.01, (40, 3, 3))
    assert motion_plane_normal(jitter) is None
    t = np.linspace(0.0, 2 * np.pi, 40)[:, None]
    swing = np.stack([0.2 * np.cos(t), 0.2 * np.sin(t), np.zeros_like(t)], axis=-1) + jitter
    assert abs(motion_plane_normal(swing)[2]) > 0.99
    assert motion_plane_normal(rng.normal(0.0, 0.2, (40, 3, 3))) is None


def test_view_presets_on_keys_show_front_side_and_top(make_viewer):
    """Keys 1, 2, 3 (and the view buttons) put the camera in front, at the side and above: read
    back, the hips stand apart from the front and overlap from the side, and from the top the
    toes lie above the heels on the screen (forward is up) where from the side they are level."""
    _, clip, fbs = squat_pair()
    fb = at(fbs, 0.3)                                         # standing
    hips = [fb.joints.index("r_hip"), fb.joints.index("l_hip")]
    feet = [fb.joints.index(j) for j in ("r_toe", "l_toe", "r_heel", "l_heel")]
    seen = {}
    for key, name in (("1", "front"), ("2", "side"), ("3", "top")):
        v = make_viewer(SMALL, clip)
        v.state.sensitivity, v.state.show_ghost = 10.0, False
        assert handle_key(key, v.state, v.camera) == f"view:{name}" and v.camera.view == name
        img = v.draw(fb, HudInfo(mode="compare"))
        desc = v.describe()
        assert desc["camera"]["resolved"] == name
        lv = v.renderer.views["learner"]
        px = lv.project(fb.learner[hips])
        for p in px:                                          # the hips are drawn where projected
            c = rgb_at(img, p, r=0)
            assert c.sum() > 0.9, (name, c)
        toes_heels = lv.project(fb.learner[feet])[:, 1]
        seen[name] = (abs(px[0, 0] - px[1, 0]), toes_heels[2:].mean() - toes_heels[:2].mean())
    assert seen["front"][0] > 25 and seen["side"][0] < 10, seen
    assert seen["top"][1] > 15 and abs(seen["side"][1]) < 6, seen
    panel = Panel(*SMALL, layout="side")
    x, y, w, h = panel.view_buttons()["top"]
    assert panel.hit(x + w / 2, y + h / 2) == "view:top"


# ----------------------------------------------------------------------------- arrows, colour, legend

def test_top_three_limb_arrows_the_longest_labelled_in_cm(make_viewer):
    """The default draws the three longest limb arrows (checked against group means of the
    engine's differences), the longest labelled with its length in whole cm at its tip, in
    green pixels."""
    from coach_live.model import Skeleton

    _, clip, fbs = squat_pair()
    fb = at(fbs, 1.3)                                         # the bottom of the first squat
    v = make_viewer(SMALL, clip)
    v.state.sensitivity = 0.0
    img = v.draw(fb, HudInfo(mode="compare"))
    desc = v.describe()
    lengths = {name: float(np.linalg.norm(np.nanmean(fb.diff[[fb.joints.index(j) for j in members]], axis=0)))
               for name, members in Skeleton(tuple(fb.joints)).groups("limb").items()}
    want = sorted(lengths, key=lengths.get, reverse=True)[:3]
    diffs = [a for a in desc["arrows"] if a["role"] == "difference"]
    assert [a["joint"] for a in diffs] == want
    labelled = [a for a in diffs if "label" in a]
    assert len(labelled) == 1 and labelled[0]["joint"] == want[0]
    assert labelled[0]["label"] == f"{round(lengths[want[0]] * 100)} cm"
    x, y, w, h = (int(round(c)) for c in labelled[0]["label_rect"])
    assert green_mask(img[y:y + h, x:x + w]).sum() > 20
    tip = np.array(labelled[0]["end"])
    centre = np.array([x + w / 2, y + h / 2])
    assert np.linalg.norm(centre - tip) < 60                 # at the tip, not somewhere else


def test_expert_motion_arrows_are_violet_and_capped(make_viewer):
    """At the strike's fastest moment the hand moves above 3 m/s: its arrow would be 0.45 m;
    it is capped at MAX_EXPERT_ARROW and drawn violet, never the learner's "too fast" red."""
    _, clip, fbs = strike_pair()
    fast = max(fbs, key=lambda f: float(np.linalg.norm(f.expert_velocity, axis=1).max()))
    assert np.linalg.norm(fast.expert_velocity, axis=1).max() * 0.15 > MAX_EXPERT_ARROW
    v = make_viewer(SMALL, clip)
    img = v.draw(fast, HudInfo(mode="compare"))
    motion = [a for a in v.describe()["arrows"] if a["role"] == "expert_motion"]
    assert motion and max(a["length_m"] for a in motion) == pytest.approx(MAX_EXPERT_ARROW)
    a = max(motion, key=lambda a: a["length_m"])
    mid = (np.array(a["start"]) + np.array(a["end"])) / 2
    c = rgb_at(img, mid, r=0)
    assert c[2] > c[1] + 0.25 and c[0] > c[1] + 0.1, c       # violet
    assert EXPERT_ARROW_RGBA[2] > EXPERT_ARROW_RGBA[0] > EXPERT_ARROW_RGBA[1]


def test_the_legend_shows_the_timing_colours(make_viewer):
    """The learner view's legend: a red swatch 'too fast' and a blue one 'too slow', drawn in
    the tint colours, where the scene description says."""
    joints, pose = real_pose()
    v = make_viewer(SMALL)
    img = v.draw(feedback(joints, pose, pose), HudInfo(mode="compare"))
    desc = v.describe()
    legend = {e["label"]: e for e in desc["legend"] if e["panel"] == "learner"}
    assert {"too fast", "too slow"} <= set(legend) and {"too fast", "too slow", "green: move this way"} <= set(desc["hud"])
    for label, rgb in (("too fast", FAST_RGB), ("too slow", SLOW_RGB)):
        x, y, w, h = legend[label]["rect"]
        assert np.allclose(rgb_at(img, (x + w / 2, y + h / 2), r=2), rgb, atol=0.03), label


def test_a_learner_standing_still_after_the_expert_finished_is_not_slow(make_viewer):
    """Flagged slow by the engine with the expert done (progress 1): blue while the learner's
    arms still move, body-coloured once they stand still (measured between two frames)."""
    joints, pose = real_pose()
    arm = [joints.index(j) for j in ("r_elbow", "r_wrist", "r_hand")]
    timing = np.zeros(len(joints), int)
    timing[arm] = TIMING_SLOW
    tempo = np.where(timing == TIMING_SLOW, 0.5, 1.0)

    def frame(seq: int, learner):
        fb = feedback(joints, pose, learner, timing=timing, tempo=tempo, seq=seq)
        fb.progress = 1.0
        return fb

    moved = pose.copy()
    moved[arm] += np.array([0.0, 0.05, 0.0])                 # 5 cm in 1/12 s: 0.6 m/s
    for second, blue in ((moved, True), (pose, False)):
        v = make_viewer(SMALL)
        v.state.sensitivity = 10.0
        v.draw(frame(0, pose), HudInfo(mode="compare"))
        img = v.draw(frame(10, second), HudInfo(mode="compare"))
        lv = v.renderer.views["learner"]
        mid = lv.project((second[arm[0]] + second[arm[1]]) / 2)[0]
        c = rgb_at(img, mid, r=0)
        assert (c[2] > c[0] + 0.2) == blue, (blue, c)
    fb = frame(0, pose)
    assert waiting_joints(fb, None) is None                  # no earlier frame: the engine's verdict stands
    fb.progress = 0.5
    assert waiting_joints(fb, np.zeros(len(joints))) is None # the expert still moves: slow is slow


# ----------------------------------------------------------------------------- HUD

def test_hud_score_rules():
    """A whole number; an en dash outside a repetition or before it has covered a tenth of the
    expert; the last repetitions' scores; fps and latency only live."""
    assert score_text(HudInfo(rep_id=2, score=71.6, progress=0.5)) == "72"
    assert score_text(HudInfo(rep_id=2, score=0.0, progress=0.05)) == "\u2013"
    assert score_text(HudInfo(rep_id=-1, score=80.0, progress=0.5)) == "\u2013"
    live = status_lines(HudInfo(mode="live", rep_id=3, score=64.2, progress=0.4, fps=60, latency_ms=12.0,
                                rep_scores=[(0, 61.2), (1, 63.0), (2, 64.7)]))
    assert live[:2] == ["rep 3   score 64   last 61 63 65", "fps 60   latency 12.0 ms   dropped 0"]
    assert status_lines(HudInfo(mode="live", rep_id=3))[1] == "latency – ms   dropped 0"  # no fps measured yet
    recorded = status_lines(HudInfo(mode="recorded", rep_id=3, score=64.2, progress=0.4, fps=60, latency_ms=12.0,
                                    time_s=1.0, duration_s=5.0))
    assert "fps" not in " ".join(recorded) and "latency" not in " ".join(recorded)


@pytest.mark.parametrize("size,layout", [((1280, 720), "side"), ((1280, 720), "stacked"), ((640, 400), "side")])
def test_every_button_holds_its_label_and_no_two_buttons_overlap(size, layout):
    """Buttons are sized by the HUD font's real character width (10 px for DejaVu Sans Mono at
    15 px, not an assumed 9: "capture expert" once ran into "reset heading"): each label, centred,
    fits inside its button, and no two buttons of a live view share a pixel."""
    from coach_live.model import GROUP_LEVELS
    from coach_live.viewer.controls import CAPTURE_LABEL, DRIVER_BUTTONS, EXPERT_TIME_LABELS, VIEW_BUTTONS
    from coach_live.viewer.hud import GlyphAtlas, cell_width

    assert cell_width() == GlyphAtlas.build().cell_w
    panel = Panel(*size, layout=layout)
    buttons = [(level, r) for level, r in panel.level_buttons().items()]
    buttons += [(DRIVER_BUTTONS[op], r) for op, r in panel.driver_buttons().items()]
    buttons += [(CAPTURE_LABEL, panel.capture_button())]
    buttons += [(VIEW_BUTTONS[v], r) for v, r in panel.view_buttons().items()]
    buttons += [(label, panel.expert_time_button()) for label in EXPERT_TIME_LABELS.values()]
    assert {b for b, _ in buttons} >= set(GROUP_LEVELS)
    for label, (_, _, w, _) in buttons:
        assert len(label) * cell_width() <= w - 2, (label, w)
    label_x = panel.slider_track()[0] - len("sensitivity") * cell_width() - 10   # where the renderer writes it
    assert label_x >= max(r[0] + r[2] for r in panel.level_buttons().values()) + 2
    rects = {tuple(r) for _, r in buttons}
    for a in rects:
        for b in rects - {a}:
            assert not _overlaps(a, (b[0], b[1], b[0] + b[2], b[1] + b[3])), (a, b)


def test_hud_text_never_overlaps_a_body_on_real_pairs(make_viewer):
    """Across the strike pair, in both layouts, with a directive, status lines, notice and the
    timeline: no HUD text or button (scene description) intersects a body's box; the en dash
    of a score not yet known is drawn."""
    from coach_live.viewer.sources import Timeline

    _, clip, fbs = strike_pair()
    for layout in ("side", "stacked"):
        v = make_viewer(SMALL, clip)
        v.state.layout = layout
        tl = Timeline(fbs, "compare")
        for fb in fbs[::40]:
            tl.scrub(fb.time_s - fbs[0].time_s)
            info = HudInfo()
            tl.fill(info)
            info.directive, info.rep_id, info.score, info.progress = "right arm: 8 cm higher", fb.rep_id, fb.score, 0.05
            img = v.draw(fb, info, tl)
            desc = v.describe()
            hud = [t["rect"] for t in desc["hud_text"] if t["kind"] == "hud"]
            hud += [b["rect"] for b in desc["hud_boxes"] if b["kind"] == "hud"]
            for b in desc["bodies"]:
                bad = [r for r in hud if _overlaps(r, b["bbox"])]
                assert not bad, (layout, fb.time_s, b, bad)
        line = next(t for t in desc["hud_text"] if t["text"].startswith("rep "))
        assert "score \u2013" in line["text"]
        x, y, _, h = line["rect"]
        k = line["text"].index("\u2013")
        cw = v.renderer.atlas.cell_w
        cell = img[int(y):int(y + h), int(x + k * cw):int(x + (k + 1) * cw)]
        assert (cell.min(axis=2) > 150).sum() >= 3          # the dash's white pixels


def test_recorded_timeline_marks_each_repetition(make_viewer):
    """A compare's timeline carries a tick at each repetition's start, at its time's place."""
    from coach_live.viewer.renderer import REP_TICK_RGBA
    from coach_live.viewer.sources import Timeline

    _, clip, fbs = strike_pair()
    tl = Timeline(fbs, "compare")
    assert len(tl.rep_marks) >= 3
    v = make_viewer(SMALL, clip)
    info = HudInfo()
    tl.fill(info)
    img = v.draw(fbs[0], info, tl)
    tx, ty, tw, th = Panel(*SMALL, layout="side").timeline_track()
    for start, end, score in tl.rep_marks:
        x = tx + tw * start / tl.duration
        assert np.allclose(rgb_at(img, (x, ty - 4), r=0), REP_TICK_RGBA[:3], atol=0.06), (start, x)
        assert end > start and np.isfinite(score)


# ----------------------------------------------------------------------------- live expert capture

class _Engine:
    """A real REP socket on loopback that answers every request with ``reply`` and keeps them,
    each after ``work_s`` (the engine's own work: building an expert takes seconds)."""

    def __init__(self, reply: dict, work_s: float = 0.0) -> None:
        self.work_s = work_s
        self.ctx = zmq.Context.instance()
        self.sock = self.ctx.socket(zmq.REP)
        port = self.sock.bind_to_random_port("tcp://127.0.0.1")
        self.endpoint = f"tcp://127.0.0.1:{port}"
        self.reply, self.requests = reply, []
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        poller = zmq.Poller()
        poller.register(self.sock, zmq.POLLIN)
        while not self._stop.is_set():
            if poller.poll(20):
                self.requests.append(json.loads(self.sock.recv()))
                if self._stop.wait(self.work_s):
                    break
                self.sock.send(json.dumps(self.reply).encode())

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2.0)
        self.sock.close(linger=0)


def _wait(cond, seconds: float = 5.0) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if cond():
            return True
        threading.Event().wait(0.01)
    return cond()


def test_key_x_sends_capture_expert_and_shows_the_reply(make_viewer, tmp_path):
    """X (and the capture button) send exactly ``{"cmd": "capture_expert", "performer", "name",
    "rep": -1}`` over the control socket; the name is shown at once, the engine's answer after."""
    from coach_live.viewer.sources import LiveSource

    name = "squat_pro_p1_093015"
    engine = _Engine({"ok": True, "name": name, "rep": 4})
    src = LiveSource(f"ipc://{tmp_path / 'feedback'}", "p1", control=engine.endpoint)
    try:
        src.engine_status = {"performers": {"p1": {"expert": "squat_pro"}}}
        state, info = ViewState.coach(), HudInfo()
        assert handle_key("X", state, None) == "capture_expert"
        now = time.strptime("2026-01-01 09:30:15", "%Y-%m-%d %H:%M:%S")
        request = ask_capture(src, info, now)
        assert request == {"cmd": "capture_expert", "performer": "p1", "name": name, "rep": -1}
        assert info.notice == f"capturing expert {name} ..."
        assert _wait(lambda: engine.requests) and engine.requests == [request]
        assert _wait(lambda: (src.fill(info), info.notice)[1] == f"expert {name} captured (repetition 4)")
        v = make_viewer(SMALL)
        joints, pose = real_pose()
        info.mode = "live"
        img = v.draw(feedback(joints, pose, pose), info, src)
        line = next(t for t in v.describe()["hud_text"] if t["text"] == info.notice)
        x, y, w, h = (int(c) for c in line["rect"])
        assert (img[y:y + h, x:x + w].max(axis=2) > 150).sum() > 50
        panel = Panel(*SMALL, layout="side")
        bx, by, bw, bh = panel.capture_button()
        assert panel.hit(bx + bw / 2, by + bh / 2, driver=True) == "capture"
        assert panel.hit(bx + bw / 2, by + bh / 2) is None     # a recording has no capture button
    finally:
        src.close()
        engine.close()
    engine = _Engine({"ok": False, "error": "no finished repetition yet"})
    src = LiveSource(f"ipc://{tmp_path / 'feedback2'}", "p1", control=engine.endpoint)
    try:
        info = HudInfo()
        ask_capture(src, info)
        assert _wait(lambda: (src.fill(info), info.notice)[1]
                     == "expert capture refused: no finished repetition yet")
    finally:
        src.close()
        engine.close()


def test_a_capture_that_takes_seconds_is_shown_captured_not_unanswered(tmp_path):
    """The engine answers the capture after 1.5 s (three times a setting's 0.5 s timeout): the
    viewer waits for it (``CAPTURE_TIMEOUT_S``) and shows "captured", never "not answering"."""
    from coach_live.viewer.sources import CAPTURE_TIMEOUT_S, LiveSource

    assert CAPTURE_TIMEOUT_S >= 10.0
    engine = _Engine({"ok": True, "name": "slow_p1", "rep": 2}, work_s=1.5)
    src = LiveSource(f"ipc://{tmp_path / 'feedback'}", "p1", control=engine.endpoint)
    seen = set()
    try:
        info = HudInfo()
        src.engine_status = {"performers": {"p1": {"expert": "slow"}}}
        assert ask_capture(src, info) is not None
        assert _wait(lambda: (src.fill(info), seen.add(info.notice), info.notice)[2]
                     == "expert slow_p1 captured (repetition 2)", 10.0), seen
        assert not any("not answering" in n for n in seen), seen
    finally:
        src.close()
        engine.close()


def test_capture_needs_a_live_view_and_a_performer():
    from coach_live.viewer.sources import Timeline

    joints, pose = real_pose()
    info = HudInfo()
    assert ask_capture(Timeline([feedback(joints, pose, pose)], "recorded"), info) is None
    assert "needs a live view" in info.notice
    assert capture_name("/data/experts/Golf Driver.npz", "P 2", time.strptime("13:04:05", "%H:%M:%S")) \
        == "golf_driver_p_2_130405"
    assert capture_name(None, "p1", time.strptime("13:04:05", "%H:%M:%S")) == "expert_p1_130405"


# ----------------------------------------------------------------------------- joint angles

def test_joint_angles_by_hand():
    """A right angle at the knee reads 90° of flexion, a straight arm 0°, a trunk leaning 30°
    forward 30°."""
    from coach_live.viewer.angles import angle

    joints = ("pelvis", "chest", "r_hip", "r_knee", "r_ankle", "r_shoulder", "r_elbow", "r_wrist")
    pose = np.array([[0, 1, 0], [0, 1 + np.cos(np.radians(30)), np.sin(np.radians(30))],
                     [0, 1, 0], [0, 0.5, 0.0], [0, 0.5, 0.5],
                     [0, 1.5, 0], [0, 1.2, 0], [0, 0.9, 0]], dtype=float)
    assert np.degrees(angle(joints, pose, "r_knee")) == pytest.approx(90.0)
    assert np.degrees(angle(joints, pose, "r_elbow")) == pytest.approx(0.0, abs=1e-6)
    assert np.degrees(angle(joints, pose, "trunk")) == pytest.approx(30.0)
    assert np.isnan(angle(joints, pose, "l_knee"))                       # no left leg here
    assert angle(joints, np.stack([pose, pose]), "r_knee").shape == (2,)


def test_the_joint_angle_readout_and_its_plot_on_a_real_squat(make_viewer):
    """At the bottom of the first asymmetric squat the picture is about a leg: the readout
    names that knee with the learner's and the expert's flexion (an independent computation
    from the feedback's poses), and plots both over the repetition so far."""
    from coach_live.viewer.renderer import GHOST_PLOT_RGBA

    _, clip, fbs = squat_pair()
    k = fbs.index(at(fbs, 1.55))
    v = make_viewer(WIDE, clip)
    for fb in fbs[:k]:                                        # what a playing view remembers
        v.recent.observe(fb)
    fb = fbs[k]
    img = v.draw(fb, HudInfo(mode="compare"))
    desc = v.describe()
    entry = desc["angle"]
    side = "r" if entry["joint"].startswith("r_") else "l"
    assert entry["joint"] == f"{side}_knee", entry

    def flexion(pose):
        hip, knee, ankle = (np.asarray(pose)[fb.joints.index(f"{side}_{j}")] for j in ("hip", "knee", "ankle"))
        a, b = hip - knee, ankle - knee
        return 180.0 - np.degrees(np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b)))

    assert entry["learner_deg"] == pytest.approx(flexion(fb.learner), abs=1e-6)
    assert entry["expert_deg"] == pytest.approx(flexion(fb.expert), abs=1e-6)
    assert 40 < entry["learner_deg"] < 140                    # a squat's knee, not a straight leg
    text = f"{entry['label']} {entry['learner_deg']:.0f}\u00b0  expert {entry['expert_deg']:.0f}\u00b0"
    assert text in desc["hud"]
    rep_start = next(f for f in fbs if f.rep_id == fb.rep_id)
    assert entry["samples"] == k - fbs.index(rep_start) + 1
    x, y, w, h = (int(round(c)) for c in entry["plot_rect"])
    plot = img[y:y + h, x:x + w].astype(float) / 255
    white = (plot.min(axis=2) > 0.85).sum()
    amber = (np.abs(plot - np.array(GHOST_PLOT_RGBA[:3])) < 0.12).all(axis=2).sum()
    assert white > 20 and amber > 20, (white, amber)


def test_the_readout_joint_is_selected_with_key_a_and_hips_read_through_the_thigh(make_viewer):
    """Key A cycles the readout: the arrows' joint, right knee, left knee, right hip, ... and
    back.  At the squat's bottom with the right hip selected the readout names it with the hip
    flexion of both (180° − the angle chest–hip–knee, computed here).  Without a selection a
    hip's or a thigh's arrow reads the hip, a leg's the knee, and a missing joint reads none."""
    from coach_live.viewer.angles import READOUT_ORDER, readout_for

    _, clip, fbs = squat_pair()
    k = fbs.index(at(fbs, 1.55))
    v = make_viewer(WIDE, clip)
    for fb in fbs[:k]:
        v.recent.observe(fb)
    fb = fbs[k]
    seen = []
    for _ in READOUT_ORDER:
        assert handle_key("A", v.state, v.camera) == "angle"
        seen.append(v.state.angle)
    assert seen == ["r_knee", "l_knee", "r_hip", "l_hip", "r_elbow", "l_elbow", "trunk", ""]
    v.state.angle = "r_hip"
    v.draw(fb, HudInfo(mode="compare"))
    entry = v.describe()["angle"]

    def hip_flexion(pose):
        chest, hip, knee = (np.asarray(pose)[fb.joints.index(j)] for j in ("chest", "r_hip", "r_knee"))
        a, b = chest - hip, knee - hip
        return 180.0 - np.degrees(np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b)))

    assert entry["joint"] == "r_hip" and entry["label"] == "right hip", entry
    assert entry["learner_deg"] == pytest.approx(hip_flexion(fb.learner), abs=1e-6)
    assert entry["expert_deg"] == pytest.approx(hip_flexion(fb.expert), abs=1e-6)
    assert 40 < entry["learner_deg"] < 140                    # a squat's hip, not a standing one
    joints = tuple(fb.joints)
    assert [readout_for("r_leg", joints, g) for g in ("r_thigh", "l_hip", "r_knee", "")] == \
        ["r_hip", "l_hip", "r_knee", "r_knee"]
    assert readout_for(None, joints, "", "trunk") == "trunk" and readout_for("r_leg", ("r_hip",), "r_thigh") is None


def test_side_by_side_is_the_default_on_a_wide_window():
    """``--layout auto``: side by side from 1.2 times as wide as high, else stacked; the coach's
    defaults: limb level, three arrows, the view from the plane of motion."""
    from coach_live.cli import view
    from coach_live.viewer.camera import OrbitCamera

    parser = argparse.ArgumentParser()
    view.add_arguments(parser)
    for size, layout in (("1280x720", "side"), ("800x640", "side"), ("700x700", "stacked"), ("600x900", "stacked")):
        state, camera = ViewState(), OrbitCamera()
        view._apply_view_options(state, camera, parser.parse_args(["--size", size]))
        assert state.layout == layout, size
        assert (state.level, state.top_arrows, camera.view) == ("limb", 3, "auto")
    state, camera = ViewState(), OrbitCamera()
    view._apply_view_options(state, camera, parser.parse_args(["--size", "1280x720", "--layout", "stacked",
                                                              "--view", "top", "--arrows", "0"]))
    assert (state.layout, camera.view, state.top_arrows) == ("stacked", "top", 0)


def test_recent_path_and_angle_series_equal_the_whole_memory_computation():
    """``Recent`` scans only the expert path's last PATH_SECONDS and grows the angle series
    frame by frame; its answers equal the direct computation over everything remembered (the
    path: every frame 0..PATH_SECONDS before; the series: every remembered frame of the
    repetition), on the real squat comparison and on it twice over as one 11 s repetition (so
    that the first second falls out of the 10 s memory)."""
    from dataclasses import replace

    from coach_live.viewer.angles import ANGLES, angle
    from coach_live.viewer.recent import KEEP_S, Recent
    from coach_live.viewer.scene import PATH_SECONDS

    _, _, fbs = squat_pair()
    span = fbs[-1].time_s + 0.01
    long = [replace(f, rep_id=0) for f in fbs] + [replace(f, rep_id=0, time_s=f.time_s + span) for f in fbs]
    joints = tuple(fbs[0].joints)
    leg = [joints.index(j) for j in ("r_hip", "r_knee", "r_ankle")]
    for seq in (fbs, long):
        recent, kept = Recent(), []
        for n, fb in enumerate(seq):
            recent.observe(fb)
            kept = [f for f in kept + [fb] if fb.time_s - f.time_s <= KEEP_S]
            if n % 9:
                continue
            path = np.array([np.asarray(f.expert)[leg].mean(axis=0) for f in kept
                             if 0.0 <= fb.time_s - f.time_s <= PATH_SECONDS])
            got = recent.expert_path(fb, leg, fb.expert_frame)
            assert (got is None and len(path) < 2) or np.array_equal(got, path), fb.time_s
            rep = [f for f in kept if f.rep_id == fb.rep_id]
            for name in ANGLES:
                want = np.column_stack([[f.time_s for f in rep], angle(joints, [f.learner for f in rep], name),
                                        angle(joints, [f.expert for f in rep], name)])
                np.testing.assert_array_equal(recent.angle_series(fb, name), want)
        assert kept[0].time_s > seq[0].time_s or seq is fbs


@pytest.mark.parametrize("which", ["--scene", "--snapshot"])
def test_an_unwritable_snapshot_or_scene_path_is_one_line_before_rendering(tmp_path, capsys, which):
    """``coach-live view --headless --snapshot PNG --scene JSON`` with one of the two paths
    unwritable (the scene's folder is a file; the snapshot's name is a folder): exit 2, one
    stderr line naming the option and the path, nothing on stdout, and no picture written (the
    paths are checked before anything is loaded or drawn)."""
    from coach_live.cli import main
    from coach_live.paths import bundled_data_dir

    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder\n")
    (tmp_path / "a_folder").mkdir()
    png, js = tmp_path / "ok.png", tmp_path / "ok.json"
    if which == "--scene":
        js = blocker / "scene.json"
    else:
        png = tmp_path / "a_folder"
    data = str(bundled_data_dir() / "cmu_02_05.c3d")
    code = main(["view", "--compare", data, data, "--headless", "--snapshot", str(png), "--scene", str(js)])
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 2 and out == "" and len(lines) == 1, err
    assert lines[0].startswith(f"coach-live view: error: cannot write {which} ") and str(blocker if which == "--scene"
                                                                                     else png) in lines[0], lines
    assert not (tmp_path / "ok.png").exists() and not (tmp_path / "ok.json").exists()
