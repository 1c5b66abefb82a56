"""Pixel tests of the viewer's renderer on a real offscreen GL context (Mesa EGL).

Each test builds Feedback around a real pose, renders it, reads the pixels back and checks
them at the positions the renderer's own camera projects the joints to.
"""

from __future__ import annotations

import numpy as np
import pytest

from _viewer_util import feedback, for_up_to, green_mask, in_viewport, is_green, real_pose, rgb_at, without_overlays, SIZE
from coach_live.model import TIMING_FAST, TIMING_SLOW
from coach_live.viewer.camera import OrbitCamera
from coach_live.viewer.hud import HudInfo
from coach_live.viewer.scene import BODY_RGB, ViewState



@pytest.fixture
def viewer(gl):
    gl.state = ViewState()
    gl.camera = OrbitCamera()
    return gl


@pytest.fixture(scope="module")
def pose():
    return real_pose()


def _bg(img, vp):
    x, y, w, h = vp
    return img[y + 5, x + w - 5] / 255.0


def test_mannequins_and_ghost_at_projected_positions(viewer, pose):
    joints, expert = pose
    learner = expert + np.array([0.5, 0.0, 0.0])   # whole body beside the expert: ghost stands apart
    viewer.state.sensitivity = 10.0                  # no arrows over the bodies
    viewer.camera.follow = False
    img = viewer.draw(feedback(joints, expert, learner))
    head = joints.index("head")
    ev, lv = viewer.renderer.views["expert"], viewer.renderer.views["learner"]
    body = rgb_at(img, ev.project(expert[head])[0])
    assert np.abs(body - body.mean()).max() < 0.12 and body.mean() > 0.3, body  # grey-beige, lit
    assert np.abs(rgb_at(img, lv.project(learner[head])[0]) - body).max() < 0.12
    ghost = rgb_at(img, lv.project(expert[head])[0])
    bg = _bg(img, lv.viewport)
    assert ghost[0] > ghost[2] + 0.15 and ghost.sum() > bg.sum() + 0.3, (ghost, bg)  # translucent amber
    # where the expert view has no body (the learner's place), it shows the floor or background
    empty = rgb_at(img, ev.project(learner[head])[0])
    assert empty.sum() < body.sum() - 0.6


def test_ghost_is_one_translucent_surface(viewer, pose, monkeypatch):
    """Over the background the ghost is its near surface alone, blended once: mid-bone (where
    no other part overlaps) the background shows through it by 1 - alpha; the bone's far side,
    were back faces drawn, would blend a second layer and leave (1 - alpha)^2.  Found from two
    renders that differ only in the background."""
    from coach_live.viewer import renderer as R
    from coach_live.viewer.scene import GHOST_RGBA

    joints, expert = pose
    learner = expert + np.array([0.5, 0.0, 0.0])
    viewer.state.sensitivity = 10.0
    viewer.camera.follow = False
    fb = feedback(joints, expert, learner)
    images = []
    for bg in ((0.0, 0.0, 0.0), (0.6, 0.6, 0.6)):
        monkeypatch.setattr(R, "BACKGROUND", bg)
        images.append(viewer.draw(fb).astype(np.float64) / 255.0)
    lv = viewer.renderer.views["learner"]
    bones = [("r_knee", "r_ankle"), ("l_knee", "l_ankle")]  # the shins: nothing else on their line of sight
    spot = lv.project(np.array([(expert[joints.index(a)] + expert[joints.index(b)]) / 2 for a, b in bones]))
    through = [float(np.median((images[1] - images[0])[int(round(y)), int(round(x))]) / 0.6) for x, y in spot]
    assert np.allclose(through, 1.0 - GHOST_RGBA[3], atol=0.04), through


def test_green_arrow_starts_at_displaced_joint_and_points_along_it(viewer, pose):
    joints, expert = pose
    learner = expert.copy()
    w = joints.index("r_wrist")
    learner[w] += np.array([-0.35, 0.15, 0.0])
    img = viewer.draw(feedback(joints, expert, learner))
    lv = viewer.renderer.views["learner"]
    start, end = lv.project(np.array([learner[w], expert[w]]))
    for f in (0.35, 0.5, 0.65, 0.8):
        assert is_green(rgb_at(img, start + f * (end - start))), f
    behind = lv.project(learner[w] - 0.6 * (expert[w] - learner[w]))[0]
    assert not is_green(rgb_at(img, behind, r=2))
    greens = without_overlays(green_mask(img), viewer.describe())
    assert not in_viewport(greens, viewer.renderer.views["expert"].viewport).any()
    # the arrow is the only green (but for its legend swatch and length label): its pixels lie
    # near the projected segment
    ys, xs = np.nonzero(in_viewport(greens, lv.viewport))
    pts = np.stack([xs + lv.viewport[0], ys + lv.viewport[1]], axis=1).astype(float)
    d = end - start
    t = np.clip(((pts - start) @ d) / (d @ d), 0, 1)
    off = np.linalg.norm(pts - (start + t[:, None] * d), axis=1)
    assert len(pts) > 50 and np.percentile(off, 95) < 15


def test_timing_colours_fast_red_slow_blue(viewer, pose):
    joints, expert = pose
    n = len(joints)
    timing, tempo = np.zeros(n, int), np.ones(n)
    for side, code, ratio in (("r", TIMING_FAST, 1.8), ("l", TIMING_SLOW, 0.55)):
        for part in ("elbow", "wrist", "hand"):
            timing[joints.index(f"{side}_{part}")] = code
            tempo[joints.index(f"{side}_{part}")] = ratio
    viewer.state.sensitivity = 10.0
    img = viewer.draw(feedback(joints, expert, expert.copy(), timing=timing, tempo=tempo))
    lv = viewer.renderer.views["learner"]
    r_mid = lv.project((expert[joints.index("r_elbow")] + expert[joints.index("r_wrist")]) / 2)[0]
    l_mid = lv.project((expert[joints.index("l_elbow")] + expert[joints.index("l_wrist")]) / 2)[0]
    red, blue = rgb_at(img, r_mid, r=0), rgb_at(img, l_mid, r=0)
    assert red[0] > red[1] + 0.25 and red[0] > red[2] + 0.25, red
    assert blue[2] > blue[0] + 0.25 and blue[2] > blue[1] + 0.1, blue
    # a stronger tempo error gives a stronger colour
    tempo2 = np.where(timing == TIMING_FAST, 1.2, tempo)
    img2 = viewer.draw(feedback(joints, expert, expert.copy(), timing=timing, tempo=tempo2))
    weak = rgb_at(img2, r_mid, r=0)
    assert (red[0] - red[2]) > (weak[0] - weak[2]) + 0.05
    # the torso stays body-coloured; the expert view is never tinted
    torso = rgb_at(img, lv.project((expert[joints.index("chest")] + expert[joints.index("pelvis")]) / 2)[0], r=0)
    assert np.abs(torso / max(torso.max(), 1e-6) - BODY_RGB / BODY_RGB.max()).max() < 0.15


def test_raising_sensitivity_above_arrow_length_removes_it(viewer, pose):
    joints, expert = pose
    learner = expert.copy()
    learner[joints.index("l_wrist")] += np.array([0.2, 0.0, 0.0])
    fb = feedback(joints, expert, learner)
    vp = lambda: viewer.renderer.views["learner"].viewport  # noqa: E731
    greens = lambda: in_viewport(without_overlays(green_mask(viewer.draw(fb)), viewer.describe()), vp()).sum()  # noqa: E731
    viewer.state.sensitivity = 0.15
    assert greens() > 50
    viewer.state.sensitivity = 0.25
    assert greens() == 0


def test_aggregation_turns_joint_arrows_into_one_limb_arrow(viewer, pose):
    from coach_live.viewer.scene import build_scene
    joints, expert = pose
    learner = expert.copy()
    arm = [joints.index(j) for j in ("r_shoulder", "r_elbow", "r_wrist", "r_hand")]
    learner[arm] += np.array([-0.3, 0.0, 0.0])
    fb = feedback(joints, expert, learner)
    viewer.state.sensitivity = 0.05
    assert sorted(a.name for a in build_scene(fb, viewer.state).learner_arrows) == \
        ["r_elbow", "r_hand", "r_shoulder", "r_wrist"]
    viewer.state.level = "limb"
    arrows = build_scene(fb, viewer.state).learner_arrows
    assert [a.name for a in arrows] == ["r_arm"]
    np.testing.assert_allclose(arrows[0].origin, learner[arm].mean(axis=0))
    img = viewer.draw(fb)
    lv = viewer.renderer.views["learner"]
    start, end = lv.project(np.array([arrows[0].origin, arrows[0].origin + arrows[0].vector]))
    assert is_green(rgb_at(img, start + 0.6 * (end - start)))
    # the per-joint arrow of the hand is gone at limb level
    hs, he = lv.project(np.array([learner[arm[3]], expert[arm[3]]]))
    hand_mid = hs + 0.6 * (he - hs)
    assert not is_green(rgb_at(img, hand_mid)) or np.linalg.norm(hand_mid - (start + 0.6 * (end - start))) < 20


def test_pick_on_projected_joint_toggles_its_arrow(viewer, pose):
    joints, expert = pose
    learner = expert.copy()
    e = joints.index("r_elbow")
    learner[e] += np.array([0.0, 0.0, 0.25])
    fb = feedback(joints, expert, learner)
    viewer.draw(fb)
    lv = viewer.renderer.views["learner"]
    px = lv.project(learner[e])[0]
    assert viewer.renderer.pick(*px) == ("learner", "r_elbow")
    assert viewer.state.toggle_joint("r_elbow", joints) == "r_elbow"
    greens = lambda: in_viewport(without_overlays(green_mask(viewer.draw(fb)), viewer.describe()), lv.viewport).sum()  # noqa: E731
    assert greens() == 0
    viewer.state.toggle_joint("r_elbow", joints)
    assert greens() > 50


def test_no_data_shows_the_reason(viewer):
    blank = viewer.draw(None, HudInfo())
    img = viewer.draw(None, HudInfo(connection="waiting for data on tcp://127.0.0.1:5561"))
    band = slice(SIZE[1] // 2 - 60, SIZE[1] // 2 + 20)
    f = img[band].astype(float) / 255
    orange = (f[..., 0] > 0.8) & (f[..., 1] > 0.5) & (f[..., 2] < 0.5)
    assert orange.sum() > 200
    fb0 = blank[band].astype(float) / 255
    assert ((fb0[..., 0] > 0.8) & (fb0[..., 1] > 0.5) & (fb0[..., 2] < 0.5)).sum() == 0


@pytest.mark.parametrize("factor,code", [(0.6, TIMING_FAST), (1.6, TIMING_SLOW)])
def test_time_stretched_learner_through_the_engine_is_shaded(viewer, factor, code):
    """The real engine on a sped-up (slowed-down) copy of the strike flags the moving arm too fast
    (too slow); the renderer shades exactly those parts red (blue)."""
    from dataclasses import replace

    from coach_live.cli.demo import first_strike
    from coach_live.engine.expert import Expert
    from coach_live.engine.offline import compare_motion
    from coach_live.io import load_motion
    from coach_live.model import Skeleton
    from coach_live.paths import bundled_data_dir

    m = load_motion(bundled_data_dir() / "cmu_02_05.c3d")
    start, stop = first_strike(m.times, m.joint("r_hand"), m.rate_hz)
    expert = Expert.build(m, "strike", start=start, stop=stop)
    part = m.slice_time(start, stop)
    fbs = compare_motion(expert, replace(part, times=part.times * factor))
    arm = [fbs[0].joints.index(j) for j in ("r_elbow", "r_wrist", "r_hand")]
    fb = max(fbs, key=lambda f: int((np.asarray(f.timing)[arm] == code).sum()))
    assert (np.asarray(fb.timing)[arm] == code).any()
    viewer.state.sensitivity, viewer.state.show_ghost = 10.0, False
    img = viewer.draw(fb)
    lv = viewer.renderer.views["learner"]
    hits, wrong = 0, 0
    idx = {j: i for i, j in enumerate(fb.joints)}
    for parent, child in Skeleton(fb.joints).bones():
        if fb.timing[idx[child]] != code or child not in ("r_elbow", "r_wrist", "r_hand"):
            continue
        c = rgb_at(img, lv.project((fb.learner[idx[parent]] + fb.learner[idx[child]]) / 2)[0], r=0)
        red = c[0] > 1.5 * c[1] and c[0] > 1.5 * c[2]      # hue, not brightness: parts may be in shadow
        blue = c[2] > 1.4 * c[0] and c[2] > 1.2 * c[1]
        hits += red if code == TIMING_FAST else blue
        wrong += blue if code == TIMING_FAST else red
    assert hits >= 1 and wrong == 0


def test_show_draws_a_source_frame_as_draw_does(viewer, pose):
    """``show`` (the paced loop's frame) renders the same picture as a snapshot of that Feedback."""
    from coach_live.viewer.sources import Timeline

    joints, expert = pose
    learner = expert.copy()
    learner[joints.index("r_wrist")] += np.array([0.0, 0.0, 0.3])
    fb = feedback(joints, expert, learner)
    info = HudInfo()
    assert viewer.show(Timeline([fb], "recorded"), info) is fb
    shown = np.frombuffer(viewer.fbo.read(components=3, alignment=1), dtype=np.uint8).reshape(SIZE[1], SIZE[0], 3)[::-1]
    snap = viewer.draw(fb, info)
    assert green_mask(snap).sum() > 50 and np.array_equal(shown, snap)


def test_paced_loop_shows_every_live_feedback_it_is_sent(viewer, pose, tmp_path):
    """The headless loop over a real ZeroMQ socket: each message sent (spaced out, so none is
    conflated away) is drawn by some frame, in order, and the last one stays on screen."""
    import time

    from coach_live.runtime.bus import Publisher
    from coach_live.viewer.sources import LiveSource

    joints, expert = pose
    ep = f"ipc://{tmp_path / 'feedback'}"
    pub = Publisher(ep, bind=True)
    src = LiveSource(ep, "p1")
    fbs = [feedback(joints, expert, expert + 0.01 * k, seq=k) for k in range(6)]
    try:
        for _ in for_up_to(30.0):                  # until the subscription has joined
            pub.send_feedback(fbs[0])
            if src.wait(0.01) and src.poll() is not None:
                break
        assert src.current is not None
        seen: list[int] = []
        k = 1

        def on_frame(_start_ns: int, fb) -> None:
            nonlocal k
            seen.append(fb.seq)
            if fb.seq == k - 1 and k < len(fbs):   # the previous one is on screen: send the next
                pub.send_feedback(fbs[k])
                k += 1

        frames = viewer.run(src, 2.0, on_frame)
    finally:
        src.close()
        pub.close()
    assert frames == len(seen) > 0
    assert sorted(set(seen)) == list(range(len(fbs))) and seen == sorted(seen), seen
