"""One set of checks for every driver, each run against its real simulator over real sockets.

After python-can's back-to-back interface tests and river's ``check_estimator``: the contract of
:class:`drivers.base.Driver` is checked the same way for all of them.  Each driver's rig (its
simulator and the driver connected to it) is in ``tests/_rigs.py``; every driver in
``drivers.DRIVERS`` must have one there.
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

from _rigs import RIGS, ConformanceRig
from coach_live.errors import CoachLiveError
from conftest import shared_file
from drivers import DRIVERS
from simulators import SIMULATORS

COMMON_STATUS_KEYS = ("fps", "frames", "malformed", "lost", "late", "reconnects")
#: Generous: frames must arrive at all (a rig delivers them within a fraction of a second).
DEADLINE_S = 15.0
#: Known breaches of the close contract, each with its cause (strict: the test fails once fixed).


def test_every_driver_has_a_simulator_and_a_rig():
    assert sorted(RIGS) == sorted(DRIVERS) == sorted(SIMULATORS)


@pytest.fixture(params=sorted(DRIVERS))
def rig(request, tmp_path):
    rig: ConformanceRig = RIGS[request.param](shared_file, tmp_path)
    yield rig
    rig.driver.close()
    rig.close()


def _collect(rig: ConformanceRig, n: int) -> list:
    frames: list = []
    deadline = time.monotonic() + DEADLINE_S
    while len(frames) < n:
        assert time.monotonic() < deadline, f"only {len(frames)} of {n} frames within {DEADLINE_S} s"
        frames += rig.driver.read(0.1)
    return frames


def test_frames_flow_with_monotonic_times_and_identity(rig):
    frames = _collect(rig, 30)
    times = np.array([f.time_s for f in frames])
    capture = np.array([f.capture_ns for f in frames], dtype=np.int64)
    assert (np.diff(times) > 0).all(), "time_s must increase strictly"
    assert (np.diff(capture) >= 0).all(), "capture_ns must not decrease"
    assert (capture > 0).all()
    assert all(f.performer_id == rig.performer_id for f in frames)
    for f in frames:
        assert f.joints and len(set(f.joints)) == len(f.joints)
        assert f.positions.shape == (len(f.joints), 3) and f.valid.shape == (len(f.joints),)
        assert np.isfinite(f.positions[f.valid]).all() and f.valid.any()
    assert [f.seq for f in frames] == sorted(f.seq for f in frames)
    assert rig.driver.stats.frames == len(frames)


def test_read_returns_within_its_timeout_when_nothing_arrives(rig):
    _collect(rig, 5)
    rig.pause()
    deadline = time.monotonic() + DEADLINE_S
    while rig.driver.read(0.1):                # what was already on its way
        assert time.monotonic() < deadline, "frames kept coming after the simulator paused"
    for timeout_s in (0.0, 0.2):
        start = time.monotonic()
        assert rig.driver.read(timeout_s) == []
        # not a speed check: a read that ignored its timeout would block for ever
        assert time.monotonic() - start < timeout_s + 2.0


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="counts descriptors in /proc/self/fd (Linux)")
def test_close_releases_the_device_stops_the_stream_and_is_idempotent(rig):
    """close() gives back the driver's socket, port or pty; a second close() is harmless; and a
    closed driver delivers nothing (a read either returns no frame or says, as a CoachLiveError,
    that the driver is closed)."""
    _collect(rig, 1)
    before = _open_fds()
    rig.driver.close()
    assert _open_fds() < before, "close() released no descriptor"
    rig.driver.close()
    try:
        after = rig.driver.read(0.2)
    except CoachLiveError:
        after = []
    assert after == [], "a closed driver still delivers frames"


def test_malformed_input_is_counted_and_never_raises(rig):
    _collect(rig, 5)
    before = rig.driver.stats.malformed
    rig.inject_malformed(3)
    deadline = time.monotonic() + DEADLINE_S
    while rig.driver.stats.malformed < before + 3:
        assert time.monotonic() < deadline, "malformed input was not counted"
        rig.driver.read(0.1)
    assert _collect(rig, 5)                    # and the stream goes on
    assert rig.driver.stats.malformed == before + 3


def test_status_has_the_common_keys(rig):
    frames = _collect(rig, 5)
    status = rig.driver.status()
    missing = [k for k in COMMON_STATUS_KEYS if k not in status]
    assert not missing, f"status() lacks {missing}"
    assert all(isinstance(status[k], (int, float)) for k in COMMON_STATUS_KEYS)
    assert status["frames"] == len(frames) and status["malformed"] == 0


def test_run_delivers_frames_and_status_and_stops_on_the_event(rig):
    frames, statuses, stop = [], [], threading.Event()
    loop = threading.Thread(target=rig.driver.run, args=(frames.append, statuses.append, stop),
                            kwargs=dict(status_period_s=0.1), daemon=True)
    loop.start()
    deadline = time.monotonic() + DEADLINE_S
    while len(frames) < 10 or len(statuses) < 2:
        assert time.monotonic() < deadline and loop.is_alive()
        time.sleep(0.02)
    stop.set()
    loop.join(DEADLINE_S)
    assert not loop.is_alive(), "run() did not return after stop was set"
    assert all(k in statuses[-1] for k in COMMON_STATUS_KEYS)
    assert rig.driver.stats.frames == len(frames)
    assert all(f.performer_id == rig.performer_id for f in frames)
