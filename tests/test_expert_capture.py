"""Capturing the expert live: a real engine (serving in a thread, real ZeroMQ sockets) fed real
repetitions, a recorder beside it; ``capture_expert`` stores a repetition, loads it for another
performer, whose next repetition is compared with it; the recorded session cut afterwards gives
the same expert.

Data: the bundled CMU 02_05 trial (120 Hz), compared with expert cmu1 (its first 1.5 s cycle,
``_runtime_util``).  Streamed from its start, its first repetition against cmu1 is frames
96-258: start 0.8 s, end 2.15 s (the offline comparison's, too).  So the capture, with its 0.3 s
lead-in and 0.2 s lead-out, is frames 60-282 of the trial: 223 frames, 0.5-2.35 s.

The engine runs with settings other than the defaults (:data:`SETTINGS`: they change the stored
expert's arrays), so that a recorded session's cut must find them in the session to agree.
"""

from __future__ import annotations

import os
import threading
import warnings
from dataclasses import replace

import numpy as np
import pytest

from coach_live import wire
from coach_live.cli import main as cli_main
from coach_live.engine.capture import (MAX_RING_BYTES, FrameRing, StreamSegments, Take, cut_expert, cut_session,
                                      repetition_span, ring_capacity, session_takes)
from coach_live.engine.config import EngineConfig
from coach_live.engine.expert import Expert
from coach_live.engine.offline import compare_motion
from coach_live.errors import CoachLiveError, ConfigError, ExpertError, FormatError
from coach_live.io.session import SessionReader, SessionWriter
from coach_live.model import Frame, RepetitionEvent
from coach_live.runtime.bus import Publisher, Subscriber
from coach_live.runtime.engine_proc import EngineProcess
from coach_live.runtime.recorder import Recorder
from _bundled import cmu_02_05
from _runtime_util import cmu_expert, control, finish, ipc, start, wait_for, wait_status

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")

RATE = 120.0
P1_FRAMES = 301                    # 0-2.5 s: the first repetition and the next one's start
CUT = slice(60, 283)               # the capture's frames (module docstring)
#: The lab engine's settings: not the defaults, and both change an expert built from the same frames.
SETTINGS = EngineConfig(calibration_s=1.0, level="segment")


def _send(driver: Publisher, motion, pid: str, frames: slice, seq0: int = 0) -> int:
    """Frames ``frames`` of ``motion`` as performer ``pid``, numbered from ``seq0``, their times
    the trial's; the number sent."""
    rows = range(*frames.indices(motion.n_frames))
    for n, k in enumerate(rows):
        driver.send_frame(Frame(pid, seq0 + n, float(motion.times[k]), 0, motion.joints, motion.positions[k],
                                motion.valid[k], source="file"))
    return len(rows)


def _events(sub: Subscriber, pid: str, kind: str, n: int = 1, timeout_s: float = 30.0) -> list[RepetitionEvent]:
    """Wait for ``n`` repetition events of ``kind`` of performer ``pid`` (others read and dropped)."""
    got: list[RepetitionEvent] = []
    def more() -> bool:
        while (m := sub.recv(0.05)) is not None:
            if m.kind == "event" and m.name == pid and m.body.kind == kind:
                got.append(m.body)
        return len(got) >= n
    wait_for(more, timeout_s, every_s=0)
    return got


def _arrays(path) -> dict[str, np.ndarray]:
    """A stored expert's arrays but its name and meta (the creation time, the source's name)."""
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files if k not in ("name", "meta_json")}


def _same_expert(a, b) -> None:
    x, y = _arrays(a), _arrays(b)
    assert x.keys() == y.keys()
    for k in x:
        nan = x[k].dtype.kind == "f"             # strings (joint names, settings) compare as they are
        assert x[k].dtype == y[k].dtype and np.array_equal(x[k], y[k], equal_nan=nan), k


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """An engine (expert cmu1; stored experts in a home of its own, 'cmu1' among them) and a
    recorder on its output.  p1 has streamed 0-2.5 s of the trial (its first repetition done),
    p2 0-0.5 s and p3 0-0.25 s (no repetition yet); the recording holds all of it."""
    d = tmp_path_factory.mktemp("capture")
    home = d / "home"
    mp = pytest.MonkeyPatch()
    mp.setenv("COACH_LIVE_HOME", str(home))
    cmu_expert(1, home / "experts" / "cmu1.npz")
    motion = cmu_02_05()
    eps = {k: ipc(d, k) for k in ("frames", "feedback", "control")}
    engine = EngineProcess("cmu1", frames=eps["frames"], feedback=eps["feedback"], control=eps["control"],
                           status_period_s=0.1, config=SETTINGS)
    session = d / "live.session"
    recorder = Recorder(session, eps["feedback"])
    halt, rec_halt = threading.Event(), threading.Event()
    threads = [threading.Thread(target=engine.run, args=(halt,)),
               threading.Thread(target=recorder.run, args=(rec_halt,))]
    for t in threads:
        t.start()
    viewer = Subscriber(eps["feedback"], ("event/", "status/"))
    driver = Publisher(eps["frames"])
    try:
        wait_status(viewer)
        wait_for(lambda: recorder.writer.records + recorder.writer.pending > 0)   # it hears the engine
        assert driver.wait_subscribed("frame/", 20)
        n = _send(driver, motion, "p3", slice(0, 31)) + _send(driver, motion, "p2", slice(0, 61))
        n += _send(driver, motion, "p1", slice(0, P1_FRAMES))
        ends = _events(viewer, "p1", "end")
        wait_for(lambda: control(eps["control"], {"cmd": "stats"})["stats"]["frames"] == n)
        wait_for(lambda: _recorded(session))
        rec_halt.set()
        threads[1].join(10)
        yield {"eps": eps, "engine": engine, "viewer": viewer, "driver": driver, "motion": motion,
               "session": session, "home": home, "first_end": ends[0]}
    finally:
        halt.set()
        rec_halt.set()
        for t in threads:
            t.join(10)
        viewer.close()
        driver.close()
        mp.undo()


@pytest.fixture
def live(lab, monkeypatch):
    """The lab, with this test's stored experts where its engine keeps them (conftest gives each
    test a home of its own)."""
    monkeypatch.setenv("COACH_LIVE_HOME", str(lab["home"]))
    return lab


def _recorded(session) -> bool:
    """Whether the session on disk holds p1's frames and its first repetition's end."""
    try:
        takes = session_takes(session, "p1").takes
    except FormatError:
        return False
    return len(takes[0].frames) == P1_FRAMES and takes[0].completed() == [0]


def _capture(lab, **req) -> dict:
    return control(lab["eps"]["control"], {"cmd": "capture_expert", **req})


def test_the_first_repetition_is_where_the_offline_comparison_puts_it(live):
    ev = live["first_end"]
    assert ev.rep_id == 0 and ev.start_s == pytest.approx(0.8) and ev.end_s == pytest.approx(2.15)


def test_capture_loads_for_the_next_performer_whose_repetition_is_compared_with_it(live):
    motion, eps = live["motion"], live["eps"]
    reply = _capture(live, performer="p1", name="take1", load=["p2"])
    assert reply["ok"], reply
    assert (reply["rep"], reply["frames"], reply["loaded"]) == (0, 223, ["p2"])
    assert reply["rate_hz"] == pytest.approx(RATE)          # read off the frames' times
    assert reply["start_s"] == pytest.approx(0.5) and reply["end_s"] == pytest.approx(2.35)
    stored = Expert.load(reply["path"])
    assert reply["path"] == str(live["home"] / "experts" / "take1.npz")
    # the raw frames as the engine received them, before normalisation and placement
    assert np.array_equal(stored.source.positions, motion.positions[CUT])
    assert np.array_equal(stored.source.times, motion.times[CUT])
    stats = control(eps["control"], {"cmd": "stats"})["stats"]["performers"]
    assert stats["p2"]["expert"] == "take1" and stats["p1"]["expert"] == "cmu1"

    # p2 now repeats exactly the captured frames: against the take, no distance and the top score
    n = _send(live["driver"], motion, "p2", CUT)
    live["driver"].send_end("p2")
    end = _events(live["viewer"], "p2", "end")[0]
    assert n == 223 and end.rep_id == 0
    assert end.distance < 1e-6 and end.score > 99.99
    # ... where the old expert would have given a visible distance: it was not compared with cmu1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        old = [e for fb in compare_motion(Expert.load(live["home"] / "experts" / "cmu1.npz"),
                                          replace(motion, times=motion.times[CUT], positions=motion.positions[CUT],
                                                  valid=motion.valid[CUT]))
               for e in fb.events if e.kind == "end"]
    assert old and old[0].distance > 0.01


def test_session_cut_and_expert_add_from_session_give_the_live_expert(live, tmp_path, capsys):
    """With the engine's own (non-default) settings, read from the session's status messages."""
    taken = _capture(live, performer="p1", name="take2", rep=0)
    assert taken["ok"], taken
    res = cut_session(live["session"], "again", 0, performer="p1")
    cut = res.capture
    assert (res.performer, res.segment, cut.rep_id, res.settings) == ("p1", 0, 0, "recorded")
    assert (cut.start_s, cut.end_s) == (taken["start_s"], taken["end_s"])
    _same_expert(cut.expert.save(tmp_path / "again.npz"), taken["path"])
    assert cli_main(["expert", "add", "--from-session", str(live["session"]), "--rep", "0", "--performer", "p1",
                     "--name", "take3"]) == 0
    assert capsys.readouterr().out.startswith("stored expert 'take3': repetition 0 of 'p1' (stream segment 0, "
                                              "0.500-2.350 s), 223 frames at 120 Hz, built with the engine "
                                              "settings the session recorded -> ")
    _same_expert(live["home"] / "experts" / "take3.npz", taken["path"])
    # the same frames with the default settings make other arrays: the settings did matter
    defaults = cut_session(live["session"], "plain", 0, performer="p1", config=EngineConfig())
    with pytest.raises(AssertionError):
        _same_expert(defaults.capture.expert.save(tmp_path / "plain.npz"), taken["path"])


def test_expert_add_from_session_with_the_session_config_uses_its_settings(live, tmp_path, capsys):
    """``--config SESSION.toml``: that config's [engine.settings] (here the engine's own), also for
    a session whose status carried no settings (an older engine)."""
    taken = _capture(live, performer="p1", name="take7", rep=0)
    assert taken["ok"], taken

    def no_settings(data: bytes) -> bytes:
        msg = wire.decode(data)
        if msg.kind == "status" and msg.name == "engine":
            return wire.encode_status("engine", {k: v for k, v in msg.body.items() if k != "settings"})
        return data
    old = tmp_path / "old.session"
    _rewrite(live["session"], old, [(ns, no_settings(d)) for ns, d in SessionReader.open(live["session"]).records()])
    assert cut_session(old, "x", 0, performer="p1").settings == "defaults"
    config = tmp_path / "lab.toml"
    config.write_text('[engine]\nexpert = "cmu1"\n[engine.settings]\ncalibration_s = 1.0\nlevel = "segment"\n')
    assert cli_main(["expert", "add", "--from-session", str(old), "--rep", "0", "--performer", "p1",
                     "--config", str(config), "--name", "take8"]) == 0
    assert f"built with the settings of {config} -> " in capsys.readouterr().out
    _same_expert(live["home"] / "experts" / "take8.npz", taken["path"])


def test_control_cli_captures_the_same_expert(live, capsys):
    taken = _capture(live, performer="p1", name="take5", rep=0)
    assert taken["ok"], taken
    assert cli_main(["control", "capture-expert", "--performer", "p1", "--name", "take4", "--rep", "0",
                     "--control", live["eps"]["control"], "--timeout", "30"]) == 0
    assert capsys.readouterr().out.startswith("stored expert 'take4': repetition 0, 0.500-2.350 s, 223 frames at "
                                              "120 Hz -> ")
    _same_expert(live["home"] / "experts" / "take4.npz", taken["path"])


def _rewrite(src, dst, records) -> None:
    """A session file ``dst`` with ``src``'s metadata and ``records`` ((receive ns, bytes) pairs)."""
    with SessionWriter(dst, SessionReader.open(src).meta) as w:
        for ns, data in records:
            w.write(ns, data)


def test_a_session_with_two_stream_segments_asks_which(live, tmp_path, capsys):
    """The recording twice over: two takes, each with its own clock, numbered as the report
    numbers them; repetition 0 is in both, so the cut needs ``--segment``.  Between the two, once
    the engine's end of p1's feedback, once nothing (an engine that restarted without a word:
    its output frames count from 0 again)."""
    records = list(SessionReader.open(live["session"]).records())
    taken = _capture(live, performer="p1", name="take6", rep=0)
    for name, between in (("ended", [(records[-1][0], wire.encode_end("p1", "feedback"))]), ("silent", [])):
        two = tmp_path / f"{name}.session"
        _rewrite(live["session"], two, [*records, *between, *records])
        assert session_takes(two).performer == "p3"              # the first performer with a frame
        takes = session_takes(two, "p1").takes
        assert [t.completed() for t in takes] == [[0], [0]]
        with pytest.raises(ExpertError, match="repetition 0 in stream segments 0, 1 .*choose one with --segment K"):
            cut_session(two, "which", 0, performer="p1")
        if name == "ended":
            assert [len(t.frames) for t in takes] == [P1_FRAMES] * 2 and [t.origin_s for t in takes] == [0.0, 0.0]
            res = cut_session(two, "last", 0, performer="p1", segment=1)
            assert res.segment == 1
            _same_expert(res.capture.expert.save(tmp_path / "last.npz"), taken["path"])
        else:                  # unannounced, the second take's first frames came before its first feedback
            with pytest.raises(ExpertError, match="misses the start of stream segment 1"):
                cut_session(two, "last", 0, performer="p1", segment=1)
        _same_expert(cut_session(two, "first", 0, performer="p1", segment=0).capture.expert.save(
            tmp_path / "first.npz"), taken["path"])
    assert cli_main(["expert", "add", "--from-session", str(two), "--rep", "0", "--performer", "p1",
                     "--name", "take10"]) == 2
    assert "choose one with --segment K" in capsys.readouterr().err
    assert cli_main(["expert", "add", "--from-session", str(two), "--rep", "0", "--performer", "p1",
                     "--segment", "0", "--name", "take10"]) == 0
    assert "(stream segment 0, 0.500-2.350 s)" in capsys.readouterr().out


def test_stream_segments_are_numbered_by_feedback_ends_and_frame_counters():
    seg = StreamSegments()
    assert [seg.frame(), seg.feedback(0), seg.frame(), seg.feedback(1)] == [0, 0, 0, 0]
    seg.end()                                          # the engine closed the stream
    assert [seg.frame(), seg.feedback(0), seg.feedback(1)] == [1, 1, 1]
    assert [seg.feedback(0), seg.frame()] == [2, 2]    # output frames from 0 again: an engine restart
    assert seg.count == 3 and seg.current == 2


def test_a_recording_that_missed_the_segment_start_is_refused(live, tmp_path):
    """Without p1's first 100 frames, its repetition times (counted from the engine's first frame)
    would fall 0.83 s off the frames: refused, not cut wrong."""
    def kept(data: bytes) -> bool:
        topic, kind, seq, _ = wire.peek(data)
        return not (topic == "frame/p1" and kind == "frame" and seq < 100)
    _rewrite(live["session"], tmp_path / "late.session",
             [(ns, data) for ns, data in SessionReader.open(live["session"]).records() if kept(data)])
    with pytest.raises(ExpertError, match="misses the start of stream segment 0"):
        cut_session(tmp_path / "late.session", "late", 0, performer="p1")


def test_a_marked_span_is_cut_as_marked(live):
    reply = _capture(live, performer="p1", name="span1", start_s=1.0, end_s=2.0)
    assert reply["ok"], reply
    assert reply["rep"] is None and reply["frames"] == 121       # frames 120..240
    assert np.array_equal(Expert.load(reply["path"]).source.times, live["motion"].times[120:241])


@pytest.mark.parametrize("req, says", [
    ({"performer": "p3", "name": "none_yet"}, "no repetition has been completed yet"),
    ({"performer": "p1", "name": "rep7", "rep": 7}, "no completed repetition 7; completed: 0"),
    ({"performer": "p1", "name": "cmu1"}, "an expert named 'cmu1' already exists"),
    ({"performer": "p1", "name": "bad/name"}, "invalid expert name 'bad/name'"),
    ({"performer": "p1", "name": "late", "start_s": 2.0, "end_s": 9.0}, "outside the frames held (0.000-2.500 s"),
    ({"performer": "p9", "name": "who"}, "no performer 'p9' streams to this engine"),
    ({"performer": "p1", "name": "for_zz", "load": ["p2", "zz"]},
     "cannot load the new expert for 'zz': no such performer streams or is in the session config"),
])
def test_errors_are_one_line_and_store_nothing(live, req, says):
    before = sorted(os.listdir(live["home"] / "experts"))
    reply = _capture(live, **req)
    assert reply["ok"] is False and says in reply["error"] and "\n" not in reply["error"]
    assert sorted(os.listdir(live["home"] / "experts")) == before


def test_expert_add_of_a_repetition_the_session_lacks_is_one_line(live, capsys):
    assert cli_main(["expert", "add", "--from-session", str(live["session"]), "--rep", "4", "--performer", "p1",
                     "--name", "take9"]) == 2
    assert capsys.readouterr().err == (f"coach-live expert: error: session '{live['session']}' has no completed "
                                       "repetition 4 of performer 'p1'; completed: 0 in segment 0\n")


def test_control_cli_refusal_is_one_line(live):
    proc = start("control", "capture-expert", "--performer", "p1", "--name", "x", "--rep", "5",
                 "--control", live["eps"]["control"])
    out, err = finish(proc)
    assert proc.returncode == 2 and out == ""
    assert err.strip() == ("coach-live control: error: capture refused: no completed repetition 5; "
                           "completed: 0")


def test_ring_keeps_the_newest_frames_in_order_and_drops_late_ones():
    m = cmu_02_05()
    ring = FrameRing(10)
    for k, f in enumerate(m.frames("p1")):
        if k == 25:
            break
        ring.push(f)
        if k == 20:
            ring.push(f)                                  # a repeated frame: left out
    assert len(ring) == 10 and ring.span() == (m.times[15], m.times[24])
    got = ring.motion(0.0, 1.0)
    assert np.array_equal(got.positions, m.positions[15:25]) and np.array_equal(got.times, m.times[15:25])
    assert got.rate_hz == pytest.approx(RATE)
    # the engine's rings: capture_s at the hello's rate, 240 Hz without one, never beyond 1000 Hz
    assert (ring_capacity(120, 120), ring_capacity(120, None), ring_capacity(120, 1e9)) == (14400, 28800, 120000)


def test_margins_and_the_last_repetition():
    events = [RepetitionEvent("p1", 0, "end", 2.0, 1.0, 2.0, 0.0, 100.0), RepetitionEvent("p1", 1, "start", 2.0, 2.0),
              RepetitionEvent("p1", 1, "end", 3.0, 2.0, 3.0, 0.0, 100.0)]
    assert repetition_span(events, 0)[:2] == pytest.approx((0.7, 2.2))      # 0.3 s before, 0.2 s after
    start_s, end_s, ev = repetition_span(events)                            # -1: the last completed
    assert (start_s, end_s, ev.rep_id) == (pytest.approx(1.7), pytest.approx(3.2), 1)


def _take(m, frames: range, edit=lambda k, f: f) -> Take:
    """A take of the trial's ``frames`` (each as ``edit`` makes it; None: not received) and the
    end of its first repetition (0.8-2.15 s)."""
    take = Take(1000)
    for k in frames:
        f = edit(k, Frame("p1", k, float(m.times[k]), 0, m.joints, m.positions[k], m.valid[k]))
        if f is not None:
            take.frames.push(f)
    take.note(RepetitionEvent("p1", 0, "end", 2.16, 0.8, 2.15, 0.1, 98.0))
    return take


def test_a_lead_out_still_to_come_is_waited_for_while_streaming_and_clipped_once_ended():
    m = cmu_02_05()
    take = _take(m, range(265))                        # up to 2.2 s: the lead-out (to 2.35 s) not all there
    with pytest.raises(ExpertError, match=r"lead-out is still arriving: send the capture again in 0\.15 s"):
        cut_expert(take, "early", streaming=True)
    cut = cut_expert(take, "ended")
    assert (cut.start_s, cut.end_s) == (pytest.approx(0.5), pytest.approx(2.2))
    assert np.array_equal(cut.expert.source.times, m.times[60:265])


def test_non_finite_times_are_left_out_of_the_ring():
    """A frame stamped inf (or NaN) is not kept: were it, every later frame would look late."""
    m = cmu_02_05()
    bad = {150: float("inf"), 151: float("nan")}
    take = _take(m, range(400), lambda k, f: replace(f, time_s=bad[k]) if k in bad else f)
    assert len(take.frames) == 398 and take.frames.span() == (0.0, m.times[399])
    cut = cut_expert(take, "around")                      # frames 60-282 but the two left out
    assert np.array_equal(cut.expert.source.times, np.delete(m.times[CUT], [90, 91]))


def test_a_cut_the_frames_held_do_not_cover_is_refused():
    """Frames 150-169 (0.17 s) never arrived: more than four frame periods without a frame."""
    take = _take(cmu_02_05(), range(300), lambda k, f: None if 150 <= k < 170 else f)
    with pytest.raises(ExpertError, match=r"repetition 0 \(0\.500-2\.350 s\) is not covered by the frames held "
                                          r"\(203 frames, .*largest gap 0\.175 s against 4 frame periods"):
        cut_expert(take, "holey")


def test_the_ring_memory_is_capped_and_so_is_capture_s(tmp_path, capsys):
    joints = tuple(f"j{i}" for i in range(5000))         # a peer announcing 5000 joints
    ring = FrameRing(ring_capacity(120.0))
    ring.push(Frame("p1", 0, 0.0, 0, joints, np.zeros((5000, 3)), np.ones(5000, bool)))
    # 64 MiB // (5000 joints x 25 bytes + 8) = 536 frames, not the 28,800 (3.6 GB) asked for
    assert (ring.capacity, ring.frames_held_max, len(ring)) == (28800, 536, 1)
    assert ring._pos.nbytes + ring._valid.nbytes + ring._times.nbytes <= MAX_RING_BYTES
    with pytest.raises(CoachLiveError, match=r"capture buffer 1000000000.0 s is invalid; .* up to 600"):
        EngineProcess("cmu1", frames=ipc(tmp_path, "f"), feedback=ipc(tmp_path, "b"), control=ipc(tmp_path, "c"),
                      capture_s=1e9)
    config = tmp_path / "s.toml"
    config.write_text("[engine]\ncapture_s = 601\n")
    from coach_live.runtime.session_config import load_session_config
    with pytest.raises(ConfigError, match="'capture_s' in .engine. of .* up to 600, not 601"):
        load_session_config(config)
    assert cli_main(["engine", "--expert", "cmu1", "--capture-s", "1e9"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--capture-s 1000000000.0 s is invalid" in err


def test_a_capture_buffer_fault_is_counted_and_feedback_goes_on(tmp_path, monkeypatch):
    """Fault injection (the one stand-in here): the ring's push raising as an allocation would."""
    monkeypatch.setenv("COACH_LIVE_HOME", str(tmp_path / "home"))
    cmu_expert(1, tmp_path / "home" / "experts" / "cmu1.npz")

    def fails(self, frame):
        raise MemoryError("cannot allocate the buffer")
    monkeypatch.setattr(FrameRing, "push", fails)
    m = cmu_02_05()
    eng = EngineProcess("cmu1", frames=ipc(tmp_path, "f"), feedback=ipc(tmp_path, "b"), control=ipc(tmp_path, "c"))
    try:
        for k in range(200):
            eng.handle(wire.encode_frame(Frame("p1", k, float(m.times[k]), 0, m.joints, m.positions[k], m.valid[k],
                                               source="file")))
        p = eng.stats()["performers"]["p1"]
        assert (p["frames"], p["errors"], p["capture_errors"]) == (200, 0, 200)
        assert p["feedback"] > 150                           # all but the comparator's lag
        assert eng.last_error == "capture buffer of performer 'p1': MemoryError: cannot allocate the buffer"
    finally:
        eng.close()


def test_a_device_clock_away_from_zero_cuts_the_same_frames(live):
    """p4 streams the trial with every time 1000 s later: the events still count from its first
    frame (0.8-2.15 s), and the capture holds the trial's frames 60-282 with their own times."""
    motion, off = live["motion"], 1000.0
    for k in range(P1_FRAMES):
        live["driver"].send_frame(Frame("p4", k, off + float(motion.times[k]), 0, motion.joints, motion.positions[k],
                                        motion.valid[k], source="file"))
    end = _events(live["viewer"], "p4", "end")[0]
    assert (end.start_s, end.end_s) == (pytest.approx(0.8), pytest.approx(2.15))
    wait_for(lambda: control(live["eps"]["control"], {"cmd": "stats"})["stats"]["performers"]["p4"]["frames"]
             == P1_FRAMES)
    reply = _capture(live, performer="p4", name="offset")
    assert reply["ok"], reply
    assert (reply["frames"], reply["start_s"], reply["end_s"]) == (223, pytest.approx(0.5), pytest.approx(2.35))
    stored = Expert.load(reply["path"]).source
    assert np.array_equal(stored.times, off + motion.times[CUT])
    assert np.array_equal(stored.positions, motion.positions[CUT])


def test_load_all_gives_every_performer_and_new_ones_the_capture(live):
    """Last in this file: it restarts every performer of the lab's engine."""
    reply = _capture(live, performer="p1", name="for_all", load="all")
    assert reply["ok"], reply
    stats = control(live["eps"]["control"], {"cmd": "stats"})["stats"]["performers"]
    assert {"p1", "p2", "p3"} <= set(stats) and sorted(reply["loaded"]) == sorted(stats)
    assert {s["expert"] for s in stats.values()} == {"for_all"}
    assert live["engine"].default_expert == "for_all"
