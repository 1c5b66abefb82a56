"""Helpers for the viewer tests: a real pose, Feedback built around it, and pixel probes."""

from __future__ import annotations

import time

import numpy as np
import pytest

from coach_live.model import JOINTS, TIMING_OK, Feedback
from coach_live.paths import bundled_data_dir

#: A standing pose (m, Y up), used only when the formats layer cannot load the real recording yet.
_STANDING = {
    "chest": (0, 1.40, 0), "head": (0, 1.68, 0.02),
    "r_shoulder": (-0.19, 1.45, 0), "r_elbow": (-0.24, 1.17, 0), "r_wrist": (-0.26, 0.92, 0.02), "r_hand": (-0.27, 0.84, 0.03),
    "l_shoulder": (0.19, 1.45, 0), "l_elbow": (0.24, 1.17, 0), "l_wrist": (0.26, 0.92, 0.02), "l_hand": (0.27, 0.84, 0.03),
    "pelvis": (0, 0.98, 0), "r_hip": (-0.1, 0.95, 0), "r_knee": (-0.11, 0.52, 0.02), "r_ankle": (-0.12, 0.09, 0),
    "r_heel": (-0.12, 0.04, -0.06), "r_toe": (-0.12, 0.03, 0.13), "l_hip": (0.1, 0.95, 0), "l_knee": (0.11, 0.52, 0.02),
    "l_ankle": (0.12, 0.09, 0), "l_heel": (0.12, 0.04, -0.06), "l_toe": (0.12, 0.03, 0.13),
}


def real_pose(frame: int = 0) -> tuple[tuple[str, ...], np.ndarray]:
    """Joint centres of one frame of the bundled CMU 02_05 trial, centred on the floor origin."""
    try:
        from coach_live.io import load_motion
    except ImportError:
        return JOINTS, np.array([_STANDING[j] for j in JOINTS], dtype=np.float64)
    m = load_motion(bundled_data_dir() / "cmu_02_05.c3d")
    pos = m.positions[frame].copy()
    ok = np.isfinite(pos).all(axis=1)
    centre = pos[ok].mean(axis=0)
    pos[:, 0] -= centre[0]
    pos[:, 2] -= centre[2]
    return tuple(m.joints), pos


def feedback(joints: tuple[str, ...], expert: np.ndarray, learner: np.ndarray, *, timing=None, tempo=None,
             velocity=None, seq: int = 0) -> Feedback:
    """A Feedback as the engine would send it for this expert/learner pair (diff = expert - learner)."""
    n = len(joints)
    diff = expert - learner
    return Feedback(performer_id="p1", seq=seq, frame=seq, time_s=seq / 120.0, capture_ns=0, expert_frame=seq,
                    joints=tuple(joints), learner=learner, expert=expert,
                    expert_velocity=np.zeros((n, 3)) if velocity is None else velocity,
                    diff=diff, distance=np.linalg.norm(diff, axis=1),
                    tempo=np.ones(n) if tempo is None else np.asarray(tempo, float),
                    timing=np.full(n, TIMING_OK) if timing is None else np.asarray(timing),
                    enabled=np.ones(n, dtype=bool))


def for_up_to(seconds: float):
    """Loop iterations until ``seconds`` have passed: the hang guard of a polling loop, which
    stops as soon as what it waits for is there (a loaded machine may take a while)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        yield


def rgb_at(img: np.ndarray, xy: np.ndarray, r: int = 1) -> np.ndarray:
    """Mean colour (0..1) of a (2r+1)^2 patch around window pixel xy."""
    x, y = int(round(xy[0])), int(round(xy[1]))
    patch = img[max(0, y - r):y + r + 1, max(0, x - r):x + r + 1].reshape(-1, 3)
    return patch.mean(axis=0) / 255.0


def is_green(c: np.ndarray) -> bool:
    return bool(c[1] > c[0] + 0.25 and c[1] > c[2] + 0.25)


def green_mask(img: np.ndarray) -> np.ndarray:
    f = img.astype(np.float64) / 255.0
    return (f[..., 1] > f[..., 0] + 0.25) & (f[..., 1] > f[..., 2] + 0.25)


def in_viewport(mask: np.ndarray, vp: tuple[int, int, int, int]) -> np.ndarray:
    x, y, w, h = vp
    return mask[y:y + h, x:x + w]


#: The size of the offscreen viewer the rendering tests share (the ``gl`` fixture in conftest.py).
SIZE = (800, 640)


def offscreen_viewer(size: tuple[int, int] = SIZE):
    """An offscreen viewer of ``size`` (EGL on Mesa), or skip with the reason none can be made."""
    from coach_live.viewer.headless import HeadlessError, OffscreenViewer

    try:
        return OffscreenViewer(size)
    except HeadlessError as exc:
        pytest.skip(str(exc))


def without_overlays(mask: np.ndarray, description: dict) -> np.ndarray:
    """``mask`` with the legend's swatches and the arrow length labels (coloured like the
    arrows on purpose) cleared, from the frame's scene description."""
    out = mask.copy()
    rects = [e["rect"] for e in description["legend"]]
    rects += [a["label_rect"] for a in description["arrows"] if "label_rect" in a]
    for x, y, w, h in rects:
        out[max(0, int(y) - 2):int(y + h) + 3, max(0, int(x) - 3):int(x + w) + 4] = False
    return out


def draw_recorded_at(viewer, timeline, seconds: float):
    """Draw a recording (a ``sources.Timeline``) paused at ``seconds`` as the window would, its
    HUD filled from it: (feedback shown, pixels, scene description)."""
    from coach_live.viewer.hud import HudInfo

    timeline.scrub(seconds)
    fb = timeline.poll(0.0)
    info = HudInfo()
    timeline.fill(info)
    img = viewer.draw(fb, info, timeline)
    return fb, img, viewer.describe()


def write_session(path, expert_file, feedbacks) -> None:
    """A session file as the recorder writes one: the engine's status naming ``expert_file``
    (a stored expert) for performer p1, then every Feedback of ``feedbacks`` in order."""
    from coach_live import wire
    from coach_live.io.session import SessionWriter

    with SessionWriter(path) as w:
        w.write(1, wire.encode_status("engine", {"performers": {"p1": {"expert": str(expert_file)}}}))
        for k, fb in enumerate(feedbacks):
            w.write(10 + k, wire.encode_feedback(fb))
