"""QTM driver ↔ QTM simulator over real TCP sockets on 127.0.0.1 (free ports).

The joint centres the driver computes from the stream are checked against ``load_motion`` of
the same file — the offline importer, which reads the C3D in its own axes and millimetres — so
the driver's millimetre scaling, its rotation from QTM's Z up and its marker-set mapping must all
agree with the file path.  Recordings: the bundled CMU dribble-and-shoot (``cmu41``, runs on a
fresh clone) and QTM's own gait sample ``formats/Qualisys.c3d`` (``qualisys_cast``, shared corpus).
"""

from __future__ import annotations

import select
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from _bundled import DRIBBLE_SHOOT
from coach_live.errors import CoachLiveError
from coach_live.io import load_motion
from conftest import shared_file
from drivers.qtm import protocol as P
from drivers.qtm.driver import QtmDriver
from simulators.natnet.recording import load_recording
from simulators.qtm.server import QtmServer

QUALISYS = "optical/formats/Qualisys.c3d"
DEADLINE_S = 20.0


def _collect(driver: QtmDriver, n: int, until=None) -> list:
    frames: list = []
    deadline = time.monotonic() + DEADLINE_S
    while len(frames) < n:
        assert time.monotonic() < deadline, f"only {len(frames)} of {n} frames within {DEADLINE_S} s"
        frames += driver.read(0.05)
        if until is not None and until():
            break
    return frames


def _wait(pred, what: str) -> None:
    deadline = time.monotonic() + DEADLINE_S
    while not pred():
        assert time.monotonic() < deadline, f"{what} within {DEADLINE_S} s"


def _check_against_offline(frames: list, motion, t_offset: float = 0.0) -> None:
    """Each frame equals the offline joint centres of the recording frame at its time."""
    times = np.asarray(motion.times)
    n = len(times)
    for f in frames:
        assert f.joints == tuple(motion.joints)
        k = int(round((f.time_s - t_offset - times[0]) * motion.rate_hz)) % n
        np.testing.assert_array_equal(f.valid, motion.valid[k])
        np.testing.assert_allclose(f.positions[f.valid], motion.positions[k][motion.valid[k]], rtol=0, atol=1e-6)


@pytest.fixture(scope="module")
def dribble():
    path = shared_file(DRIBBLE_SHOOT)
    return load_recording(path), load_motion(path)


@pytest.mark.parametrize("relative", [DRIBBLE_SHOOT, QUALISYS], ids=["cmu-dribble", "qualisys-gait"])
def test_joint_centres_equal_the_offline_ones_from_the_same_file(relative):
    path = shared_file(relative)
    motion = load_motion(path)
    with QtmServer(load_recording(path), port=0, loop=True) as server:
        driver = QtmDriver("127.0.0.1", server.port, performer_id="p7")
        try:
            frames = _collect(driver, 60)
            status = driver.status()
        finally:
            driver.close()
    assert motion.meta["markerset"] == ("qualisys_cast" if relative == QUALISYS else "cmu41")
    _check_against_offline(frames, motion)
    times = np.array([f.time_s for f in frames])
    assert np.all(np.diff(times) > 0) and all(f.performer_id == "p7" for f in frames)
    # time_s is QTM's timestamp: the recording's own frame times, to the microsecond
    steps = (times - motion.times[0]) * motion.rate_hz
    assert np.abs(steps - np.round(steps)).max() < 1e-6 * motion.rate_hz
    assert status["protocol"] == "1.28" and status["lost"] == 0 and status["malformed"] == 0
    capture = np.array([f.capture_ns for f in frames])
    assert np.all(np.diff(capture) >= 0) and capture[-1] <= time.monotonic_ns()


def test_joint_centres_streamed_as_markers_named_after_the_joints_map_straight_back():
    path = shared_file(DRIBBLE_SHOOT)
    motion = load_motion(path)
    with QtmServer(load_recording(path, joints=True), port=0, loop=True) as server:
        driver = QtmDriver("127.0.0.1", server.port)
        try:
            frames = _collect(driver, 30)
        finally:
            driver.close()
    assert driver.client.params.labels == tuple(motion.joints)
    _check_against_offline(frames, motion)          # float32 millimetres hold these to 1e-6 m


def test_missing_markers_stream_as_nan_and_invalidate_their_joints(dribble):
    rec, motion = dribble
    gone = rec.labels.index("Subj_B:RKNE")                 # the lateral right knee marker
    valid = rec.valid.copy()
    valid[::2, gone] = False                               # every other frame
    rec = replace(rec, valid=valid)
    with QtmServer(rec, port=0, loop=True) as server:
        driver = QtmDriver("127.0.0.1", server.port)
        try:
            frames = _collect(driver, 40)
        finally:
            driver.close()
    from coach_live.markersets import load_markerset
    compiled = load_markerset("cmu41").compile(list(rec.labels))
    knee = compiled.joints.index("r_knee")
    lost_some = False
    for f in frames:
        k = int(round((f.time_s - rec.times[0]) * rec.rate_hz)) % len(rec.times)
        pts = np.where(valid[k][:, None], rec.points[k], np.nan)
        pos, ok = compiled.apply(pts, valid[k])
        np.testing.assert_array_equal(f.valid, ok)
        np.testing.assert_allclose(f.positions[ok], pos[ok], rtol=0, atol=1e-6)
        assert f.valid[knee] == bool(valid[k, gone])
        lost_some |= not f.valid[knee]
    assert lost_some


def test_malformed_data_is_counted_and_a_broken_framing_reconnects(dribble):
    rec, motion = dribble
    with QtmServer(rec, port=0, loop=True) as server:
        driver = QtmDriver("127.0.0.1", server.port)
        try:
            _collect(driver, 5)
            server.inject_malformed(2)                      # well framed, undecodable: dropped
            _collect(driver, 1000, until=lambda: driver.stats.malformed >= 2)
            assert driver.stats.malformed == 2 and driver.stats.reconnects == 0
            server.inject_raw(bytes.fromhex("03000000 03000000"))   # size 3 < header: framing lost
            _collect(driver, 1000, until=lambda: driver.stats.reconnects >= 1)
            after = _collect(driver, 10)
            assert driver.stats.malformed == 3 and driver.stats.reconnects == 1
            assert server.stats.connects == 2
        finally:
            driver.close()
    _check_against_offline(after, motion)


def test_a_restarted_simulator_is_reconnected_and_time_goes_on(dribble):
    rec, motion = dribble
    server = QtmServer(rec, port=0, loop=True).start()
    port = server.port
    driver = QtmDriver("127.0.0.1", port)
    try:
        before = _collect(driver, 10)
        server.close()

        def closed() -> bool:  # frames still buffered when the server went are the run's too
            got = driver.read(0.05)
            before.extend(got)
            return not got and not driver.client.connected

        _wait(closed, "the driver notices the closed server")
        server = QtmServer(rec, port=port, loop=True).start()
        after = _collect(driver, 10)
        assert driver.stats.reconnects == 1
    finally:
        driver.close()
        server.close()
    assert after[0].time_s > before[-1].time_s
    assert [f.seq for f in before + after] == list(range(len(before) + len(after)))
    np.testing.assert_allclose(np.diff([f.time_s for f in after]), 1 / rec.rate_hz, atol=1e-6)


def test_qtm_closing_the_connection_is_reconnected_and_the_stream_goes_on_unchanged(dribble):
    rec, motion = dribble
    with QtmServer(rec, port=0, loop=True) as server:
        driver = QtmDriver("127.0.0.1", server.port)
        try:
            before = _collect(driver, 5)
            server.drop_clients()                 # as QTM does when it closes the measurement
            _collect(driver, 1000, until=lambda: driver.stats.reconnects >= 1)
            after = _collect(driver, 10)
        finally:
            driver.close()
    assert driver.stats.reconnects == 1 and server.stats.connects == 2
    assert after[0].time_s > before[-1].time_s
    _check_against_offline(after, motion)         # QTM's clock went on: no time shift


def test_parameters_changed_mid_stream_are_read_again(dribble):
    rec, motion = dribble
    order = np.arange(len(rec.labels))[::-1]                  # the same labels, streamed reversed
    reversed_rec = replace(rec, labels=tuple(np.array(rec.labels)[order]), points=rec.points[:, order],
                           valid=rec.valid[:, order])
    with QtmServer(rec, port=0, loop=True) as server:
        driver = QtmDriver("127.0.0.1", server.port)
        try:
            _collect(driver, 5)
            first_params = driver.client.params_id
            server.set_recording(reversed_rec)               # QTM's events announce it
            _collect(driver, 1000, until=lambda: driver.client.params_id > first_params)
            frames = _collect(driver, 20)
            # the new file's frame numbers start again, and time_s goes on: offset by the time base
            _check_against_offline(frames, motion, driver._time_base)   # mapped through the new label order
            # a change nobody announced is found by the marker count
            server.set_recording(replace(rec, labels=rec.labels + ("EXTRA",),
                                         points=np.concatenate([rec.points, rec.points[:, :1]], axis=1),
                                         valid=np.concatenate([rec.valid, rec.valid[:, :1]], axis=1)),
                                 announce=False)
            second = driver.client.params_id
            _collect(driver, 1000, until=lambda: driver.client.params_id > second)
            frames = _collect(driver, 20)
            _check_against_offline(frames, motion, driver._time_base)
            assert driver.client.params.labels[-1] == "EXTRA" and driver.status()["dropped_for_parameters"] > 0
        finally:
            driver.close()


def test_the_newest_version_the_server_accepts_is_negotiated(dribble):
    rec, _ = dribble
    with QtmServer(rec, port=0, loop=True, max_version=(1, 25)) as server:
        driver = QtmDriver("127.0.0.1", server.port)
        try:
            _collect(driver, 3)
            assert driver.status()["protocol"] == "1.25"
            assert [c for c in server.stats.commands if c.startswith("Version")] == [
                "Version 1.28", "Version 1.27", "Version 1.26", "Version 1.25"]
            assert "StreamFrames AllFrames 3D" in server.stats.commands
        finally:
            driver.close()


def test_a_server_accepting_no_version_gives_an_error_not_a_crash(dribble):
    rec, _ = dribble
    with QtmServer(rec, port=0, loop=True, max_version=(1, 22)) as server:
        driver = QtmDriver("127.0.0.1", server.port)
        try:
            deadline = time.monotonic() + DEADLINE_S
            while "none of the RT protocol versions" not in driver.client.stats.last_error:
                assert time.monotonic() < deadline
                assert driver.read(0.05) == []
        finally:
            driver.close()


def test_big_endian_stream(dribble):
    rec, motion = dribble
    with QtmServer(rec, port=0, loop=True, big_endian=True) as server:
        driver = QtmDriver("127.0.0.1", server.port, big_endian=True)
        try:
            frames = _collect(driver, 10)
        finally:
            driver.close()
    _check_against_offline(frames, motion)


def test_a_reduced_rate_does_not_count_skipped_frames_as_lost(dribble):
    rec, motion = dribble
    with QtmServer(rec, port=0, loop=True) as server:
        driver = QtmDriver("127.0.0.1", server.port, rate="Frequency:40")
        try:
            frames = _collect(driver, 8)
        finally:
            driver.close()
    np.testing.assert_allclose(np.diff([f.time_s for f in frames]), 3 / rec.rate_hz, atol=1e-6)
    assert driver.stats.lost == 0
    _check_against_offline(frames, motion)


@pytest.mark.parametrize("host", ["0.0.0.0", "", "192.0.2.7"])
def test_the_simulator_refuses_a_bind_beyond_loopback(dribble, host):
    with pytest.raises(ValueError, match="not a loopback address.*--allow-remote"):
        QtmServer(dribble[0], host=host, port=0)


def test_bad_driver_options_are_one_line_errors():
    with pytest.raises(CoachLiveError, match="--rate"):
        QtmDriver("127.0.0.1", 22223, rate="sometimes")
    with pytest.raises(CoachLiveError, match="not a TCP port"):
        QtmDriver("127.0.0.1", 70000)


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "coach_live", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("args, needle", [
    (("simulate", "qtm", "RECORDING", "--host", "0.0.0.0"), "--allow-remote"),
    (("simulate", "qtm", "RECORDING", "--max-version", "2.0"), "--max-version"),
    (("drive", "qtm", "--server", "127.0.0.1", "--rate", "often", "--no-commands"), "--rate"),
    (("drive", "qtm", "--server", "127.0.0.1", "--markerset", "cmu4l", "--no-commands"), "unknown marker set"),
    (("simulate", "qtm", "RECORDING", "--speed", "nan"), "--speed"),
], ids=["simulate-remote-host", "simulate-version", "drive-rate", "drive-markerset", "simulate-speed"])
def test_cli_mistakes_are_one_line_errors(args, needle):
    path = str(shared_file(DRIBBLE_SHOOT))
    out = _cli(*(path if a == "RECORDING" else a for a in args))
    lines = out.stderr.strip().splitlines()
    assert out.returncode != 0 and out.stdout == "" and len(lines) == 1 and needle in lines[0], out.stderr


def test_the_simulator_refuses_a_taken_port(dribble):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        with pytest.raises(OSError, match="--port"):
            QtmServer(dribble[0], port=busy.getsockname()[1])


def test_a_closed_driver_says_so():
    driver = QtmDriver("127.0.0.1", P.DEFAULT_PORT)
    driver.close()
    driver.close()
    with pytest.raises(CoachLiveError, match="closed"):
        driver.read(0.0)


# ---------------------------------------------------------------------------------- review fixes

def test_capture_time_starts_afresh_when_qtm_restarts_its_stream(dribble):
    """A new file or measurement restarts QTM's timestamps on the same connection: the old
    ``receive - timestamp`` offsets must not survive it (they would date the new frames by the
    length of the old stream too early)."""
    rec, _ = dribble
    with QtmServer(rec, port=0, loop=True) as server:
        driver = QtmDriver("127.0.0.1", server.port)
        try:
            _collect(driver, 60)                             # half a second of the first stream
            first = driver.client.params_id
            t = time.monotonic_ns()
            server.set_recording(rec)                        # timestamps start again at the first frame's
            _collect(driver, 1000, until=lambda: driver.client.params_id > first)
            frames = _collect(driver, 20)
        finally:
            driver.close()
    assert all(f.capture_ns >= t for f in frames), min(f.capture_ns - t for f in frames)


def test_frames_dropped_while_the_labels_are_read_again_are_not_counted_as_lost(dribble):
    rec, motion = dribble
    with QtmServer(rec, port=0, loop=True) as server:
        driver = QtmDriver("127.0.0.1", server.port)
        try:
            _collect(driver, 5)
            first = driver.client.params_id
            sent = server.stats.frames
            server.inject_raw(P.encode_event(P.EVENT_CAMERA_SETTINGS_CHANGED))
            # frames queue behind the event unread: all of them arrive before the labels are
            # read again, and are dropped
            _wait(lambda: server.stats.frames >= sent + 10, "ten more frames sent")
            _collect(driver, 1000, until=lambda: driver.client.params_id > first)
            frames = _collect(driver, 10)
        finally:
            driver.close()
    assert driver.dropped_for_parameters > 0 and driver.stats.lost == 0
    _check_against_offline(frames, motion)


def test_a_timestamp_that_does_not_advance_still_gives_increasing_times(dribble):
    """Frames 5 and 6 of the stream with one timestamp (their frame numbers increasing; found by
    the ``qtm`` fuzz target): ``time_s`` still increases from frame to frame, as everything
    downstream expects of a stream, and nothing is counted lost."""
    rec, _ = dribble
    times = rec.times.copy()
    times[5] = times[4]
    with QtmServer(replace(rec, times=times), port=0) as server:
        driver = QtmDriver("127.0.0.1", server.port)
        try:
            frames = _collect(driver, 12)
        finally:
            driver.close()
    assert (np.diff([f.time_s for f in frames]) > 0).all() and driver.stats.lost == 0


def test_non_finite_marker_values_are_invalid_without_a_numpy_warning():
    """A signalling NaN (7F800001: what a corrupted stream may carry; QTM's own missing marker is
    the quiet FFFFFFFF) and an infinity make their markers invalid, with no RuntimeWarning on
    stderr (made an error here; found by the ``qtm`` fuzz target)."""
    import warnings

    from drivers.qtm.driver import LabelMapper
    from drivers.qtm.params import parse_parameters

    labels = ("pelvis", "r_knee", "head")
    params = parse_parameters("<QTM_Parameters_Ver_1.28><The_3D>" + "".join(
        f"<Label><Name>{n}</Name></Label>" for n in labels) + "</The_3D></QTM_Parameters_Ver_1.28>")
    pos = np.array([[1000.0, 2000.0, 3000.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], "<f4")
    pos.view("<u4")[1, 0] = 0x7F800001
    pos[2, 1] = np.inf
    mapper = LabelMapper(params, None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        joints, valid = mapper.apply(pos)
    got = dict(zip(mapper.joints, zip(joints.tolist(), valid.tolist())))
    assert got["pelvis"] == ([2.0, 3.0, 1.0], True)                  # Z up mm → Y up m
    assert not got["r_knee"][1] and not got["head"][1] and np.isnan(joints[~valid]).all()


def test_a_non_ascii_label_reaches_the_client_and_the_simulator_keeps_serving(dribble):
    """QTM labels may hold any character; the XML goes out as ASCII with character references."""
    from drivers.qtm.client import QtmClient

    rec, _ = dribble
    rec = replace(rec, labels=("Höft",) + tuple(rec.labels[1:]))
    with QtmServer(rec, port=0, loop=True) as server:
        client = QtmClient("127.0.0.1", server.port)
        try:
            received: list = []
            _wait(lambda: received.extend(client.poll(0.05)) or len(received) >= 3, "three frames")
            assert client.params.labels == rec.labels and client.stats.malformed == 0
        finally:
            client.close()


class _FakeQtm:
    """A minimal RT server answering Version and GetParameters with the XML bytes given (as
    another QTM build might send them); it sends no frames.  ``connects`` counts connections."""

    def __init__(self, xml: bytes) -> None:
        import threading

        self.xml, self.connects = xml, 0
        self._listen = socket.socket()
        self._listen.bind(("127.0.0.1", 0))
        self._listen.listen(4)
        self.port = self._listen.getsockname()[1]
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self._listen.accept()
            except OSError:
                return
            self.connects += 1
            with conn:
                conn.sendall(P.encode_text(P.COMMAND, "QTM RT Interface connected"))
                buf = b""
                while True:
                    try:
                        chunk = conn.recv(4096)
                    except OSError:
                        break
                    if not chunk:
                        break
                    buf += chunk
                    while len(buf) >= P.HEADER_SIZE and len(buf) >= P.header(buf)[0]:
                        size = P.header(buf)[0]
                        cmd, buf = P.decode_text(buf[P.HEADER_SIZE:size]), buf[size:]
                        if cmd.startswith("Version "):
                            conn.sendall(P.encode_text(P.COMMAND, "Version set to " + cmd.split()[1]))
                        elif cmd.startswith("GetParameters"):
                            conn.sendall(P.encode_packet(P.XML, self.xml + b"\0"))

    def close(self) -> None:
        self._listen.close()


def test_utf8_parameter_xml_is_read():
    from drivers.qtm.client import QtmClient

    fake = _FakeQtm("<QTM_Parameters_Ver_1.28><The_3D><Label><Name>Höger</Name></Label></The_3D>"
                    "</QTM_Parameters_Ver_1.28>".encode("utf-8"))
    client = QtmClient("127.0.0.1", fake.port)
    try:
        _wait(lambda: client.poll(0.05) == [] and client.connected, "streaming after the parameters")
        assert client.params.labels == ("Höger",) and client.stats.malformed == 0
    finally:
        client.close()
        fake.close()


def test_unreadable_parameter_xml_drops_the_connection_at_once_and_says_why():
    from drivers.qtm.client import QtmClient

    fake = _FakeQtm(b"<QTM_Parameters_Ver_1.28><The_3D>")
    client = QtmClient("127.0.0.1", fake.port)
    try:
        _wait(lambda: client.poll(0.05) == [] and fake.connects >= 2, "a second connection")
        # at once, not after the handshake timeout: the reason is the document, not silence
        assert "not well-formed" in client.stats.last_error and client.stats.malformed >= 1
        assert not client.connected
    finally:
        client.close()
        fake.close()


def test_unreadable_parameter_xml_in_a_mid_stream_re_read_reconnects(dribble):
    rec, motion = dribble
    with QtmServer(rec, port=0, loop=True) as server:
        driver = QtmDriver("127.0.0.1", server.port)
        try:
            _collect(driver, 5)
            content = server.content
            good = content.parameters_xml
            answers = iter(["<QTM_Parameters_Ver_1.28><The_3D>"])
            content.parameters_xml = lambda *a: next(answers, None) or good(*a)   # broken once
            driver.client.request_parameters()
            _collect(driver, 1000, until=lambda: driver.stats.reconnects >= 1)
            frames = _collect(driver, 10)
        finally:
            driver.close()
    assert driver.stats.malformed == 1 and "not well-formed" in driver.client.stats.last_error
    _check_against_offline(frames, motion)


def test_the_simulator_keeps_only_the_latest_commands(dribble):
    from simulators.qtm.server import COMMAND_LOG

    with QtmServer(dribble[0], port=0) as server, socket.create_connection(("127.0.0.1", server.port)) as s:
        s.settimeout(DEADLINE_S)
        n = COMMAND_LOG + 50
        s.sendall(b"".join(P.encode_text(P.COMMAND, f"QTMVersion {i}") for i in range(n)))
        want = len(P.encode_text(P.COMMAND, "QTM RT Interface connected")) + n * len(
            P.encode_text(P.COMMAND, "QTM Version is 2024.2 (build 0)"))
        got = 0
        while got < want:
            chunk = s.recv(65536)
            assert chunk, "the simulator closed the connection"
            got += len(chunk)
        assert len(server.stats.commands) == COMMAND_LOG and server.stats.commands[-1] == f"QTMVersion {n - 1}"


@pytest.mark.parametrize("speed", ["nan", "inf", "0", "-1"])
def test_the_simulator_refuses_a_speed_that_is_not_positive_and_finite(dribble, speed):
    with pytest.raises(ValueError, match="--speed"):
        QtmServer(dribble[0], port=0, speed=float(speed))



def _read_packets(s: socket.socket, n: int) -> list[int]:
    """The types of the next ``n`` packets (nothing else may be in flight)."""
    buf, types = b"", []
    while len(types) < n:
        while len(buf) >= P.HEADER_SIZE and len(buf) >= P.header(buf)[0]:
            types.append(P.header(buf)[1])
            buf = buf[P.header(buf)[0]:]
        if len(types) < n:
            chunk = s.recv(65536)
            assert chunk, "the simulator closed the connection"
            buf += chunk
    assert buf == b"" and len(types) == n
    return types


def test_after_the_end_get_current_frame_answers_no_more_data_as_qtm_does(dribble):
    with QtmServer(dribble[0], port=0, speed=50.0) as server, \
            socket.create_connection(("127.0.0.1", server.port)) as s:
        s.settimeout(DEADLINE_S)
        assert _read_packets(s, 1) == [P.COMMAND]                        # the welcome
        _wait(server.finished.is_set, "the end of the recording")
        assert _read_packets(s, 1) == [P.EVENT]                          # RT from file stopped
        s.sendall(P.encode_text(P.COMMAND, "GetCurrentFrame 3D"))
        assert _read_packets(s, 1) == [P.NO_MORE_DATA]


def test_skeleton_global_and_local_are_component_names_the_simulator_knows(dribble):
    with QtmServer(dribble[0], port=0) as server, socket.create_connection(("127.0.0.1", server.port)) as s:
        s.settimeout(DEADLINE_S)
        assert _read_packets(s, 1) == [P.COMMAND]
        for name in ("Skeleton:global", "Skeleton:local", "3D:global"):
            s.sendall(P.encode_text(P.COMMAND, f"GetCurrentFrame {name}"))
            assert _read_packets(s, 1) == [P.ERROR if name == "3D:global" else P.DATA], name


class _LateClock:
    """The client's ``time``: the real clock plus an offset the test moves on, as a caller that
    polls only after the handshake timeout (or a process that stalled that long) sees it."""

    def __init__(self) -> None:
        self.offset_s = 0.0

    def monotonic(self) -> float:
        return time.monotonic() + self.offset_s

    def monotonic_ns(self) -> int:
        return time.monotonic_ns() + int(self.offset_s * 1e9)

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)


def test_an_answer_waiting_in_the_socket_counts_though_the_caller_polls_after_the_timeout(monkeypatch):
    """A server answering every step at once, a client polled only when HANDSHAKE_TIMEOUT_S has
    passed since (its clock moved on, no waiting): the answer already in the socket is read
    before the timeout is judged, so the welcome, the version, the parameters and a mid-stream
    re-read of them all go through, and the connection is never dropped."""
    from drivers.qtm import client as C

    clock = _LateClock()
    monkeypatch.setattr(C, "time", clock)
    xml = b"<QTM_Parameters_Ver_1.28><The_3D><Label><Name>a</Name></Label></The_3D></QTM_Parameters_Ver_1.28>\0"
    with socket.socket() as listen:
        listen.bind(("127.0.0.1", 0))
        listen.listen(1)
        client = C.QtmClient("127.0.0.1", listen.getsockname()[1])
        try:
            _wait(lambda: client.poll(0.05) == [] and client._state == "welcome", "the connection made")
            conn, _ = listen.accept()
            with conn:
                def answered_late(packet: bytes, state: str) -> None:
                    conn.sendall(packet)
                    assert select.select([client._sock], [], [], DEADLINE_S)[0], "the answer did not arrive"
                    clock.offset_s += C.HANDSHAKE_TIMEOUT_S + 1.0
                    assert client.poll(0.0) == []
                    assert client._state == state, client.stats.last_error

                answered_late(P.encode_text(P.COMMAND, "QTM RT Interface connected"), "version")
                answered_late(P.encode_text(P.COMMAND, "Version set to 1.28"), "parameters")
                answered_late(P.encode_packet(P.XML, xml), "streaming")
                client.request_parameters()
                client.poll(0.0)                                  # sends GetParameters 3D again
                assert client._params_pending
                answered_late(P.encode_packet(P.XML, xml), "streaming")
        finally:
            client.close()
    assert client.params_id == 2 and not client._params_pending and client.params.labels == ("a",)
    assert client.stats.last_error == "" and client.generation == 1


def test_the_benchmark_says_in_one_line_that_it_needs_qtm_rt():
    """``benchmarks/qtm_bench.py`` compares against qtm-rt (the ``bench`` extra): without it, one
    line and exit status 2, not a traceback."""
    bench = Path(__file__).resolve().parents[1] / "benchmarks" / "qtm_bench.py"
    code = ("import runpy, sys; sys.modules['qtm_rt'] = None; sys.argv = ['qtm_bench.py', '--quick']; "
            f"runpy.run_path({str(bench)!r}, run_name='__main__')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 1 and "qtm-rt" in lines[0], out.stderr
