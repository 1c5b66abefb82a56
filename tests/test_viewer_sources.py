"""Viewer sources: the recorded timeline, session files, the live subscriber and the control client
(real files, real ZeroMQ sockets on 127.0.0.1)."""

from __future__ import annotations

import argparse
import json
import threading
import time

import numpy as np
import pytest
import zmq

from _viewer_util import feedback, for_up_to, green_mask, real_pose
from coach_live import wire
from coach_live.errors import CoachLiveError


def _feedbacks(n: int = 12):
    joints, expert = real_pose()
    out = []
    for k in range(n):
        learner = expert.copy()
        learner[joints.index("r_wrist")] += np.array([-0.02 * k, 0.0, 0.0])
        out.append(feedback(joints, expert, learner, seq=k))
    return out


def _endpoint(tmp_path, name: str) -> str:
    return f"ipc://{tmp_path / name}"


def test_timeline_pause_step_scrub_speed_and_loop():
    from coach_live.viewer.sources import Timeline

    from coach_live.model import RepetitionEvent
    from coach_live.viewer.hud import HudInfo, status_lines

    fbs = _feedbacks()
    fbs[5].events = [RepetitionEvent("p1", 0, "end", fbs[5].time_s, 0.0, fbs[5].time_s, 0.1, 77.5)]
    tl = Timeline(fbs, "recorded")
    assert tl.poll(100.0) is fbs[0]
    info = HudInfo()
    tl.fill(info)
    assert info.last_rep is None
    assert tl.poll(100.0 + 3.5 / 120) is fbs[3]
    tl.faster(2.0)
    assert tl.poll(100.0 + 5.5 / 120) is fbs[7]          # 2/120 s of wall time at 2x = 4 frames
    tl.paused = True
    assert tl.poll(200.0) is fbs[7]
    tl.fill(info)
    assert info.last_rep == (0, 77.5) and info.rep_scores == [(0, 77.5)]
    assert "last 78" in status_lines(info)[0]                 # a whole number
    tl.step(-2)
    assert tl.poll(201.0) is fbs[5]
    tl.scrub(10.0 / 120)
    assert tl.poll(202.0) is fbs[10]
    tl.paused, tl.speed = False, 1.0
    assert tl.poll(202.0 + 2.5 / 120) is fbs[1]           # past the end: loops to the start
    with pytest.raises(CoachLiveError):
        Timeline([], "session")


def test_session_file_plays_in_headless_view(tmp_path):
    from coach_live.cli import view
    from coach_live.io.session import SessionWriter

    path = tmp_path / "run.session"
    with SessionWriter(path) as w:
        w.write(1, wire.encode_status("engine", {"frames": 1}))
        w.write(2, b"not a message")
        for k, fb in enumerate(_feedbacks()):
            w.write(10 + k, wire.encode_feedback(fb))
    from coach_live.viewer.sources import read_session

    fbs, expert = read_session(path)
    assert [fb.seq for fb in fbs] == list(range(12)) and expert is None   # no status names an expert
    parser = argparse.ArgumentParser()
    view.add_arguments(parser)
    out = tmp_path / "snap.png"
    args = parser.parse_args(["--session", str(path), "--headless", "--snapshot", str(out), "--at", "0.09",
                              "--size", "640x480"])
    assert view.run(args) == 0
    from PIL import Image

    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape == (480, 640, 3)
    assert green_mask(img[: 480 - 40]).sum() > 30        # frame 10: the wrist is 0.2 m off, arrow shown
    with pytest.raises(CoachLiveError, match="no feedback"):
        read_session(path, performer="nobody")


def test_live_source_newest_feedback_and_connection_states(tmp_path):
    from coach_live.runtime.bus import Publisher
    from coach_live.viewer.sources import STALE_S, LiveSource

    ep = _endpoint(tmp_path, "feedback")
    pub = Publisher(ep, bind=True)
    src = LiveSource(ep, "p1")
    try:
        now = time.monotonic()
        assert src.poll(now) is None
        assert "waiting for data" in src.connection_state(now)
        fbs = _feedbacks(3)
        got = None
        for _ in for_up_to(30.0):                         # until the subscription has joined
            fbs[0].capture_ns = time.monotonic_ns()
            pub.send_feedback(fbs[0])
            src.wait(0.01)
            if (got := src.poll()) is not None:
                break
        assert got is not None and got.seq == 0
        for fb in fbs[1:]:
            pub.send_feedback(fb)
        for _ in for_up_to(30.0):
            if src.poll() is not None and src.current.seq == 2:
                break
            src.wait(0.01)
        assert src.current.seq == 2 and src.latencies_ms and src.latencies_ms[0] >= 0
        seen = src.last_fb_wall
        assert src.connection_state(seen) == ""
        assert "engine not running" in src.connection_state(seen + STALE_S + 1)
        pub.send_status("engine", {"frames": 3, "lost": 2, "late": 1, "dropped": 1})  # dropped counts the late one
        for _ in for_up_to(30.0):
            src.poll(seen + STALE_S + 1)
            if src.last_status_wall is not None:
                break
            src.wait(0.01)
        assert "stopped" in src.connection_state(seen + STALE_S + 1.5)
        from coach_live.viewer.hud import HudInfo

        info = HudInfo()
        src.fill(info)
        assert info.dropped == 3                           # lost + dropped, late not counted twice
        from coach_live.model import RepetitionEvent

        pub.send_event(RepetitionEvent("p1", 3, "end", 1.0, 0.0, 1.0, 0.2, 64.0))
        for _ in for_up_to(30.0):
            src.poll()
            if src.last_rep is not None:
                break
            src.wait(0.01)
        assert src.last_rep == (3, 64.0)
    finally:
        src.close()
        pub.close()


def test_control_client_sends_json_and_reports_a_silent_engine(tmp_path):
    from coach_live.viewer.sources import ControlClient

    ep = _endpoint(tmp_path, "control")
    rep = zmq.Context.instance().socket(zmq.REP)
    rep.bind(ep)
    got = []

    def serve() -> None:
        if rep.poll(5000):
            got.append(json.loads(rep.recv()))
            rep.send(json.dumps({"ok": True}).encode())

    t = threading.Thread(target=serve)
    t.start()
    client = ControlClient(ep, timeout_s=2.0)
    client.send({"cmd": "set_sensitivity", "value": 0.1})
    t.join()
    assert got == [{"cmd": "set_sensitivity", "value": 0.1}]
    rep.close(0)
    client.timeout_s = 0.2
    client.send({"cmd": "set_level", "value": "limb"})
    for _ in range(100):
        if "not answering" in client.state:
            break
        time.sleep(0.05)
    assert "not answering" in client.state
    client.close()


def _strike_files(tmp_path):
    """(the bundled CMU 02_05 trial, an expert file of its first strike) for ``view --compare``."""
    from coach_live.cli.demo import first_strike
    from coach_live.engine.expert import Expert
    from coach_live.io import load_motion
    from coach_live.paths import bundled_data_dir

    trial = bundled_data_dir() / "cmu_02_05.c3d"
    m = load_motion(trial)
    start, stop = first_strike(m.times, m.joint("r_hand"), m.rate_hz)
    expert_file = tmp_path / "strike.npz"
    Expert.build(m, "strike", start=start, stop=stop).save(expert_file)
    return trial, expert_file


def test_compare_mode_headless_snapshot_from_real_recordings(tmp_path):
    """``view --compare EXPERT LEARNER --headless``: the offline engine's result, rendered."""
    from coach_live.cli import view

    trial, expert_file = _strike_files(tmp_path)
    parser = argparse.ArgumentParser()
    view.add_arguments(parser)
    out = tmp_path / "compare.png"
    args = parser.parse_args(["--compare", str(expert_file), str(trial), "--headless", "--snapshot", str(out),
                              "--at", "1.2", "--size", "480x360", "--level", "limb"])
    assert view.run(args) == 0
    from PIL import Image

    img = np.asarray(Image.open(out).convert("RGB")).astype(int)
    body = (np.abs(img - np.array([204, 196, 184])).max(axis=2) < 60).sum()  # lit mannequin pixels
    assert body > 200


def test_live_source_locks_onto_the_first_performer_and_keeps_updating(tmp_path):
    from coach_live.runtime.bus import Publisher
    from coach_live.viewer.sources import LiveSource

    ep = _endpoint(tmp_path, "feedback")
    pub = Publisher(ep, bind=True)
    src = LiveSource(ep)
    fb = _feedbacks(1)[0]
    try:
        seen = []
        for k in range(400):
            fb.performer_id, fb.seq = ("p1", k) if src.performer is None or k % 2 else ("p2", k)
            pub.send_feedback(fb)
            time.sleep(0.003)  # paced like an engine's output (not a wait): the loop ends on what it saw
            got = src.poll()
            if got is not None:
                seen.append((got.performer_id, got.seq))
            if len({s for _, s in seen}) > 20:
                break
        assert src.performer == "p1"
        assert {p for p, _ in seen} == {"p1"} and len({s for _, s in seen}) > 20, seen[-5:]
    finally:
        src.close()
        pub.close()


def test_keyed_viewer_receives_from_a_keyed_engine_and_an_unkeyed_one_waits(tmp_path):
    """A real engine with CurveZMQ server keys: the viewer source with the session's client keys
    gets feedback and its control requests take effect; one without keys gets nothing (its HUD
    says it is waiting for data) and its control requests go unanswered."""
    from _bundled import dribble_shoot
    from coach_live.engine.expert import Expert
    from coach_live.runtime.bus import Publisher
    from coach_live.runtime.engine_proc import EngineProcess
    from coach_live.runtime.security import generate_keys, load_keys
    from coach_live.viewer.sources import LiveSource

    generate_keys(tmp_path / "keys", ("viewer",))
    server, client = load_keys(tmp_path / "keys", "server"), load_keys(tmp_path / "keys", "client", "viewer")
    motion = dribble_shoot()                                # the bundled CMU recording
    expert = Expert.build(motion, "dribble").save(tmp_path / "dribble.npz")
    eps = {k: _endpoint(tmp_path, k) for k in ("frames", "feedback", "control")}
    engine = EngineProcess(str(expert), frames=eps["frames"], feedback=eps["feedback"],
                           control=eps["control"], server_keys=server, mirror_frames=False)
    halt = threading.Event()
    thread = threading.Thread(target=engine.run, args=(halt,))
    thread.start()
    keyed = LiveSource(eps["feedback"], "p1", control=eps["control"], keys=client)
    plain = LiveSource(eps["feedback"], "p1", control=eps["control"])
    driver = Publisher(eps["frames"], keys=client)
    try:
        assert driver.wait_subscribed("frame/", 10.0)
        frames = list(motion.frames("p1"))
        for k, f in enumerate(frames):                      # paced like a driver, both viewers polled
            f.capture_ns = time.monotonic_ns()
            driver.send_frame(f)
            if k % 5 == 0:
                keyed.poll(), plain.poll()
                time.sleep(0.002)
        deadline = time.monotonic() + 20
        while keyed.received == 0 and time.monotonic() < deadline:
            keyed.poll(), plain.poll()
            time.sleep(0.01)
        assert keyed.received > 0 and keyed.current.performer_id == "p1"
        assert keyed.connection_state(time.monotonic()) == ""
        plain.poll()
        assert plain.received == 0 and plain.current is None
        assert "waiting for data" in plain.connection_state(time.monotonic())
        keyed.send_control({"cmd": "set_sensitivity", "value": 0.2})
        plain.send_control({"cmd": "set_level", "value": "limb"})
        deadline = time.monotonic() + 20
        while (engine.settings.get("sensitivity") != 0.2 or "not answering" not in plain.control.state) \
                and time.monotonic() < deadline:
            time.sleep(0.02)
        assert engine.settings.get("sensitivity") == 0.2 and keyed.control.state == ""
        assert "not answering" in plain.control.state and "level" not in engine.settings
    finally:
        for s in (keyed, plain, driver):
            s.close()
        halt.set()
        thread.join(10)


def test_view_config_endpoints_without_keys_are_refused_in_one_line(tmp_path):
    from _runtime_util import finish, start
    from coach_live.runtime.security import SecurityError, check_connect

    cfg = tmp_path / "session.toml"
    cfg.write_text('[endpoints]\nfeedback = "tcp://10.1.2.3:5561"\n')
    proc = start("view", "--config", str(cfg), "--headless", "--snapshot", str(tmp_path / "x.png"))
    out, err = finish(proc)
    assert proc.returncode == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    with pytest.raises(SecurityError) as want:
        check_connect("tcp://10.1.2.3:5561", None)
    assert err.strip().endswith(str(want.value))


def _joined(pub, src, fb) -> None:
    """Publish ``fb`` until the subscriber has joined (ZeroMQ's slow joiner) and taken it, then
    take any copy still in flight, so that nothing is left unread."""
    for _ in for_up_to(30.0):
        pub.send_feedback(fb)
        if src.wait(0.01) and src.poll() is not None:
            while src.wait(0.05):
                src.poll()
            return
    raise AssertionError("the subscriber never received a message")


def test_live_source_wait_wakes_on_a_message_and_times_out_without(tmp_path):
    from coach_live.runtime.bus import Publisher
    from coach_live.viewer.sources import LiveSource

    ep = _endpoint(tmp_path, "feedback")
    pub = Publisher(ep, bind=True)
    src = LiveSource(ep)                       # locks onto p1 and reopens its socket on the first message
    try:
        assert src.wait(0.02) is False         # nothing published: the wait runs out
        fbs = _feedbacks(3)
        _joined(pub, src, fbs[0])
        for _ in for_up_to(30.0):              # the reopened socket rejoins, then the wait sees the new one
            pub.send_feedback(fbs[1])
            if src.wait(0.01):
                break
        assert src.poll().seq == 1
        while src.wait(0.05):                  # take whatever else came in
            src.poll()
        assert src.wait(0.02) is False         # nothing unread left: no spurious wake-up
        pub.send_feedback(fbs[2])
        assert src.wait(5.0) is True and src.poll().seq == 2
    finally:
        src.close()
        pub.close()


def test_frame_pacer_starts_a_frame_on_data_input_or_the_clock(tmp_path):
    from coach_live.runtime.bus import Publisher
    from coach_live.viewer.pacing import FramePacer
    from coach_live.viewer.sources import LiveSource, Timeline

    ep = _endpoint(tmp_path, "feedback")
    pub = Publisher(ep, bind=True)
    src = LiveSource(ep, "p1")
    try:
        fbs = _feedbacks(2)
        _joined(pub, src, fbs[0])
        pacer = FramePacer(src, idle_s=0.05)
        assert pacer.wait() == "clock"                         # quiet socket: the idle clock
        pub.send_feedback(fbs[1])
        assert pacer.wait() == "data" and src.poll().seq == 1  # woken by the message itself
        assert pacer.wait(pump=lambda: True) == "input"       # an input event: at once
        calls = []
        assert pacer.wait(pump=lambda: calls.append(1) or False) == "clock" and calls  # input pumped while waiting
    finally:
        src.close()
        pub.close()
    timeline = Timeline(_feedbacks(2), "recorded")
    assert FramePacer(timeline, play_fps=200.0).wait() == "clock"  # a recording plays on the clock
    timeline.paused = True
    assert FramePacer(timeline, idle_s=0.01).wait() == "clock"


def test_next_feedback_fills_the_hud_and_keeps_the_picture_while_paused():
    from coach_live.viewer.hud import HudInfo
    from coach_live.viewer.sources import Timeline, next_feedback

    fbs = _feedbacks(3)
    fbs[2].directive, fbs[2].rep_id, fbs[2].score = "move your right hand left", 4, 0.8
    tl = Timeline(fbs, "recorded")
    info = HudInfo()
    tl.scrub(2 / 120)
    shown = next_feedback(tl, info, None, 0.0)
    assert shown is fbs[2] and info.directive == "move your right hand left" and (info.rep_id, info.score) == (4, 0.8)
    info.paused = True                                          # live pause: the picture holds ...
    tl.scrub(0.0)
    assert next_feedback(tl, info, shown, 1.0) is fbs[2]
    info.paused = False                                         # ... until unpaused
    assert next_feedback(tl, info, shown, 2.0) is fbs[0]


def test_compare_mode_directive_obeys_the_view_sensitivity_and_level(tmp_path):
    """``view --compare ... --sensitivity S`` with S above every arrow draws none, so it says no
    directive either (it used to print "left wrist: 44 cm lower"); at 0.5 m a directive comes
    only with a drawn arrow; at a low sensitivity and level 'limb' the directive names a limb."""
    from coach_live.cli import view
    from coach_live.model import GROUPS

    trial, expert_file = _strike_files(tmp_path)
    parser = argparse.ArgumentParser()
    view.add_arguments(parser)
    quiet, _ = view._source(parser.parse_args(["--compare", str(expert_file), str(trial), "--sensitivity", "5"]))
    assert quiet.feedbacks and all(not any(a.visible for a in f.arrows) for f in quiet.feedbacks)
    assert all(f.directive == "" for f in quiet.feedbacks)
    half, _ = view._source(parser.parse_args(["--compare", str(expert_file), str(trial), "--sensitivity", "0.5"]))
    assert any(f.directive for f in half.feedbacks)
    assert all(any(a.visible for a in f.arrows) for f in half.feedbacks if f.directive)
    loud, _ = view._source(parser.parse_args(["--compare", str(expert_file), str(trial), "--sensitivity", "0.01",
                                              "--level", "limb"]))
    said = [f.directive for f in loud.feedbacks if f.directive]
    limbs = {name.replace("_", " ").replace("r ", "right ").replace("l ", "left ") for name in GROUPS["limb"]}
    assert said and all(text.split(":")[0] in limbs for text in said), said[:5]
