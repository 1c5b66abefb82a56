"""Session files, the recorder process and replay: append-only, crash-tolerant, bit-exact.

Real data: the bundled CMU dribble-and-shoot (494 frames, 120 Hz)."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from coach_live import wire
from coach_live.errors import FormatError
from coach_live.io import load_motion, save_motion
from coach_live.io.session import SessionReader, SessionWriter
from coach_live.model import JOINTS, Frame
from coach_live.runtime.bus import Publisher, Subscriber
from _bundled import dribble_shoot, dribble_shoot_path
from _runtime_util import finish, ipc, start, stop, wait_for


def _frame(seq: int, pid: str = "p1") -> Frame:
    return Frame(pid, seq, seq / 100, time.monotonic_ns(), JOINTS, np.full((21, 3), float(seq)), np.ones(21, bool))


def test_writer_reader_round_trip_and_truncated_tail(tmp_path):
    path = tmp_path / "a.session"
    msgs = [wire.encode_frame(_frame(k)) for k in range(30)]
    with SessionWriter(path, {"note": "x"}) as w:
        for k, m in enumerate(msgs):
            w.write(k * 10, m)
            if k % 10 == 9:
                w.flush()
    r = SessionReader.open(path)
    assert r.meta["note"] == "x" and r.meta["protocol"] == [wire.VERSION_MAJOR, wire.VERSION_MINOR]
    assert list(r.records()) == [(k * 10, m) for k, m in enumerate(msgs)] and not r.truncated
    size = path.stat().st_size
    os.truncate(path, size - 7)  # a crash in the middle of writing the last chunk
    r = SessionReader.open(path)
    got = list(r.records())
    assert got == [(k * 10, m) for k, m in enumerate(msgs[:20])] and r.truncated and r.ignored_bytes > 0
    with pytest.raises(FormatError, match="already exists"):
        SessionWriter(path)
    (tmp_path / "b.session").write_bytes(b"not a session")
    with pytest.raises(FormatError, match="not a coach_live session"):
        SessionReader.open(tmp_path / "b.session")


def test_corrupt_chunk_stops_reading_there(tmp_path):
    path = tmp_path / "c.session"
    with SessionWriter(path) as w:
        for k in range(3):
            w.write(k, wire.encode_frame(_frame(k)))
            w.flush()
    data = bytearray(path.read_bytes())
    data[-5] ^= 0xFF  # flip a byte of the last chunk: its CRC no longer matches
    path.write_bytes(bytes(data))
    r = SessionReader.open(path)
    assert [t for t, _ in r.records()] == [0, 1] and r.truncated


def test_load_motion_reads_a_session_of_real_data(tmp_path):
    motion = dribble_shoot()                     # bundled CMU: 494 frames at 120 Hz
    path = tmp_path / "dribble.session"
    save_motion(motion, path)
    back = load_motion(path)
    assert back.joints == motion.joints and back.n_frames == motion.n_frames == 494
    assert back.positions.tobytes() == motion.positions.tobytes()
    assert np.array_equal(back.valid, motion.valid) and back.rate_hz == pytest.approx(120.0)


def _records(path) -> list:
    """The records a recorder has flushed to ``path`` so far (none before its header)."""
    try:
        return list(SessionReader.open(path).records())
    except (FileNotFoundError, FormatError):
        return []


def test_recorder_killed_keeps_everything_up_to_the_kill(tmp_path):
    ep = ipc(tmp_path, "out")
    pub = Publisher(ep, bind=True)
    out = tmp_path / "rec.session"
    rec = start("record", "-o", str(out), "--connect", ep)
    try:
        assert pub.wait_subscribed("frame/", 30)
        for k in range(200):
            pub.send_frame(_frame(k))
            time.sleep(0.001)  # paced like a driver (not a wait)
        pub.send_status("engine", {"fps": 1})
        # the recorder flushes at least every 100 ms: kill it once all it received is on disk
        wait_for(lambda: rec.poll() is not None or len(_records(out)) == 201, 30)
        assert rec.poll() is None, rec.communicate()
        rec.send_signal(signal.SIGKILL)
        rec.wait(10)
    finally:
        pub.close()
    r = SessionReader.open(out)
    kinds = [wire.decode(d).kind for _, d in r.records()]
    assert kinds.count("frame") == 200 and kinds[-1] == "status"
    assert [wire.decode(d).seq for _, d in r.records()][:200] == list(range(200))


def test_recorder_counts_a_restarted_stream_without_false_late_frames(tmp_path):
    """A stream that ends and starts again from sequence 0 (a looping replay) is not counted late."""
    import threading

    from coach_live.runtime.recorder import Recorder

    ep = ipc(tmp_path, "out")
    pub = Publisher(ep, bind=True)
    rec = Recorder(tmp_path / "rec.session", ep)
    halt = threading.Event()
    worker = threading.Thread(target=rec.run, args=(halt,))
    worker.start()
    try:
        assert pub.wait_subscribed("frame/", 10)
        for k in range(20):                     # first pass
            pub.send_frame(_frame(k))
        pub.send_end("p1")
        for k in range(20):                     # second pass, numbered from 0 again
            pub.send_frame(_frame(k))
        pub.send_frame(_frame(5))               # a really late frame within the second pass
        pub.send_end("p1")
        wait_for(lambda: len(_records(tmp_path / "rec.session")) == 43, 10)   # 41 frames, 2 ends
    finally:
        halt.set()
        worker.join(10)
        pub.close()
    stream = rec.stats()["streams"]["frame/p1"]
    assert stream["received"] == 41 and stream["late"] == 1 and stream["lost"] == 0


def test_replay_republishes_recorded_bytes_with_end_of_stream(tmp_path):
    motion = dribble_shoot()
    path = tmp_path / "s.session"
    save_motion(motion, path)
    sub = Subscriber(ipc(tmp_path, "frames"), ("frame/", "hello/"), bind=True)
    proc = start("replay", str(path), "--speed", "20", "--loop", "--frames", sub.endpoint)
    try:
        got = []
        while sum(m.kind == "end" for m in got) < 2:  # two passes
            m = sub.recv(30.0)
            assert m is not None, "replay stopped sending"
            got.append(m)
    finally:
        stop(proc)
        sub.close()
    first = got[:next(i for i, m in enumerate(got) if m.kind == "end") + 1]
    frames = [m.body for m in first if m.kind == "frame"]
    assert first[0].kind == "hello" and first[0].body["joints"] == list(motion.joints)
    assert len(frames) == 494 and first[-1].kind == "end"
    assert np.stack([f.positions for f in frames]).tobytes() == motion.positions.tobytes()
    assert all(m.capture_ns > 0 for m in first if m.kind == "frame")  # restamped with this host's clock
    sends = [m.send_ns for m in first if m.kind == "frame"]
    assert sends == sorted(sends)


def test_replay_of_a_motion_file_and_missing_file_error(tmp_path):
    sub = Subscriber(ipc(tmp_path, "frames"), ("frame/",), bind=True)
    proc = start("replay", str(dribble_shoot_path()), "--speed", "0",
                 "--performer", "coach", "--frames", sub.endpoint)
    try:
        frames = []
        while True:
            m = sub.recv(30.0)
            assert m is not None
            if m.kind == "end":
                break
            frames.append(m)
        assert len(frames) == 494 and {m.name for m in frames} == {"coach"} and m.name == "coach"
    finally:
        out, err = stop(proc)
        sub.close()
    proc = start("replay", str(tmp_path / "nope.session"))
    out, err = finish(proc)
    assert proc.returncode == 2 and "does not exist" in err and "Traceback" not in err
