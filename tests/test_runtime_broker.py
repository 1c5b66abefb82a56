"""Broker (XSUB/XPUB) and tap: drivers and viewers meet at one address; the tap prints what passes."""

from __future__ import annotations

import threading
import time

import numpy as np

from coach_live.model import JOINTS, Frame
from coach_live.runtime.broker import Broker
from coach_live.runtime.bus import Publisher, Subscriber
from _runtime_util import drain_probes, ipc, start, stop, wait_for, wait_status


def _frame(pid: str, seq: int) -> Frame:
    return Frame(pid, seq, seq / 100, time.monotonic_ns(), JOINTS, np.zeros((21, 3)), np.ones(21, bool))


def test_broker_joins_many_publishers_and_subscribers(tmp_path):
    broker = Broker(ipc(tmp_path, "front"), ipc(tmp_path, "back"))
    halt = threading.Event()
    t = threading.Thread(target=broker.run, args=(halt,))
    t.start()
    drivers = [Publisher(ipc(tmp_path, "front")) for _ in range(2)]
    viewers = [Subscriber(ipc(tmp_path, "back"), ("frame/",)) for _ in range(2)]
    only_p2 = Subscriber(ipc(tmp_path, "back"), ("frame/p2\x00",))
    try:
        for d in drivers:
            assert d.wait_subscribed("frame/", 10)  # subscriptions travel through the broker
        # the broker passes on a topic's first subscription only: probe until both viewers
        # receive, and see the broker pass on only_p2's own topic
        drain_probes(drivers[0], viewers, kind="frame")
        assert drivers[1].wait_subscribed("frame/p2\x00", 10)
        for k in range(30):
            drivers[0].send_frame(_frame("p1", k))
            drivers[1].send_frame(_frame("p2", k))
        for v in viewers:
            got = [v.recv(5.0) for _ in range(60)]
            assert all(got) and {m.name for m in got} == {"p1", "p2"}
            assert all(s.lost == 0 for s in v.counters.streams.values())
        p2 = [only_p2.recv(5.0) for _ in range(30)]
        assert all(m.name == "p2" for m in p2) and only_p2.recv(0.2) is None
    finally:
        for s in (*drivers, *viewers, only_p2):
            s.close()
        halt.set()
        t.join(10)
    # the proxy's own counts: every message the publishers sent (probes included), and the
    # subscriptions passed upstream ("frame/" once, "frame/p2\0" once, at least)
    assert broker.forwarded >= 60 and broker.subscriptions >= 2


def test_engine_behind_a_broker(tmp_path):
    """Driver, engine and viewer all connect to the broker; the engine does not loop its own output."""
    from _runtime_util import cmu_expert, cmu_learner
    from coach_live.runtime.engine_proc import EngineProcess

    motion = cmu_learner(1)                       # bundled CMU 02_05: a window and a cycle of it
    cmu_expert(1, tmp_path / "dj1.npz")
    front, back = ipc(tmp_path, "front"), ipc(tmp_path, "back")
    broker = Broker(front, back)
    engine = EngineProcess(str(tmp_path / "dj1.npz"), frames=back, feedback=front, control=ipc(tmp_path, "c"),
                           frames_bind=False, feedback_bind=False, mirror_frames=False)
    halt = threading.Event()
    threads = [threading.Thread(target=broker.run, args=(halt,)), threading.Thread(target=engine.run, args=(halt,))]
    for t in threads:
        t.start()
    viewer = Subscriber(back, ("feedback/", "status/"))
    driver = Publisher(front)
    try:
        assert driver.wait_subscribed("frame/", 10)
        wait_status(viewer)                 # the engine's output reaches the viewer
        for f in motion.frames("p1"):
            driver.send_frame(f)
            time.sleep(0.0005)  # paced like a driver (not a wait): the HWM is not exceeded
        driver.send_end("p1")
        got = []
        while (m := viewer.recv(30.0)) is not None and m.kind != "end":
            if m.kind == "feedback":                # the engine's status comes once a second
                got.append(m)
        assert m is not None and len(got) == motion.n_frames
        st = engine.stats()
        assert st["frames"] == motion.n_frames and st["late"] == 0 and st["malformed"] == 0
    finally:
        viewer.close()
        driver.close()
        halt.set()
        for t in threads:
            t.join(10)


def test_tap_prints_messages_and_rates(tmp_path):
    pub = Publisher(ipc(tmp_path, "out"), bind=True)
    tap = start("tap", "--connect", ipc(tmp_path, "out"), "--count", "25")
    lines: list[str] = []

    def read_lines() -> None:                   # the tap flushes every line
        for line in tap.stdout:
            lines.append(line)

    reader = threading.Thread(target=read_lines, daemon=True)
    reader.start()
    try:
        assert pub.wait_subscribed("frame/", 30)   # the tap's subscription is in: nothing is lost
        for k in range(20):
            pub.send_frame(_frame("p1", k))
        pub.send_status("engine", {"fps": 240.0, "lost": 0})
        pub.send_hello("p1", JOINTS, rate_hz=100.0)
        pub.send_raw(b"frame/p1\x00garbage")
        pub.send_end("p1")
        # a rate line comes once a second, while the tap waits for its 25th message
        wait_for(lambda: tap.poll() is not None or any(l.startswith("-- rates: ") for l in lines), 10)
        pub.send_frame(_frame("p1", 20))
        tap.wait(30)
        reader.join(10)
        err = tap.stderr.read()
    finally:
        pub.close()
        if tap.poll() is None:
            stop(tap)
    lines = [l.rstrip("\n") for l in lines]
    assert tap.returncode == 0, err
    assert sum("frame/p1" in l and " frame " in l for l in lines) == 21
    assert any("status/engine" in l and "fps=240.0" in l for l in lines)
    assert any("hello/p1" in l and "joints=21" in l for l in lines)
    assert any("MALFORMED" in l for l in lines) and any("end of stream" in l for l in lines)
    assert any(l.startswith("-- rates: ") and "frame/p1" in l for l in lines)
    assert all("lat=" in l for l in lines if " frame " in l and "frame/p1" in l)
