"""The engine process end to end on real data: live output equals offline output, row for row.

Chain: a session file of a learner → ``coach-live replay`` → ``coach-live engine`` → a
subscriber; compared with offline ``compare_motion`` of the same pair.  Experts and learners are
cut from the bundled CMU 02_05 trial (``_runtime_util``: three 1.5 s cycles of its repeated arm
movement as experts, three 300-frame windows from later in the trial as learners).
"""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
import zmq

from coach_live import wire
from coach_live.engine.config import EngineConfig
from coach_live.engine.expert import Expert
from coach_live.io import save_motion
from coach_live.io.session import SessionReader
from coach_live.model import Motion
from coach_live.runtime.bus import Publisher, Subscriber
from coach_live.runtime.engine_proc import EngineProcess
from _runtime_util import cmu_expert, cmu_learner, control, ipc, join, start, stop, wait_for, wait_status
from _runtime_util import offline_feedback as _offline
from _runtime_util import collect_feedback as _collect
from _runtime_util import same_rows as _same_rows
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Expert files cmu1/2/3 and learner motions 1/2/3 (real CMU data bundled with the package)."""
    d = tmp_path_factory.mktemp("lab")
    out = {"dir": d}
    for k in (1, 2, 3):
        out[f"expert{k}"] = cmu_expert(k, d / f"cmu{k}.npz")
        out[f"learner{k}"] = cmu_learner(k)
    save_motion(out["learner1"], d / "learner1.session")
    out["session"] = d / "learner1.session"
    return out


def _engine_proc(tmp: Path, *args: str):
    eps = {k: ipc(tmp, k) for k in ("frames", "feedback", "control")}
    proc = start("engine", "--frames", eps["frames"], "--feedback", eps["feedback"],
                 "--control", eps["control"], *args)
    wait_for(lambda: proc.poll() is not None or _alive(eps["control"]), 60)
    assert proc.poll() is None, proc.communicate()
    return proc, eps


def _alive(endpoint: str) -> bool:
    try:
        return control(endpoint, {"cmd": "stats"}, timeout_s=0.5)["ok"]
    except TimeoutError:
        return False


def test_replay_through_engine_equals_offline_compare(lab, tmp_path):
    offline = _offline(lab["expert1"], lab["learner1"])
    # every output published (--stale-after 0): at 4x on a loaded machine the engine would rightly drop
    # late feedback as stale, and this test pins live == offline, not the staleness rule
    engine, eps = _engine_proc(tmp_path, "--expert", str(lab["expert1"]), "--stale-after", "0")
    viewer = Subscriber(eps["feedback"], ("feedback/", "status/"))
    stalled = Subscriber(eps["feedback"], ("",), hwm=1)  # a consumer that stops reading
    replay = None
    try:
        wait_status(viewer)   # both subscriptions have reached the engine before the replay starts
        wait_status(stalled)  # (its one message read; it reads nothing more)
        replay = start("replay", str(lab["session"]), "--speed", "4", "--frames", eps["frames"])
        live = _collect(viewer, {"p1"})["p1"]
        _same_rows(live, offline, tmp_path)
        assert viewer.counters.streams["feedback/p1"].lost == 0
        stats = control(eps["control"], {"cmd": "stats"})["stats"]
        assert stats["frames"] == lab["learner1"].n_frames and stats["feedback"] == len(offline)
        assert stats["lost"] == stats["late"] == stats["malformed"] == stats["errors"] == 0
        assert stats["latency_p99_ms"] is not None
    finally:
        if replay is not None:
            stop(replay)
        stop(engine)
        viewer.close()
        stalled.close()


@pytest.mark.parametrize("lag", [0, 5])
def test_engine_at_another_lag_equals_offline_compare_at_that_lag(lab, tmp_path, lag):
    """``coach-live engine --lag N`` publishes what ``compare --lag N`` computes, row for row,
    and says N in its status; another lag does give other rows (the setting is not ignored)."""
    config = EngineConfig(lag=lag)
    offline = _offline(lab["expert1"], lab["learner1"], config=config)
    assert [f.expert_frame for f in offline] != [f.expert_frame for f in _offline(lab["expert1"], lab["learner1"])]
    engine, eps = _engine_proc(tmp_path, "--expert", str(lab["expert1"]), "--stale-after", "0", "--lag", str(lag))
    viewer = Subscriber(eps["feedback"], ("feedback/", "status/"))
    replay = None
    try:
        assert wait_status(viewer).body["settings"] == config.to_dict()
        replay = start("replay", str(lab["session"]), "--speed", "4", "--frames", eps["frames"])
        _same_rows(_collect(viewer, {"p1"})["p1"], offline, tmp_path)
    finally:
        if replay is not None:
            stop(replay)
        stop(engine)
        viewer.close()


def test_three_performers_each_with_own_expert_no_cross_talk(lab, tmp_path):
    cfg = tmp_path / "three.toml"
    cfg.write_text("name = 'three athletes'\n" + "".join(
        f"[performers.a{k}]\nexpert = '{lab[f'expert{k}']}'\n" for k in (1, 2, 3)))
    offline = {f"a{k}": _offline(lab[f"expert{k}"], lab[f"learner{k}"], f"a{k}") for k in (1, 2, 3)}
    engine, eps = _engine_proc(tmp_path, "--config", str(cfg))
    viewer = Subscriber(eps["feedback"], ("feedback/", "status/"))
    status = Subscriber(eps["feedback"], ("status/",))
    driver = Publisher(eps["frames"])
    try:
        join(driver, viewer, "frame/")
        wait_status(viewer)                    # the engine has the viewer's subscriptions
        streams = [list(lab[f"learner{k}"].frames(f"a{k}")) for k in (1, 2, 3)]
        for k in range(max(map(len, streams))):  # interleaved, as three drivers would send them
            for s in streams:
                if k < len(s):
                    driver.send_frame(s[k])
            time.sleep(0.0005)  # paced (not a wait): 900 frames at once would exceed the HWM
        for pid in offline:
            driver.send_end(pid)
        live = _collect(viewer, set(offline))
        for pid in offline:
            assert all(fb.performer_id == pid for fb in live[pid])
            _same_rows(live[pid], offline[pid], tmp_path)
        perfs = control(eps["control"], {"cmd": "stats"})["stats"]["performers"]
        assert {p: v["expert"] for p, v in perfs.items()} == {f"a{k}": str(lab[f"expert{k}"]) for k in (1, 2, 3)}
        def finished_status():  # status/engine once a second, until it shows all three streams ended
            s = status.recv(0.5)
            ok = s and [v["streams_ended"] for v in s.body.get("performers", {}).values()] == [1, 1, 1]
            return ok and s
        m = wait_for(finished_status, 10)
        assert m.topic == "status/engine" and {"fps", "latency_p50_ms", "latency_p99_ms", "lost"} <= set(m.body)
        assert [v["frames"] for v in m.body["performers"].values()] == [len(s) for s in streams]
    finally:
        driver.close()
        viewer.close()
        status.close()
        stop(engine)


def test_dropped_reordered_and_malformed_input_is_counted_and_alignment_goes_on(lab, tmp_path):
    motion = lab["learner1"]
    frames = list(motion.frames("p1"))
    rng = np.random.default_rng(11)
    lost = {k for k in range(1, len(frames)) if rng.random() < 0.05}
    order = [k for k in range(len(frames)) if k not in lost]
    swaps = list(range(5, len(order) - 1, 25))
    for i in swaps:
        order[i], order[i + 1] = order[i + 1], order[i]
    # the engine drops late frames, so it compares exactly the frames that arrived in order
    accepted = [k for i, k in enumerate(order) if k > max(order[:i], default=-1)]
    kept = Motion(motion.times[accepted], motion.positions[accepted], motion.valid[accepted], motion.joints,
                  motion.rate_hz, dict(motion.meta))
    offline = _offline(lab["expert1"], kept)
    eps = {k: ipc(tmp_path, k) for k in ("frames", "feedback", "control")}
    engine = EngineProcess(str(lab["expert1"]), frames=eps["frames"], feedback=eps["feedback"],
                           control=eps["control"])
    halt = threading.Event()
    thread = threading.Thread(target=engine.run, args=(halt,))
    thread.start()
    viewer = Subscriber(eps["feedback"], ("feedback/", "status/"))
    junk = zmq.Context.instance().socket(zmq.XPUB)   # a PUB that also hears the subscriptions
    junk.connect(eps["frames"])
    driver = Publisher(eps["frames"])
    try:
        join(driver, viewer, "frame/")
        wait_status(viewer)                    # the engine has the viewer's subscriptions
        assert junk.poll(10_000) and junk.recv().startswith(b"\x01")   # the engine subscribed
        for i, k in enumerate(order):
            f = frames[k]
            f.seq = k
            f.time_s = float(motion.times[k] - motion.times[0])
            driver.send_frame(f)
            if i % 50 == 0:
                junk.send(b"frame/p1\x00not a header")
        driver.send_end("p1")
        live = _collect(viewer, {"p1"})["p1"]
        _same_rows(live, offline, tmp_path, skip=("seq",))  # seq: the live stream keeps its numbering
        assert max(fb.expert_frame for fb in live) >= 0.9 * Expert.load(lab["expert1"]).n_frames
        st = control(eps["control"], {"cmd": "stats"})["stats"]
        assert st["late"] == len(order) - len(accepted) == len(swaps)
        assert st["lost"] == len(lost) and st["frames"] == len(accepted)
        assert st["malformed"] == len(range(0, len(order), 50))
    finally:
        halt.set()
        thread.join(10)
        for s in (driver, viewer):
            s.close()
        junk.close(0)


def test_kill_engine_mid_session_recorder_driver_and_viewer_resume(lab, tmp_path):
    engine, eps = _engine_proc(tmp_path, "--expert", str(lab["expert1"]))
    session = tmp_path / "rec.session"
    recorder = start("record", "-o", str(session), "--connect", eps["feedback"])
    viewer = Subscriber(eps["feedback"], ("feedback/",))
    driver = Publisher(eps["frames"])  # one driver socket for the whole test: never restarted
    frames = list(lab["learner1"].frames("p1"))
    rate_hz = lab["learner1"].rate_hz
    seen: list[wire.Message] = []

    def send_until(start_seq: int, done: Callable[[int], object], what: Callable[[], str]) -> int:
        """Stream frames from ``start_seq`` on, as a live driver does, until ``done(seq)`` (fail
        with ``what()`` after a minute)."""
        seq = start_seq
        deadline = time.monotonic() + 60
        while not done(seq):
            assert time.monotonic() < deadline, what()
            f = frames[seq % len(frames)]
            f.seq, f.time_s = seq, seq / rate_hz
            driver.send_frame(f)
            seq += 1
            time.sleep(0.005)  # paced like a driver (not a wait), the viewer read in between
            while (m := viewer.recv(0)) is not None:
                seen.append(m)
        return seq

    def send_until_feedback(start_seq: int, n_feedback: int) -> int:
        target = len(seen) + n_feedback
        return send_until(start_seq, lambda _: len(seen) >= target, lambda: "no feedback")

    try:
        join(driver, viewer, "frame/")
        # the recorder has the engine's status on disk: its subscription reached the engine
        wait_for(lambda: recorder.poll() is not None or "status" in [k for k, _ in _recorded(session)], 30)
        assert recorder.poll() is None, recorder.communicate()
        seq = send_until_feedback(0, 20)
        before_kill = [m.seq for m in seen]
        # the kill comes once the recorder has what the viewer saw: a SIGKILLed publisher loses
        # what it still queued for one subscriber after writing it to another (ZeroMQ keeps a
        # queue per peer), and this test is about the recorder keeping what it has, not that
        wait_for(lambda: _recorded_has(session, before_kill, seq), 30)
        engine.send_signal(signal.SIGKILL)
        engine.wait(10)
        engine, eps2 = _engine_proc(tmp_path, "--expert", str(lab["expert1"]))
        n_before = len(seen)
        after = send_until_feedback(seq + 50, 20)  # same driver and viewer sockets, nothing restarted
        assert len(seen) >= n_before + 20
        # the recorder (another process, as starved as any on a loaded machine) reconnects on its
        # own schedule: it may subscribe to the new engine only after the viewer has its 20, or
        # still hold the new engine's messages in its socket.  The driver streams on, as a live one
        # does, until the recording holds a frame of the new engine (looked for every 20 frames:
        # each look reads the whole file); a recorder that never reconnected records none, and fails
        send_until(after, lambda s: (s - after) % 20 == 0 and any(kind == "frame" and n >= seq + 50
                                                                  for kind, n in _recorded(session)),
                   lambda: f"the recorder (exit status {recorder.poll()}) recorded no frame of the new engine")
        stop(recorder)
        assert recorder.returncode == 0
        recorded = [wire.decode(d) for _, d in SessionReader.open(session).records()]
        rec_fb = {m.seq for m in recorded if m.kind == "feedback"}
        assert set(before_kill) <= rec_fb  # everything up to the kill is in the session
        rec_frames = [m.seq for m in recorded if m.kind == "frame"]
        pre = [s for s in rec_frames if s < seq]
        assert pre == list(range(len(pre))) and len(pre) > max(before_kill)  # no frame missing
        assert any(s > seq for s in rec_frames)  # and the recorder went on after the restart
    finally:
        driver.close()
        viewer.close()
        stop(engine)
        if recorder.poll() is None:
            stop(recorder)


def _recorded(session: Path) -> list[tuple[str, int]]:
    """(kind, seq) of the messages a running recorder has written so far (none before its header)."""
    from coach_live.errors import FormatError

    try:
        return [wire.peek(d)[1:3] for _, d in SessionReader.open(session).records()]
    except (FileNotFoundError, FormatError):
        return []


def _recorded_has(session: Path, feedback_seqs: list[int], frames: int) -> bool:
    """Whether a running recorder has written every feedback in ``feedback_seqs`` and at least
    ``frames`` frames, so far."""
    recorded = _recorded(session)
    feedback = {seq for kind, seq in recorded if kind == "feedback"}
    return set(feedback_seqs) <= feedback and sum(kind == "frame" for kind, _ in recorded) >= frames


def test_control_requests_change_the_live_comparator(lab, tmp_path):
    eps = {k: ipc(tmp_path, k) for k in ("frames", "feedback", "control")}
    engine = EngineProcess(str(lab["expert1"]), frames=eps["frames"], feedback=eps["feedback"],
                           control=eps["control"], expert_dirs=[lab["dir"]])
    try:
        frames = list(lab["learner1"].frames("p1"))
        for f in frames[:120]:
            engine.handle(wire.encode_frame(f))
        assert engine.control({"cmd": "set_level", "value": "limb"})["ok"]
        assert engine.control({"cmd": "set_sensitivity", "value": 0.5})["ok"]
        assert engine.control({"cmd": "set_joint", "joint": "r_knee", "enabled": False})["ok"]
        assert engine.control({"cmd": "set_tolerance", "value": 0.3})["ok"]
        comp = engine.performers["p1"].comparator
        outs = comp.update(frames[120])
        assert outs and outs[-1].level == "limb" and outs[-1].sensitivity == 0.5
        assert not outs[-1].enabled[outs[-1].joints.index("r_knee")]
        assert engine.control({"cmd": "reset_repetition"})["reset"] == ["p1"]
        hello = engine.control({"cmd": "hello"})["performers"]["p1"]
        assert hello["units"] == "m" and hello["joints"] == list(frames[0].joints)
        assert engine.control({"cmd": "load_expert", "expert": str(lab["expert2"]), "performer": "p1"})["ok"]
        assert engine.performers["p1"].comparator is None and engine.performers["p1"].expert == str(lab["expert2"])
        bad = [engine.control(r) for r in ({"cmd": "set_level", "value": "toe"}, {"cmd": "nope"},
                                           {"cmd": "load_expert", "expert": "no_such_expert"},
                                           {"cmd": "set_joint", "joint": "tail", "enabled": True}, [])]
        assert not any(r["ok"] for r in bad) and all(r["error"] for r in bad)
        assert "toe" in bad[0]["error"] and "unknown command" in bad[1]["error"]
        # through the real REP socket, with a request that is not JSON
        thread_stop = threading.Event()
        t = threading.Thread(target=engine.run, args=(thread_stop,))
        t.start()
        try:
            req = zmq.Context.instance().socket(zmq.REQ)
            req.connect(eps["control"])
            req.send(b"{not json")
            assert req.poll(10_000)
            assert "not JSON" in req.recv_json()["error"]
            req.close(0)
            assert control(eps["control"], {"cmd": "stats"})["stats"]["control_errors"] == 1
        finally:
            thread_stop.set()
            t.join(10)
    finally:
        if not engine.sub.socket.closed:
            engine.close()


def test_latency_window_counts_every_output_and_keeps_the_newest():
    """``add(lat, count)`` records one sample per output (an input that completes several outputs
    weighs as much as they do); the window keeps the newest ``size`` samples."""
    from coach_live.runtime.stats import LatencyWindow

    w = LatencyWindow(size=8)
    assert w.percentiles_ms() == [None, None]
    w.add(1_000_000, 3)
    w.add(5_000_000)
    assert w.percentiles_ms((0, 50, 100)) == [1.0, 1.0, 5.0]
    w.add(2_000_000, 8)  # overwrites the whole ring
    assert w.percentiles_ms((0, 100)) == [2.0, 2.0]
