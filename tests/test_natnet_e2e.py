"""End to end: NatNet simulator replaying a learner → NatNet driver → engine.

Expert and learner come from the bundled CMU 02_05 trial (``_runtime_util``): the expert is one
1.5 s cycle of its repeated arm movement, the learner a 300-frame window from later in the trial
(the 41 markers of the ``cmu41`` set, or their joint centres).

The live feedback is compared with the offline ``compare_motion`` of the same learner:

- joint centres streamed as the ``coach_live`` marker set reach the driver rounded to float32
  (NatNet carries float32), so the live feedback equals, **exactly** (every field, every frame),
  the offline compare of DJAsym1 with its positions rounded to float32; and agrees with the
  offline compare of the float64 recording to well under a millimetre;
- the raw 41 markers streamed and turned into joint centres by the driver's marker set give the
  same frames, expert frames and timing states as offline ``coach-live compare`` of the pair,
  with differences within float32 rounding of the markers;
- through ZeroMQ and the runtime's ``EngineProcess`` the feedback stream equals the offline
  compare of the float32-rounded learner exactly, frame for frame;
- the real processes (``simulate natnet`` and ``drive natnet`` CLIs, ZeroMQ in between) with 5 %
  loss and jitter complete, and the driver's status reports the loss.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest

import coach_live.engine.offline as engine
from _natnet_util import free_udp_ports
from coach_live.engine.comparator import Comparator
from coach_live.engine.expert import Expert
from coach_live.io import save_motion
from _runtime_util import cmu_expert, cmu_learner, cmu_recording, wait_status
from conftest import REPO
from drivers.natnet.driver import NatNetDriver
from simulators.natnet.recording import Recording
from simulators.natnet.server import NatNetServer

FIELDS = ("frame", "expert_frame", "time_s", "diff", "distance", "tempo", "timing", "learner", "expert")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """(expert, the learner as a session file for the simulator's CLI, the learner's motion)."""
    d = tmp_path_factory.mktemp("natnet_e2e")
    motion = cmu_learner(1)
    save_motion(motion, d / "learner.session")
    return Expert.load(cmu_expert(1, d / "cmu1.npz")), d / "learner.session", motion


def _live(expert: Expert, rec: Recording, n: int) -> tuple[list, NatNetDriver]:
    comp = Comparator(expert)
    out: list = []
    with NatNetServer(rec, command_port=0, data_port=0, speed=4.0, wait_for_client=True).start() as server, \
            NatNetDriver("127.0.0.1", command_port=server.command_port) as driver:
        got, deadline = 0, time.monotonic() + 30
        while got < n and time.monotonic() < deadline:
            for frame in driver.read(0.05):
                out.extend(comp.update(frame))
                got += 1
    out.extend(comp.finish())
    assert got == n
    return out, driver


def _same(a, b, exact: bool, atol: float = 0.0) -> None:
    assert len(a) == len(b) and len(a) > 0
    for fa, fb in zip(a, b):
        for name in FIELDS:
            x, y = getattr(fa, name), getattr(fb, name)
            if exact or name in ("frame", "expert_frame", "timing"):
                np.testing.assert_array_equal(x, y, err_msg=name)
            else:
                np.testing.assert_allclose(x, y, rtol=0, atol=atol, err_msg=name)


def test_live_equals_offline_compare_exactly_for_float32_input(data):
    expert, _, motion = data
    live, driver = _live(expert, Recording.from_motion(motion), motion.n_frames)
    assert driver.stats.lost == driver.stats.late == 0
    rounded = replace(motion, positions=motion.positions.astype(np.float32).astype(np.float64))
    _same(live, engine.compare_motion(expert, rounded), exact=True)
    _same(live, engine.compare_motion(expert, motion), exact=False, atol=1e-5)


def test_live_markers_match_offline_compare(data):
    expert, _, motion = data
    live, _ = _live(expert, cmu_recording(1), motion.n_frames)
    _same(live, engine.compare_motion(expert, motion), exact=False, atol=1e-5)


def _cli(module: str, *args: str) -> subprocess.Popen:
    code = (f"import argparse, sys, {module} as m; p = argparse.ArgumentParser(); m.add_arguments(p); "
            "sys.exit(m.run(p.parse_args(sys.argv[1:])))")
    return subprocess.Popen([sys.executable, "-c", code, *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def test_processes_with_loss_and_jitter_complete_and_report_loss(data):
    from coach_live.runtime.bus import Subscriber

    expert, path, motion = data
    cport, dport = free_udp_ports(2)
    sub = Subscriber("tcp://127.0.0.1:0", topics=("frame/", "status/", "hello/"), bind=True)
    sim = _cli("simulators.natnet", str(path), "--command-port", str(cport), "--data-port", str(dport),
               "--wait", "--speed", "2", "--drop", "0.05", "--jitter-ms", "4", "--seed", "5")
    drv = _cli("drivers.natnet", "--server", "127.0.0.1", "--command-port", str(cport),
               "--frames", sub.endpoint)
    comp = Comparator(expert)
    feedback, statuses, hellos, frames = [], [], [], 0
    try:
        deadline = time.monotonic() + 40
        while sim.poll() is None and time.monotonic() < deadline:
            msg = sub.recv(0.1)
            if msg is None:
                continue
            if msg.kind == "hello":
                hellos.append((frames, msg.body))
            elif msg.kind == "frame":
                frames += 1
                feedback.extend(comp.update(msg.body))
            elif msg.kind == "status":
                statuses.append(msg.body)
        end = time.monotonic() + 2.5                       # the driver's next status after the end
        while time.monotonic() < end:
            msg = sub.recv(0.1)
            if msg is not None and msg.kind == "status":
                statuses.append(msg.body)
        feedback.extend(comp.finish())
        assert sim.returncode == 0, sim.stderr.read().decode()
        sim_out = sim.stdout.read().decode()
    finally:
        for p in (drv, sim):
            if p.poll() is None:
                p.terminate()
            p.wait(10)
        sub.close()
    assert hellos and hellos[0][0] == 0                           # announced before the first frame,
    assert all(tuple(h["joints"]) == motion.joints for _, h in hellos)   # and the same again with each status
    assert len(hellos) <= len(statuses) + 1
    last = statuses[-1]
    assert last["driver"] == "natnet" and any(s["connected"] for s in statuses)
    assert 0 < last["lost"] < 0.15 * motion.n_frames
    sent, dropped = map(int, re.search(r"sent (\d+) frames \((\d+) dropped", sim_out).groups())
    assert sent == motion.n_frames and last["lost"] >= dropped     # each frame the simulator dropped is a gap
    # every frame sent is delivered, counted lost (a gap in the frame numbers) or seen late: the
    # jitter can let a frame overtake the one before (a loaded machine sends both at once), and the
    # older, arriving second, is dropped as late; mid-stream its gap was counted lost already, but
    # a first frame overtaken by the second is late without a gap (no number came before it)
    assert frames == last["frames"]
    assert frames + last["lost"] <= motion.n_frames <= frames + last["lost"] + last["late"]
    assert len(feedback) > 0.5 * len(engine.compare_motion(expert, motion))


def test_cli_rejects_bad_arguments(tmp_path):
    import drivers.natnet as drv
    import simulators.natnet as sim
    from coach_live.errors import CoachLiveError

    p = argparse.ArgumentParser()
    sim.add_arguments(p)
    with pytest.raises(CoachLiveError, match="no such file"):
        sim.run(p.parse_args([str(tmp_path / "missing.trc")]))
    with pytest.raises(CoachLiveError, match="not supported"):
        sim.run(p.parse_args([str(tmp_path / "x.trc"), "--bitstream", "9.0"]))
    p = argparse.ArgumentParser()
    drv.add_arguments(p)
    with pytest.raises(CoachLiveError, match="--bitstream"):
        drv.run(p.parse_args(["--server", "127.0.0.1", "--bitstream", "1.0"]))


def _tcp() -> str:
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return f"tcp://127.0.0.1:{port}"


def test_through_the_engine_process_equals_offline_compare(data, tmp_path):
    """Driver → ZeroMQ → EngineProcess → ZeroMQ feedback: every output frame equals offline compare
    of the float32-rounded learner exactly (the end message flushes the last frames)."""
    import threading

    from coach_live.runtime.bus import Publisher, Subscriber
    from coach_live.runtime.engine_proc import EngineProcess

    expert, _, motion = data
    expert_file = expert.save(tmp_path / "dj1")
    frames_ep, feedback_ep, control_ep = _tcp(), _tcp(), _tcp()
    eng = EngineProcess(str(expert_file), frames=frames_ep, feedback=feedback_ep, control=control_ep,
                        stale_after_s=None)  # every output, the calibration burst included, as offline
    stop = threading.Event()
    thread = threading.Thread(target=eng.run, args=(stop,), daemon=True)
    thread.start()
    sub = Subscriber(feedback_ep, topics=("feedback/", "status/"))
    pub = Publisher(frames_ep)
    got: list = []
    try:
        assert pub.wait_subscribed("frame/", 5.0)
        wait_status(sub)                    # the engine has the subscription: no output is missed
        pub.send_hello("p1", motion.joints, source="optical")
        with NatNetServer(Recording.from_motion(motion), command_port=0, data_port=0, speed=2.0,
                          wait_for_client=True).start() as server, \
                NatNetDriver("127.0.0.1", command_port=server.command_port) as driver:
            sent, deadline = 0, time.monotonic() + 30
            while sent < motion.n_frames and time.monotonic() < deadline:
                for f in driver.read(0.05):
                    pub.send_frame(f)
                    sent += 1
                while (m := sub.recv(0)) is not None:
                    if m.kind == "feedback":
                        got.append(m.body)
        pub.send_end("p1")
        reference = engine.compare_motion(expert, replace(
            motion, positions=motion.positions.astype(np.float32).astype(np.float64)))
        deadline = time.monotonic() + 10
        while len(got) < len(reference) and time.monotonic() < deadline:
            m = sub.recv(0.1)
            if m is not None and m.kind == "feedback":
                got.append(m.body)
    finally:
        stop.set()
        thread.join(5)
        pub.close()
        sub.close()
    assert sent == motion.n_frames
    _same(got, reference, exact=True)
