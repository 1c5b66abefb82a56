"""Publisher/Subscriber over real ZeroMQ sockets: delivery, filtering, counters, slow consumers."""

from __future__ import annotations

import time

import numpy as np
import pytest
import zmq

from coach_live import wire
from coach_live.model import JOINTS, Frame
from coach_live.runtime.bus import Publisher, Subscriber
from _runtime_util import free_tcp, ipc, join


def _frame(pid: str, seq: int) -> Frame:
    return Frame(pid, seq, seq / 240, time.monotonic_ns(), JOINTS, np.full((21, 3), seq, float),
                 np.ones(21, bool))


def _pair(endpoint: str, topics=("frame/",), **sub_kw):
    sub = Subscriber(endpoint, topics, bind=True, **sub_kw)
    pub = Publisher(sub.endpoint)
    join(pub, sub, topics[0])
    return pub, sub


@pytest.mark.parametrize("transport", ["ipc", "tcp"])
def test_frames_status_events_arrive_in_order(tmp_path, transport):
    ep = ipc(tmp_path, "bus") if transport == "ipc" else free_tcp()
    pub, sub = _pair(ep, ("",))
    try:
        for k in range(50):
            pub.send_frame(_frame("p1", k))
        pub.send_status("engine", {"fps": 1.0})
        pub.send_end("p1")
        got = [sub.recv(5.0) for _ in range(52)]
        assert [m.seq for m in got[:50]] == list(range(50))
        assert np.array_equal(got[49].body.positions, np.full((21, 3), 49.0))
        assert got[50].kind == "status" and got[50].body == {"fps": 1.0}
        assert got[51].kind == "end"
        assert sub.counters.streams["frame/p1"].lost == 0 and sub.counters.malformed == 0
    finally:
        pub.close()
        sub.close()


def test_topic_filter_separates_performers(tmp_path):
    pub, sub = _pair(ipc(tmp_path, "f"), ("frame/p1\x00",))
    try:
        for k in range(5):
            pub.send_frame(_frame("p10", k))
            pub.send_frame(_frame("p1", k))
        names = [sub.recv(5.0).name for _ in range(5)]
        assert names == ["p1"] * 5 and sub.recv(0.2) is None
    finally:
        pub.close()
        sub.close()


def test_malformed_messages_are_counted_and_skipped(tmp_path):
    sub = Subscriber(ipc(tmp_path, "m"), ("",), bind=True)
    raw = zmq.Context.instance().socket(zmq.PUB)
    raw.connect(sub.endpoint)
    try:
        good = wire.encode_frame(_frame("p1", 0))
        deadline = time.monotonic() + 10
        while sub.recv(0.05) is None:  # slow joiner: resend until the subscription is in place
            assert time.monotonic() < deadline
            raw.send(good)
        for junk in (b"garbage", good[:-3], b"frame/p1\x00" + b"\x00" * 40):
            raw.send(junk)
        raw.send(wire.encode_frame(_frame("p1", 1)))
        m = sub.recv(5.0)
        while m.seq == 0:  # extra copies of the joining message
            m = sub.recv(5.0)
        assert m.seq == 1 and sub.counters.malformed == 3
        assert "magic" in sub.counters.last_error  # the last junk: a header of zeros
    finally:
        raw.close(0)
        sub.close()


def test_gaps_and_reordering_are_counted(tmp_path):
    pub, sub = _pair(ipc(tmp_path, "g"))
    rng = np.random.default_rng(3)
    order = [k for k in range(400) if rng.random() > 0.05]  # 5 % lost
    dropped = 400 - len(order)
    swaps = range(1, len(order) - 1, 20)  # and some swapped pairs (not the first: it sets the base)
    for i in swaps:
        order[i], order[i + 1] = order[i + 1], order[i]
    try:
        for k in order:
            pub.send_frame(_frame("p1", k))
        for _ in order:
            assert sub.recv(5.0) is not None
        s = sub.counters.streams["frame/p1"]
        assert s.received == len(order)
        assert s.late == len(swaps)
        assert s.lost == dropped
    finally:
        pub.close()
        sub.close()


def test_slow_subscriber_does_not_block_the_publisher_or_other_subscribers(tmp_path):
    pub = Publisher(ipc(tmp_path, "s"), bind=True, hwm=5000)
    fast = Subscriber(pub.endpoint, ("frame/",), hwm=100_000)
    slow = Subscriber(pub.endpoint, ("frame/",), hwm=10)  # never reads until the end
    try:
        join(pub, fast, "frame/")
        join(pub, slow, "frame/")
        n, got = 30_000, 0
        for k in range(n):  # every send returns: a PUB never waits for a slow peer
            pub.send_frame(_frame("p1", k))
            while fast.recv(0) is not None:
                got += 1
            if k % 1000 == 999:  # the fast reader kept within 1000 of the sender, far inside the
                # publisher's HWM of 5000 (on a loaded machine ZeroMQ's I/O threads may not have run)
                while got < k + 1 - 1000 and fast.recv(2.0) is not None:
                    got += 1
        while got < n and fast.recv(2.0) is not None:
            got += 1
        assert got == n and fast.counters.streams["frame/p1"].lost == 0
        slow_got = 0
        while slow.recv(0.2) is not None:
            slow_got += 1
        assert 0 < slow_got < n  # the slow one lost messages (the newest, at its HWM), nobody else did
        assert slow.counters.streams["frame/p1"].last < n - 1
    finally:
        for s in (pub, fast, slow):
            s.close()


def test_conflating_viewer_keeps_only_the_newest(tmp_path):
    """A conflating subscriber that reads after 200 frames were sent gets the newest, not the
    backlog.  A plain subscriber on the same publisher is the witness that all 200 have arrived."""
    pub = Publisher(ipc(tmp_path, "c"), bind=True)
    sub = Subscriber(pub.endpoint, ("frame/",), conflate=True)
    witness = Subscriber(pub.endpoint, ("frame/", "hello/witness"))
    try:
        join(pub, sub, "frame/")
        join(pub, witness, "hello/witness")  # its own topic: sent after its "frame/" subscription
        for k in range(200):
            pub.send_frame(_frame("p1", k))
        seen = []
        while not seen or seen[-1] != 199:
            m = witness.recv(5.0)
            assert m is not None, f"witness stopped after {seen[-1:]}"
            seen.append(m.seq)
        assert seen == list(range(200))
        got = [sub.recv(5.0)]
        got += list(iter(lambda: sub.recv(0.2), None))
        assert got[-1].seq == 199
        assert len(got) <= 2  # at most one message still in flight beside the newest, never the backlog
    finally:
        for s in (pub, sub, witness):
            s.close()


def test_a_restarted_driver_is_known_by_its_hello_session(tmp_path):
    sub = Subscriber(ipc(tmp_path, "s"), ("frame/", "hello/"), bind=True)
    try:
        sessions = []
        for _run in range(2):                    # a driver, then the same driver restarted
            pub = Publisher(sub.endpoint)
            join(pub, sub, "hello/")
            pub.send_hello("p1", JOINTS, extra={"rig": "A"})
            hello = sub.recv(5.0)
            assert hello.kind == "hello" and hello.body["rig"] == "A"
            sessions.append(hello.body["session"])
            for k in range(300):                 # numbering from 0 again, as a restarted driver does
                pub.send_frame(_frame("p1", k))
            assert all(sub.recv(5.0) is not None for _ in range(300))
            pub.close()
        assert sessions[0] != sessions[1] and all(len(s) == 16 for s in sessions)
        s = sub.counters.streams["frame/p1"]
        assert (s.received, s.late, s.jumps, s.lost) == (600, 0, 0, 0)
    finally:
        sub.close()
