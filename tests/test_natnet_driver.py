"""NatNet driver ↔ simulator on real UDP sockets (127.0.0.1, free ports, unicast only).

The simulator streams the bundled CMU dribble-and-shoot recording (41 labelled markers of the
CMU set ``cmu41``, 120 Hz, 494 frames, its times starting at 1.55 s), and for the marker-set
round trip also the bundled wheelchair racing (``ktk_racing``, with real missing markers); the
joint centres the driver computes are checked against ``load_motion`` of the same file."""

from __future__ import annotations

import select
import socket
import time

import numpy as np
import pytest

from _natnet_util import V3
from _runtime_util import wait_for
from coach_live.io import load_motion
from _bundled import dribble_shoot_path
from conftest import shared_file
from drivers.natnet import protocol as P
from drivers.clock import ClockMap
from drivers.natnet.driver import NatNetDriver
from simulators.natnet.recording import Recording, load_recording
from simulators.natnet.server import Faults, NatNetServer

RACING = "optical/kineticstoolkit/racing_full.c3d"


@pytest.fixture(scope="module")
def recording():
    path = dribble_shoot_path()
    return load_recording(path), load_motion(path)


def _collect(driver: NatNetDriver, n: int, timeout_s: float = 20.0, until=None) -> list:
    frames: list = []
    deadline = time.monotonic() + timeout_s
    while len(frames) < n and time.monotonic() < deadline:
        frames += driver.read(0.05)
        if until is not None and until():
            break
    return frames


def _drain(driver: NatNetDriver, timeout_s: float = 120.0) -> list:
    """Read what the driver's socket still holds once the simulator has finished: until a read
    brings nothing and nothing is waiting.  (A fixed 0.3 s was too short on a loaded machine,
    where the backlog behind a 4x stream took seconds to decode; ``timeout_s`` is a hang guard.)"""
    frames: list = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = driver.read(0.05)
        frames += got
        if not got and not select.select([driver.client._sock], [], [], 0)[0]:
            break
    return frames


def _driver(**kw) -> NatNetDriver:
    """A driver on 127.0.0.1 (its socket asks for a 4 MiB receive buffer, so a stall of this test
    process loses nothing in the kernel that these tests would count as the simulator's faults)."""
    return NatNetDriver("127.0.0.1", **kw)


def test_the_driver_socket_buffers_seconds_of_a_stream():
    """The kernel's default receive buffer (about 200 KiB) is 0.2 s of a 4x stream; the client asks
    for RECEIVE_BUFFER (Linux reports twice what was granted, capped by net.core.rmem_max)."""
    from drivers.natnet.client import RECEIVE_BUFFER

    try:
        cap = int(open("/proc/sys/net/core/rmem_max").read())
        default = int(open("/proc/sys/net/core/rmem_default").read())
    except OSError:
        pytest.skip("needs Linux's /proc/sys/net/core to know what the kernel grants")
    if cap <= default:
        pytest.skip(f"net.core.rmem_max ({cap}) is not above the default ({default}): no larger buffer to grant")
    driver = _driver()
    try:
        granted = driver.client._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        assert granted >= 2 * min(RECEIVE_BUFFER, cap) > 2 * default and RECEIVE_BUFFER >= 4 << 20
    finally:
        driver.close()


def _server(rec: Recording, **kw) -> NatNetServer:
    kw.setdefault("speed", 4.0)
    return NatNetServer(rec, command_port=0, data_port=0, wait_for_client=True, **kw).start()


@pytest.fixture(scope="module")
def racing():
    """Wheelchair racing (marker set ``ktk_racing``, about 70 Hz, 700 frames): 20 % of its marker
    samples are missing (NaN), so some joint centres are too."""
    path = shared_file(RACING)
    return load_recording(path), load_motion(path)


@pytest.mark.parametrize("which,bitstream", [("recording", (3, 1)), ("recording", (4, 1)), ("racing", (4, 1))],
                         ids=["cmu41-3.1", "cmu41-4.1", "ktk_racing-4.1"])
def test_round_trip_markers_to_joint_centres(request, which, bitstream):
    """Simulated labelled markers → marker set → joint centres equal load_motion's to float32 precision."""
    rec, motion = request.getfixturevalue(which)
    # 700 racing frames at 8x: 560 datagrams a second, as many as the CMU file's 120 Hz at 4x
    with _server(rec, bitstream=bitstream, speed=8.0 if which == "racing" else 4.0) as server, \
            _driver(command_port=server.command_port) as driver:
        frames = _collect(driver, len(motion.times))
        assert driver.client.version == bitstream
        assert driver.stats.lost == driver.stats.late == driver.stats.malformed == 0
    assert len(frames) == len(motion.times)
    assert frames[0].joints == motion.joints
    pos = np.array([f.positions for f in frames])
    ok = np.array([f.valid for f in frames])
    np.testing.assert_array_equal(ok, motion.valid)
    # markers travel as float32: the joint centres agree to float32 rounding of metre-sized values
    np.testing.assert_allclose(pos[ok], motion.positions[ok], rtol=0, atol=4e-7)
    assert np.abs(pos[ok] - motion.positions[ok]).max() > 0                  # it really went through float32
    np.testing.assert_allclose([f.time_s for f in frames], motion.times, atol=1e-12)
    assert [f.seq for f in frames] == list(range(len(frames)))
    assert all(0 < f.capture_ns <= time.monotonic_ns() for f in frames)
    assert all(f.source == "optical" and f.performer_id == "p1" for f in frames)


def test_joint_centres_round_trip_exactly_in_float32(recording):
    """A load_motion recording streams as the 'coach_live' marker set and comes back unchanged."""
    _, motion = recording
    rec = Recording.from_motion(motion)
    with _server(rec) as server, _driver(command_port=server.command_port) as driver:
        frames = _collect(driver, len(motion.times))
    assert len(frames) == len(motion.times) and frames[0].joints == motion.joints
    pos = np.array([f.positions for f in frames])
    np.testing.assert_array_equal(pos, motion.positions.astype(np.float32).astype(np.float64))


def test_skeleton_source_round_trip(recording):
    rec, motion = recording
    with _server(rec, skeleton=True) as server, \
            _driver(command_port=server.command_port, source="skeleton") as driver:
        frames = _collect(driver, len(motion.times))
    assert len(frames) == len(motion.times)
    assert frames[0].joints == motion.joints
    pos = np.array([f.positions for f in frames])
    np.testing.assert_array_equal(pos, motion.positions.astype(np.float32).astype(np.float64))


def test_occluded_markers_are_invalid(recording):
    """Samples missing in the recording go out flagged occluded and come back invalid (NaN)."""
    _, motion = recording
    rec = Recording.from_motion(motion)
    rec.valid = rec.valid.copy()
    rec.valid[5, :3] = False
    rec.valid[7, -1] = False
    with _server(rec) as server, _driver(command_port=server.command_port) as driver:
        frames = _collect(driver, 10)
    ok = np.array([f.valid for f in frames])
    np.testing.assert_array_equal(ok, rec.valid[:10])
    assert np.isnan(frames[5].positions[:3]).all() and np.isnan(frames[7].positions[-1]).all()
    assert np.isfinite(frames[5].positions[3:]).all()


def test_garbage_and_truncated_packets_are_counted(recording):
    rec, motion = recording
    good = (V3 / "mocapframe_packet_v3.bin").read_bytes()
    garbage = [b"", b"\x07", b"\x07\x00\xff\xff", good[:100], good[:4] + b"\xff" * 50,
               b"\xc8\x00\x00\x00", b"\x07\x00\x08\x00" + b"\xff" * 8]
    with _server(rec, speed=1.0) as server, \
            _driver(command_port=server.command_port) as driver:
        frames = _collect(driver, 10)
        me = driver.client._sock.getsockname()
        evil = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        evil.bind(("127.0.0.1", 0))
        for g in garbage:
            evil.sendto(g, me)
        evil.close()
        frames += _collect(driver, 80)
    assert driver.stats.malformed == len(garbage)
    assert len(frames) >= 90 and driver.stats.lost == 0
    numbers = [f.seq for f in frames]
    assert numbers == sorted(numbers)


def test_corrupted_stream_keeps_flowing(recording):
    rec, _ = recording
    with _server(rec, faults=Faults(corrupt=0.2, seed=3)) as server, \
            _driver(command_port=server.command_port) as driver:
        frames = _collect(driver, len(rec.times), until=lambda: server.finished.is_set())
        frames += _drain(driver)
        corrupted = server.stats.corrupted
    assert corrupted > 20
    assert 0 < driver.stats.malformed <= corrupted
    assert len(frames) >= len(rec.times) - corrupted
    assert all(np.isfinite(f.positions[f.valid]).all() for f in frames)


@pytest.mark.parametrize("fault", ["drop", "duplicate", "reorder"])
def test_loss_and_late_counting(recording, fault):
    rec, _ = recording
    with _server(rec, faults=Faults(**{fault: 0.1}, seed=11)) as server, \
            _driver(command_port=server.command_port) as driver:
        frames = _collect(driver, 10 * len(rec.times), until=lambda: server.finished.is_set())
        frames += _drain(driver)
        st = server.stats
    times = [f.time_s for f in frames]
    assert times == sorted(times) and len(set(times)) == len(times)      # only in-order, unique frames
    if fault == "drop":
        assert st.dropped > 5
        assert st.dropped - 3 <= driver.stats.lost <= st.dropped and driver.stats.late == 0
        assert len(frames) == len(rec.times) - st.dropped
    if fault == "duplicate":
        assert st.duplicated > 5 and driver.stats.late == st.duplicated and driver.stats.lost == 0
        assert len(frames) == len(rec.times)
    if fault == "reorder":
        assert st.reordered > 5 and driver.stats.late == st.reordered == driver.stats.lost
        assert len(frames) == len(rec.times) - st.reordered


def test_server_restart_reconnects(recording):
    rec, _ = recording
    server = NatNetServer(rec, command_port=0, data_port=0, speed=1.0, loop=True).start()
    port, dport = server.command_port, server.data_port
    driver = _driver(command_port=port)
    try:
        before = _collect(driver, 20)
        server.close()                                     # Motive goes away ...
        gone = _collect(driver, 1000, timeout_s=1.5)
        assert not driver.client.connected
        server = NatNetServer(rec, command_port=port, data_port=dport, speed=1.0, loop=True).start()
        after = _collect(driver, 20)                       # ... and comes back, counting from 1 again
        assert len(after) == 20 and driver.stats.reconnects == 1
        assert after[0].time_s > before[-1].time_s          # time stays monotonic across the restart
        assert [f.seq for f in before + gone + after] == list(range(len(before + gone + after)))
    finally:
        driver.close()
        server.close()


def test_network_pause_resumes_and_counts_loss(recording):
    rec, _ = recording
    with NatNetServer(rec, command_port=0, data_port=0, speed=1.0, loop=True).start() as server, \
            _driver(command_port=server.command_port) as driver:
        before = _collect(driver, 20)
        collected = time.monotonic()
        server.faults.drop = 1.0                           # the network drops every frame ...
        wait_for(lambda: server.stats.dropped > 0, timeout_s=10.0, every_s=0.001)  # from then on, all are
        dropping = time.monotonic()
        # frames sent before that were on their way: a busy machine may hand some over now, in
        # order, no more than the simulator streamed meanwhile; nothing follows them
        in_flight = _collect(driver, 1000, timeout_s=1.5)
        assert len(in_flight) <= (dropping - collected) * rec.rate_hz + 5
        assert [f.seq for f in in_flight] == list(range(before[-1].seq + 1, before[-1].seq + 1 + len(in_flight)))
        assert driver.stats.lost == 0
        server.faults.drop = 0.0                           # ... and recovers
        after = _collect(driver, 20)
        dropped = server.stats.dropped
    assert len(after) == 20 and driver.stats.late == 0
    assert driver.stats.lost == dropped > 100
    assert after[0].time_s > before[-1].time_s


def test_models_changed_triggers_new_modeldef(recording):
    """Frames flagged "models changed" make the driver fetch MODELDEF again and relabel."""
    _, motion = recording
    rec = Recording.from_motion(motion)
    with _server(rec, speed=1.0) as server, _driver(command_port=server.command_port) as driver:
        first = _collect(driver, 10)
        swapped = [P.MarkerSetDescription("coach_live", [lab.replace("r_", "x_").replace("l_", "r_")
                                                         .replace("x_", "l_") for lab in rec.labels])]
        server.set_modeldef(P.ModelDef(swapped))
        frames = _collect(driver, 200, until=lambda: driver._model is not None
                          and driver._model.descriptions[0].markers == swapped[0].markers)
        later = _collect(driver, 5)
    assert driver.client.modeldef.descriptions[0].markers == swapped[0].markers
    j = motion.joints
    f = later[-1]
    k = int(round((f.time_s - motion.times[0]) * motion.rate_hz))      # times start at 1.55 s
    # the marker streamed as r_knee is now called l_knee
    np.testing.assert_array_equal(f.positions[j.index("l_knee")],
                                  motion.positions[k, j.index("r_knee")].astype(np.float32))
    assert first[0].joints == f.joints


def test_clock_map_uses_the_least_delayed_packet():
    hz = 1_000_000                                          # 1 µs ticks
    cm = ClockMap(hz)
    base = 5_000_000_000                                    # our clock = server clock + 5 s
    delays = [300_000, 120_000, 900_000, 150_000]           # ns of network delay per packet
    for k, d in enumerate(delays):
        transmit_ticks = 1000 + k * 10_000
        cm.update(transmit_ticks, transmit_ticks * 1000 + base + d)
    assert cm.offset_ns == base + 120_000
    assert cm.local(2000) == 2_000_000 + base + 120_000


def test_capture_time_is_mid_exposure_on_our_clock(recording):
    rec, _ = recording
    with _server(rec, speed=1.0, pipeline_latency_s=0.050) as server, \
            _driver(command_port=server.command_port) as driver:
        received = []
        orig = driver.client.poll

        def spy(timeout_s):
            out = orig(timeout_s)
            received.extend(out)
            return out

        driver.client.poll = spy
        frames = _collect(driver, 30)
    recv = {rf.frame.frame_number: rf.recv_ns for rf in received}
    for f, rf in zip(frames, received):
        # the server stamped mid-exposure 50 ms before the frame was due: we see it ≥ 50 ms earlier
        assert f.capture_ns <= rf.recv_ns - 50_000_000
    assert len(recv) == len(frames)


def test_bitstream_command_switches_the_stream(recording):
    """Against a NatNet 4.1 server the driver can ask for 3.1 (``Bitstream,3.1``) and decode it."""
    rec, motion = recording
    with _server(rec, bitstream=(4, 1), speed=1.0) as server, \
            _driver(command_port=server.command_port, bitstream=(3, 1)) as driver:
        frames = _collect(driver, 60)
        assert server.version == (3, 1) and driver.client.version == (3, 1)
        assert "Bitstream,3.1" in server.stats.commands
    assert len(frames) == 60
    k = int(round((frames[-1].time_s - motion.times[0]) * motion.rate_hz))
    np.testing.assert_allclose(frames[-1].positions, motion.positions[k], atol=4e-7)
