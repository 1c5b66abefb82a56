"""The expert in its own time: which expert frame the expert view shows, the learner's lag, the
toggle, and the pictures (real offscreen GL, the real engine, real ZeroMQ)."""

from __future__ import annotations

import argparse
import itertools
from dataclasses import replace

import numpy as np
import pytest

from _viewer_util import SIZE, feedback, for_up_to, real_pose, rgb_at, write_session
from coach_live.model import RepetitionEvent
from coach_live.viewer.camera import OrbitCamera
from coach_live.viewer.controls import Panel, handle_key
from coach_live.viewer.hud import HudInfo
from coach_live.viewer.owntime import ExpertClip, ExpertTime, lag_text
from coach_live.viewer.scene import ViewState, build_scene
from coach_live.viewer.sources import RepAnchors, Timeline

RATE = 100.0
STEP = np.array([0.02, 0.0, 0.0])  # the synthetic expert walks 2 cm along x per frame


@pytest.fixture
def viewer(gl):
    gl.state, gl.camera, gl.expert_time = ViewState(), OrbitCamera(), ExpertTime()
    gl.camera.follow = False
    return gl


@pytest.fixture(scope="module")
def clip():
    """100 frames at 100 Hz of a real pose moved STEP per frame: frame k is recognisable."""
    joints, pose = real_pose()
    positions = pose[None] + np.arange(100)[:, None, None] * STEP
    return ExpertClip(joints, positions, np.zeros_like(positions), RATE)


def _fb(clip: ExpertClip, time_s: float, expert_frame: int, rep_id: int = 3, events=()):
    """Feedback with the aligned expert at ``expert_frame`` and the learner standing on it."""
    pose = clip.positions[expert_frame]
    fb = feedback(clip.joints, pose, pose.copy(), seq=int(round(time_s * RATE)))
    fb.time_s, fb.expert_frame, fb.rep_id, fb.events = time_s, expert_frame, rep_id, list(events)
    return fb


def _slow_repetition(clip: ExpertClip) -> list:
    """Repetition 3 starts at 2.0 s, aligned to expert frame 10; at 2.5 s the learner has reached
    frame 40 (0.3 s of expert motion in 0.5 s: slower than the expert); it ends at 2.7 s."""
    start = RepetitionEvent("p1", 3, "start", 2.0, 2.0)
    end = RepetitionEvent("p1", 3, "end", 2.7, 2.0, 2.7, 0.1, 80.0)
    return [_fb(clip, 2.0, 10, events=[start]), _fb(clip, 2.5, 40), _fb(clip, 2.6, 45), _fb(clip, 2.7, 50, events=[end])]


def test_own_time_shows_the_hand_computed_frame_and_the_learner_behind(clip):
    """Own clock: frame 10 + round((2.5 − 2.0) · 100) = 60; the learner's aligned frame 40 is
    (40 − 10) / 100 = 0.3 s in, against 0.5 s on the expert's clock: 0.2 s behind."""
    fbs = _slow_repetition(clip)
    tl = Timeline(fbs, "recorded")
    own, text = ExpertTime(clip).choose(fbs[1], tl)
    assert own.frame == 60 and own.lag_s == pytest.approx(0.2) and text == "own time: learner 0.2 s behind"
    np.testing.assert_array_equal(own.pose.positions, clip.positions[60])
    scene = build_scene(fbs[1], ViewState(), own.pose)
    np.testing.assert_array_equal(scene.expert.centres, clip.positions[60])   # the expert view: own time
    np.testing.assert_array_equal(scene.ghost.centres, clip.positions[40])    # the ghost stays aligned
    np.testing.assert_array_equal(build_scene(fbs[1], ViewState()).expert.centres, clip.positions[40])
    # the start itself reads on time; after the end event own time rests until the next start
    assert ExpertTime(clip).choose(fbs[0], tl)[0].lag_s == 0.0
    assert ExpertTime(clip).choose(fbs[3], tl) == (None, "own time: waiting for a repetition to start")
    # the expert's clock holds its last frame when the learner is still going after it finished
    late = _fb(clip, 4.0, 70)
    assert ExpertTime(clip).choose(late, Timeline([fbs[0], late], "recorded"))[0].frame == 99


def test_lag_text_sign_and_rounding():
    assert lag_text(0.26) == "own time: learner 0.3 s behind"
    assert lag_text(-1.04) == "own time: learner 1.0 s ahead"
    assert lag_text(0.04) == lag_text(-0.04) == "own time: learner on time"


def test_rep_anchors_from_events_alone_and_with_their_feedback(clip):
    """A start that came only over the event socket anchors at the next feedback of that
    repetition; its end (over the socket too) closes it; a start inside a feedback anchors there."""
    a = RepAnchors()
    a.event(RepetitionEvent("p1", 5, "start", 1.0, 1.0))
    assert a.feedback(_fb(clip, 0.99, 30, rep_id=4)) is None          # still the previous repetition
    assert a.feedback(_fb(clip, 1.02, 12, rep_id=5)) == (1.02, 12)
    a.event(RepetitionEvent("p1", 5, "start", 1.0, 1.0))               # the same start, late: no change
    assert a.anchor(_fb(clip, 1.2, 30, rep_id=5)) == (1.02, 12)
    a.event(RepetitionEvent("p1", 5, "end", 1.5, 1.0, 1.5, 0.1, 90.0))
    assert a.anchor(_fb(clip, 1.5, 60, rep_id=5)) is None
    assert a.feedback(_fb(clip, 1.6, 2, rep_id=6, events=[RepetitionEvent("p1", 6, "start", 1.61, 1.61)])) == (1.6, 2)


def test_the_key_and_the_button_toggle_the_expert_time(viewer, clip):
    state = ViewState()
    assert state.expert_time == "aligned"
    assert handle_key("E", state, OrbitCamera()) == "expert_time" and state.expert_time == "own"
    handle_key("E", state, OrbitCamera())
    assert state.expert_time == "aligned"
    panel = Panel(*SIZE)
    bx, by, bw, bh = panel.expert_time_button()
    assert panel.hit(bx + bw / 2, by + bh / 2) == "expert_time"
    tx, _, tw, _ = panel.slider_track()
    assert tx + tw < bx - 100                                   # the slider leaves the button room
    # the button lights up when own time is on
    viewer.expert_time = ExpertTime(clip)
    off = viewer.draw(_slow_repetition(clip)[1])
    viewer.state.toggle_expert_time()
    on = viewer.draw(_slow_repetition(clip)[1])
    corner = np.array([bx + 3, by + 3])
    assert rgb_at(on, corner)[2] > rgb_at(off, corner)[2] + 0.3


def test_own_time_snapshot_moves_the_expert_view_only_and_shows_the_lag(viewer, clip):
    """The same feedback drawn aligned and in own time: the expert view's head moves from the
    aligned frame's projected position to the own-time frame's; the learner view is the same
    picture; the indicator appears, in the 'behind' colour."""
    from coach_live.viewer.renderer import BEHIND_RGBA

    fbs = _slow_repetition(clip)
    tl = Timeline(fbs, "recorded")
    viewer.expert_time = ExpertTime(clip)
    head = clip.joints.index("head")
    info = HudInfo()
    aligned = viewer.draw(fbs[1], info, tl)
    assert info.expert_time == ""
    ev = viewer.renderer.views["expert"]
    at_aligned, at_own = ev.project(np.array([clip.positions[40, head], clip.positions[60, head]]))
    viewer.state.expert_time = "own"
    own = viewer.draw(fbs[1], info, tl)
    assert info.expert_time == "own time: learner 0.2 s behind" and info.expert_lag_s == pytest.approx(0.2)
    bright = lambda img, xy: rgb_at(img, xy, r=2).mean()  # noqa: E731
    assert bright(aligned, at_aligned) > bright(aligned, at_own) + 0.15    # head where aligned puts it
    assert bright(own, at_own) > bright(own, at_aligned) + 0.15            # now where its own clock does
    lx, ly, lw, lh = viewer.renderer.views["learner"].viewport
    assert np.array_equal(aligned[ly:ly + lh, lx:lx + lw], own[ly:ly + lh, lx:lx + lw])
    x, y = viewer.renderer.indicator_at(SIZE, viewer.state, info.expert_time)
    box = own[int(y):int(y) + 26, int(x):].astype(float) / 255
    behind = np.linalg.norm(box - np.array(BEHIND_RGBA[:3]), axis=2) < 0.2
    assert behind.sum() > 40
    assert not (np.linalg.norm(aligned[int(y):int(y) + 26, int(x):].astype(float) / 255
                               - np.array(BEHIND_RGBA[:3]), axis=2) < 0.2).any()


def test_an_expert_the_viewer_cannot_load_is_said_on_screen(clip):
    from coach_live.errors import ExpertError

    asked: list[str] = []

    def resolve(spec: str) -> ExpertClip:
        asked.append(spec)
        if spec == "missing":
            raise ExpertError("no stored expert named 'missing'")
        return clip

    fbs = _slow_repetition(clip)
    et = ExpertTime(resolve=resolve)
    assert et.choose(fbs[1], Timeline(fbs, "recorded"))[1].startswith("own time: expert motion unknown")
    own, text = et.choose(fbs[1], Timeline(fbs, "recorded", expert="missing"))
    assert own is None and "cannot load expert 'missing'" in text
    assert et.choose(fbs[1], Timeline(fbs, "recorded", expert="strike"))[0].frame == 60
    et.choose(fbs[2], Timeline(fbs, "recorded", expert="strike"))
    assert asked == ["missing", "strike"]                       # resolved once per name
    other = ExpertClip(clip.joints[:5], clip.positions[:, :5], clip.velocity[:, :5], RATE)
    assert "does not match" in ExpertTime(other).choose(fbs[1], Timeline(fbs, "recorded"))[1]


@pytest.fixture(scope="module")
def strike():
    """The bundled CMU 02_05 trial and its first strike built into an expert by the engine."""
    from coach_live.cli.demo import first_strike
    from coach_live.engine.expert import Expert
    from coach_live.io import load_motion
    from coach_live.paths import bundled_data_dir

    m = load_motion(bundled_data_dir() / "cmu_02_05.c3d")
    start, stop = first_strike(m.times, m.joint("r_hand"), m.rate_hz)
    return m, stop, Expert.build(m, "strike", start=start, stop=stop)


def _stretched(strike, factor: float) -> list:
    """The engine's feedback for the trial up to just after the first strike, played ``factor``
    times as slow (factor > 1: a learner slower than the expert)."""
    from coach_live.engine.offline import compare_motion

    m, stop, expert = strike
    part = m.slice_time(None, stop + 0.6)
    return compare_motion(expert, replace(part, times=part.times * factor))


@pytest.mark.parametrize("factor,word", [(1.6, "behind"), (0.6, "ahead")])
def test_a_learner_slower_than_the_expert_reads_behind_through_the_engine(strike, factor, word):
    """A learner taking ``factor`` × the expert's time is, ``e`` seconds into the repetition,
    ``e · (1 − 1/factor)`` behind the expert's own clock (0.9 s at the end of the 1.6 × slow
    strike, −0.6 s for the 0.6 × fast one): slower reads behind and faster ahead on every frame
    from 0.3 s in, and by more than 0.25 s at the end (the size follows the engine's frame-level
    alignment, which trails a fast learner; the exact formula is pinned above)."""
    from coach_live.cli.view import expert_clip

    fbs = _stretched(strike, factor)
    tl = Timeline(fbs, "compare")
    et = ExpertTime(expert_clip(strike[2]))
    # inside the repetition: between repetitions (a cue) there is no own time to read
    rep = [(fb, tl.rep_anchor(fb)) for fb in fbs
           if fb.rep_id == 0 and not fb.cue and tl.rep_anchor(fb) is not None]
    assert len(rep) > 50
    sign = 1 if factor > 1 else -1
    for fb, (t0, _f0) in rep:
        own, text = et.choose(fb, tl)
        if fb.time_s - t0 >= 0.3:
            assert sign * own.lag_s > 0 and text.endswith(f" s {word}"), (fb.time_s - t0, own.lag_s, text)
    last, (t0, _f0) = rep[-1]
    assert sign * et.choose(last, tl)[0].lag_s > 0.25


def test_view_cli_plays_a_recorded_session_in_own_time(strike, tmp_path):
    """``coach-live view --session S --expert-time own --headless``: the expert comes from the
    session's recorded engine status (a stored expert file), the indicator shows the slow
    learner behind, and the learner half equals the aligned snapshot's."""
    from PIL import Image

    from coach_live.cli import view
    from coach_live.viewer.renderer import BEHIND_RGBA, Renderer

    expert_file = strike[2].save(tmp_path / "strike.npz")
    fbs = _stretched(strike, 1.6)
    path = tmp_path / "slow.session"
    write_session(path, expert_file, fbs)
    tl = Timeline(fbs, "compare")
    mid = next(fb for fb in fbs if (a := tl.rep_anchor(fb)) is not None and fb.time_s - a[0] > 1.0)  # 1 s in
    parser = argparse.ArgumentParser()
    view.add_arguments(parser)
    shots = {}
    for mode in ("aligned", "own"):
        out = tmp_path / f"{mode}.png"
        args = parser.parse_args(["--session", str(path), "--headless", "--snapshot", str(out), "--size",
                                  f"{SIZE[0]}x{SIZE[1]}", "--at", str(mid.time_s - fbs[0].time_s),
                                  "--expert-time", mode])
        assert view.run(args) == 0
        shots[mode] = np.asarray(Image.open(out).convert("RGB"))
    vps = Renderer.viewports(SIZE, ViewState.coach())   # the CLI's default layout
    lx, ly, lw, lh = vps["learner"]
    assert np.array_equal(shots["aligned"][ly:ly + lh, lx:lx + lw], shots["own"][ly:ly + lh, lx:lx + lw])
    ex, ey, ew, eh = vps["expert"]
    eh //= 3   # the indicator's part of the expert view (the timeline's repetition marks run along its bottom)
    blue = [(np.linalg.norm(shots[m][ey:ey + eh, ex:ex + ew].astype(float) / 255 - np.array(BEHIND_RGBA[:3]),
                            axis=2) < 0.2).sum() for m in ("aligned", "own")]
    assert blue[0] == 0 and blue[1] > 40, blue


def test_live_source_anchors_from_the_event_socket_and_names_the_engines_expert(clip, tmp_path):
    """Over real ZeroMQ: a start that arrives only on the event socket anchors the next feedback
    of its repetition, the end closes it, another performer's events are ignored, and the
    engine's status names the expert to load."""
    from coach_live.runtime.bus import Publisher
    from coach_live.viewer.sources import LiveSource

    ep = f"ipc://{tmp_path / 'feedback'}"
    pub, src = Publisher(ep, bind=True), LiveSource(ep, "p1")

    def until(sent, done) -> None:
        """Send ``sent()`` until ``done()`` holds after the source has read what arrived.  Bounded
        by time, not by sends: the events come on their own socket, and a loaded machine can pass
        them on after many feedback messages (a 30 s guard, not a synchronisation delay)."""
        for _ in for_up_to(30.0):
            sent()
            if src.wait(0.02):
                src.poll()
            if done():
                return
        raise AssertionError("the message never arrived")

    def status(n: int) -> None:
        pub.send_status("engine", {"n": n, "performers": {"p1": {"expert": "strike"}, "p2": {"expert": "kick"}}})

    try:
        until(lambda: (pub.send_feedback(_fb(clip, 0.5, 5, rep_id=1)), status(0)),
              lambda: src.current is not None and src.engine_status.get("n") == 0)
        assert src.expert_spec() == "strike"
        pub.send_event(RepetitionEvent("p1", 2, "start", 1.0, 1.0))
        sent = (_fb(clip, 1.0 + k / RATE, 10 + k % 80, rep_id=2) for k in itertools.count())  # as many as it takes
        until(lambda: pub.send_feedback(next(sent)), lambda: src.rep_anchor(src.current) is not None)
        first = src.current
        assert src.rep_anchor(first) == (first.time_s, first.expert_frame)
        until(lambda: pub.send_feedback(next(sent)), lambda: src.current is not first)
        assert src.rep_anchor(src.current) == (first.time_s, first.expert_frame)   # it stays put
        pub.send_event(RepetitionEvent("p1", 2, "end", 2.0, 1.0, 2.0, 0.1, 70.0))
        until(lambda: pub.send_feedback(next(sent)), lambda: src.rep_anchor(src.current) is None)
        pub.send_event(RepetitionEvent("p2", 3, "start", 2.1, 2.1))
        until(lambda: status(1), lambda: src.engine_status.get("n") == 1)           # p2's start is read
        until(lambda: pub.send_feedback(_fb(clip, 2.2, 4, rep_id=3)), lambda: src.current.rep_id == 3)
        assert src.rep_anchor(src.current) is None
    finally:
        src.close()
        pub.close()


def test_own_time_the_expert_view_path_ends_at_the_frame_it_shows(clip):
    """Own time at 2.5 s shows expert frame 60 while the ghost is at aligned frame 40: the
    expert view's limb path runs PATH_SECONDS (0.6 s: 60 frames) of the clip up to frame 60,
    the learner view's up to frame 40 (where the ghost and the arrows are)."""
    from coach_live.viewer.recent import Recent

    fbs = _slow_repetition(clip)
    tl = Timeline(fbs, "recorded")
    own, _ = ExpertTime(clip).choose(fbs[1], tl)
    learner = clip.positions[40].copy()
    learner[clip.joints.index("r_wrist")] += [0.0, -0.3, 0.0]    # one arrow: the right arm's path
    fb = replace(fbs[1], learner=learner, diff=clip.positions[40] - learner,
                 distance=np.linalg.norm(clip.positions[40] - learner, axis=1))
    scene = build_scene(fb, ViewState(), own.pose, Recent(clip))
    from coach_live.model import Skeleton

    members = [clip.joints.index(j) for j in Skeleton(clip.joints).groups("limb")["r_arm"]]
    assert scene.path_name == "r_arm"
    for view, last in (("expert", 60), ("learner", 40)):
        want = clip.positions[max(0, last - 60):last + 1][:, members].mean(axis=1)
        np.testing.assert_allclose(scene.path_in(view), want)
    assert len(scene.path_in("expert")) == 61 and len(scene.path_in("learner")) == 41
