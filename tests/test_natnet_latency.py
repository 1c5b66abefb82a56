"""The NatNet driver's hot path: the fast joint mapping, the clock window, one frame per wake-up.

These pin down the behaviour the latency work relies on (``benchmarks/natnet_bench.py`` has the
timings): the linear fast path gives what the marker set gives, the clock map's running minimum
is the window's minimum, ``poll`` hands back a frame before reading the datagrams queued behind
it, and ``defer_io_threads`` really puts the ZeroMQ I/O thread on ``SCHED_BATCH``.
"""

from __future__ import annotations

import os
import select
import socket
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import shared_file
from drivers.natnet import protocol as P
from drivers.natnet.client import NatNetClient
from drivers.clock import CLOCK_WINDOW, ClockMap
from drivers.natnet.driver import _Mapper
from simulators.natnet.recording import load_recording
from simulators.natnet.server import NatNetServer

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module", params=["optical/kineticstoolkit/racing_full.c3d",
                                        "optical/opencap-subject4/DJAsym1.trc"], ids=["ktk_racing", "opencap"])
def stream(request):
    """The simulator's MODELDEF and decoded 3.1 frames of the bundled wheelchair racing (46
    labelled markers of the ``ktk_racing`` set, real gaps) and of OpenCap DJAsym1 (51 markers,
    shared data only): sets whose joints are linear in the markers, so the fast path applies
    (``cmu41`` has non-linear virtual markers)."""
    rec = load_recording(shared_file(request.param))
    server = NatNetServer(rec, command_port=0, data_port=0)
    try:
        frames = [P.decode(P.encode_frame(server.frame(k, 0, time.monotonic_ns()), (3, 1)), (3, 1)).body
                  for k in range(0, len(rec.times), 5)]
        return server.modeldef, frames
    finally:
        server.close()


def _general(mapper: _Mapper, labeled: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pts, valid = mapper.table.points(labeled)
    return mapper.compiled.apply(pts, valid)


def test_linear_joints_equal_the_marker_set(stream):
    """Frames as decoded (read-only views), and with occluded, non-finite, reordered and
    missing markers: the same joints and validity."""
    model, frames = stream
    mapper = _Mapper(model, None, "markers")
    assert mapper.linear is not None and mapper.compiled is not None
    rng = np.random.default_rng(7)
    some_invalid = 0
    for k, f in enumerate(frames):
        assert not f.labeled.flags.writeable                   # as decoded: a view into the packet
        pos, valid = mapper.linear.apply(f.labeled)
        want_pos, want_valid = _general(mapper, f.labeled)
        np.testing.assert_array_equal(valid, want_valid)
        np.testing.assert_allclose(pos[valid], want_pos[valid], rtol=0, atol=1e-12)
        lab = f.labeled.copy()
        lab["params"][rng.random(len(lab)) < 0.1] |= P.MARKER_OCCLUDED
        lab["pos"][rng.random(len(lab)) < 0.05] = np.nan
        if k % 3 == 1:
            lab = lab[rng.permutation(len(lab))]               # another layout: compiled anew
        elif k % 3 == 2:
            lab = lab[np.sort(rng.choice(len(lab), 35, replace=False))]   # 11 markers not streamed
        pos, valid = mapper.linear.apply(lab)
        want_pos, want_valid = _general(mapper, lab)
        np.testing.assert_array_equal(valid, want_valid)
        np.testing.assert_array_equal(np.isnan(pos), np.isnan(want_pos))
        np.testing.assert_allclose(pos[valid], want_pos[valid], rtol=0, atol=1e-12)
        some_invalid += int((~valid).sum())
    assert some_invalid > 0                                    # the invalid cases were exercised


def test_a_label_streamed_twice_takes_the_general_path(stream):
    model, frames = stream
    mapper = _Mapper(model, None, "markers")
    lab = np.concatenate([frames[0].labeled, frames[0].labeled[:1]])
    lab["pos"][-1] += 1.0                                      # the later copy wins in MarkerTable
    assert mapper.linear.apply(lab) is None
    f = P.FrameOfData(frame_number=1, labeled=lab)
    pos, valid = mapper.apply(f)
    want_pos, want_valid = _general(mapper, lab)
    np.testing.assert_array_equal(valid, want_valid)
    np.testing.assert_array_equal(pos, want_pos)


def test_clock_map_minimum_is_the_window_minimum():
    cm = ClockMap(1_000_000_000)                               # 1 ns ticks: offset = recv - transmit
    rng = np.random.default_rng(3)
    offsets: list[int] = []
    for k in range(3 * CLOCK_WINDOW):
        off = 5 if k % CLOCK_WINDOW == 10 else int(rng.integers(100, 10_000))   # minima age out
        cm.update(1_000 + k, 1_000 + k + off)
        offsets.append(off)
        assert cm.offset_ns == min(offsets[-CLOCK_WINDOW:]), k


def test_poll_returns_a_frame_before_reading_those_queued_behind_it(stream):
    """Three datagrams arrive together: each poll hands back one, with its own receive time."""
    _, frames = stream
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    server.settimeout(5.0)
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    client = NatNetClient("127.0.0.1", command_port=server.getsockname()[1])
    try:
        client.poll(0)                                         # sends CONNECT
        _, addr = server.recvfrom(65535)
        server.sendto(P.encode_serverinfo(P.ServerInfo(natnet_version=(3, 1, 0, 0))), addr)
        for f in frames[:3]:
            server.sendto(P.encode_frame(f, (3, 1)), addr)
        # a fourth datagram from the same socket to another loopback socket: loopback delivers
        # one sender's datagrams in order, so once it has arrived all three are queued
        server.sendto(b"after", probe.getsockname())
        assert select.select([probe], [], [], 5.0)[0], "loopback delivered nothing within 5 s"
        got = []
        for _ in range(3):
            batch = client.poll(1.0)
            assert len(batch) == 1
            got += batch
        assert [rf.frame.frame_number for rf in got] == [f.frame_number for f in frames[:3]]
        assert got[0].recv_ns < got[1].recv_ns < got[2].recv_ns
        assert client.poll(0) == []
    finally:
        client.close()
        server.close()
        probe.close()


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="SCHED_BATCH is Linux-only")
def test_defer_io_threads_puts_the_zeromq_io_thread_on_sched_batch():
    code = """if True:
        import os, time
        from coach_live.runtime.bus import Publisher, defer_io_threads
        assert defer_io_threads()
        pub = Publisher("tcp://127.0.0.1:0", bind=True)
        found, deadline = [], time.monotonic() + 10
        while not found and time.monotonic() < deadline:   # the thread names itself once started
            for tid in os.listdir("/proc/self/task"):
                name = open(f"/proc/self/task/{tid}/comm").read().strip()
                if name.startswith("ZMQbg/IO"):
                    found.append(f"{name} {os.sched_getscheduler(int(tid))}")
            time.sleep(0.01)
        print("\\n".join(found))
        pub.close(0)
    """
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         timeout=30)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.split("\n")
    assert any(line.startswith("ZMQbg/IO") for line in lines)
    assert all(int(line.split()[-1]) == os.SCHED_BATCH for line in lines if line)


def test_a_signalling_nan_is_an_invalid_marker_without_a_warning(stream):
    """A labelled marker whose x is a signalling NaN (only garbage on the wire holds one) is
    invalid on both paths, and neither the fast path nor the marker table lets numpy warn about
    the cast (a long-running driver's stderr is not a warning log)."""

    model, frames = stream
    mapper = _Mapper(model, None, "markers")
    clean = frames[0].labeled
    clean_pts, clean_valid = mapper.table.points(clean)
    _, cols = mapper.table.columns(clean["id"].astype(np.int64))
    used = mapper.linear.weights.any(axis=0)                   # markers some joint is made of
    r = next(r for r, c in enumerate(cols) if used[c] and clean_valid[c])
    lab = clean.copy()
    lab["pos"][r, 0] = np.array([0x7F800001], dtype=np.uint32).view(np.float32)[0]
    assert lab["pos"].dtype == np.float32 and np.isnan(lab["pos"][r, 0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pts, marker_valid = mapper.table.points(lab)
        pos, valid = mapper.linear.apply(lab)
        want_pos, want_valid = _general(mapper, lab)
    clean_valid[cols[r]] = False                               # that marker alone is lost
    np.testing.assert_array_equal(marker_valid, clean_valid)
    assert np.isnan(pts[cols[r]]).all()
    np.testing.assert_array_equal(pts[clean_valid], clean_pts[clean_valid])
    np.testing.assert_array_equal(valid, want_valid)
    assert not valid.all()                                     # a joint made of it is lost too
    np.testing.assert_allclose(pos[valid], want_pos[valid], rtol=0, atol=1e-12)


def test_only_a_driver_that_may_map_markers_loads_numba_and_it_does_so_when_created():
    """The compiled joint mapping is loaded when the driver is created (not when MODELDEF
    arrives with frames queued behind it); a skeleton-only driver never loads numba."""
    code = """if True:
        import sys
        from drivers.natnet.driver import NatNetDriver
        before = any(m.startswith("numba") for m in sys.modules)
        d = NatNetDriver("127.0.0.1", command_port=9, source=sys.argv[1])
        print(before, any(m.startswith("numba") for m in sys.modules))
        d.close()
    """
    got = {}
    for source in ("skeleton", "markers"):
        out = subprocess.run([sys.executable, "-c", code, source], cwd=REPO, capture_output=True, text=True,
                             timeout=120)
        assert out.returncode == 0, out.stderr
        got[source] = out.stdout.split()
    assert got == {"skeleton": ["False", "False"], "markers": ["False", "True"]}
