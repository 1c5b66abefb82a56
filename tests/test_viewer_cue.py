"""The between-repetitions cue: one banner and one arrow instead of per-joint arrows (real
offscreen GL; the cue travels through the real wire codec and a session file)."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from _viewer_util import feedback, green_mask, in_viewport, is_green, real_pose, rgb_at, SIZE
from coach_live.viewer.camera import OrbitCamera
from coach_live.viewer.scene import ViewState, build_scene

CUE = "1.2 m back to the start"
AWAY = np.array([1.2, 0.0, 0.0])  # the learner stands 1.2 m to the expert's start pose's side


@pytest.fixture
def viewer(gl):
    gl.state, gl.camera = ViewState(), OrbitCamera()
    gl.camera.follow = False
    return gl


def _between_reps(cue: str = CUE):
    """Feedback between repetitions: the expert holds its start pose, the learner stands AWAY
    from it with the right wrist also off (a per-joint difference that must not be drawn)."""
    joints, start_pose = real_pose()
    learner = start_pose + AWAY
    learner[joints.index("r_wrist")] += np.array([0.0, 0.3, 0.0])
    fb = feedback(joints, start_pose, learner)
    fb.cue = cue
    return fb


def _cue_pixels(img: np.ndarray, rect) -> int:
    """Pixels in ``rect`` of the cue's light cyan (anti-aliased glyph edges: by hue, not value)."""
    x, y, w, h = (int(round(v)) for v in rect)
    f = img[y:y + h, x:x + w].astype(float) / 255
    return int(((f[..., 2] > 0.45) & (f[..., 2] > f[..., 0] + 0.2) & (f[..., 1] > f[..., 0] + 0.15)).sum())


def test_a_cue_replaces_the_joint_arrows_by_one_arrow_from_the_root():
    """The cue arrow starts at the learner's pelvis and ends at the expert's (−1.2 m along x);
    the wrist's own difference gets no arrow.  Without the cue: the per-joint arrows."""
    fb = _between_reps()
    pelvis = fb.joints.index("pelvis")
    scene = build_scene(fb, ViewState())
    assert scene.cue == CUE and [a.name for a in scene.learner_arrows] == ["cue"]
    np.testing.assert_allclose(scene.learner_arrows[0].origin, fb.learner[pelvis])
    np.testing.assert_allclose(scene.learner_arrows[0].vector, -AWAY, atol=1e-12)
    fb.cue = ""
    assert len(build_scene(fb, ViewState()).learner_arrows) == len(fb.joints)
    fb.cue = CUE
    assert build_scene(fb, ViewState(sensitivity=1.5)).learner_arrows == []   # shorter than the sensitivity


def test_the_cue_is_drawn_as_a_banner_and_one_green_arrow(viewer):
    fb = _between_reps()
    img = viewer.draw(fb)
    band, _, scale = viewer.renderer.cue_banner(SIZE, viewer.state, CUE)
    assert scale > 1.4 and _cue_pixels(img, band) > 200                 # large cyan text on the band
    x, y, w, h = (int(round(v)) for v in band)
    dark = img[y:y + h, x:x + w].astype(float).mean()
    fb.cue = ""
    plain = viewer.draw(fb)
    assert _cue_pixels(plain, band) == 0 and plain[y:y + h, x:x + w].astype(float).mean() > dark
    # one arrow, along the projected pelvis → expert pelvis; none at the displaced wrist
    fb.cue = CUE
    lv = viewer.renderer.views["learner"]
    pelvis, wrist = fb.joints.index("pelvis"), fb.joints.index("r_wrist")
    start, end = lv.project(np.array([fb.learner[pelvis], fb.expert[pelvis]]))
    for f in (0.3, 0.5, 0.7):
        assert is_green(rgb_at(img, start + f * (end - start))), f
    ws, we = lv.project(np.array([fb.learner[wrist], fb.learner[wrist] + fb.diff[wrist]]))
    assert is_green(rgb_at(plain, ws + 0.6 * (we - ws))) and not is_green(rgb_at(img, ws + 0.6 * (we - ws)))
    greens = in_viewport(green_mask(img), lv.viewport)
    assert greens.sum() < in_viewport(green_mask(plain), lv.viewport).sum()


def test_a_cue_from_the_wire_shows_in_the_view_cli(gl, tmp_path):
    """Encoded by the wire codec, recorded in a session and played by ``coach-live view
    --headless``: the banner is where the renderer puts it."""
    from PIL import Image

    from coach_live import wire
    from coach_live.cli import view
    from coach_live.io.session import SessionWriter

    path = tmp_path / "between.session"
    with SessionWriter(path) as w:
        w.write(1, wire.encode_feedback(_between_reps()))
    parser = argparse.ArgumentParser()
    view.add_arguments(parser)
    out = tmp_path / "cue.png"
    assert view.run(parser.parse_args(["--session", str(path), "--headless", "--snapshot", str(out),
                                       "--size", f"{SIZE[0]}x{SIZE[1]}"])) == 0
    img = np.asarray(Image.open(out).convert("RGB"))
    band, _, _ = gl.renderer.cue_banner(SIZE, ViewState.coach(), CUE)   # the CLI's default layout
    assert _cue_pixels(img, band) > 200
