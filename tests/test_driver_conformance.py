"""One set of checks for every driver, each run against its real simulator over real sockets.

After python-can's back-to-back interface tests and river's ``check_estimator``: the contract of
:class:`drivers.base.Driver` is checked the same way for all of them.  A driver takes part by
defining ``conformance_setup(shared_file, tmp_dir)`` in its package (see
:mod:`drivers.conformance`); drivers without a simulator, or not written yet, are skipped with
the reason.
"""

from __future__ import annotations

import importlib
import threading
import time

import numpy as np
import pytest

from conftest import shared_file
from drivers import DRIVERS
from drivers.conformance import ConformanceRig
from simulators import SIMULATORS

COMMON_STATUS_KEYS = ("fps", "frames", "malformed", "lost", "late", "reconnects")
#: Generous: frames must arrive at all (a rig delivers them within a fraction of a second).
DEADLINE_S = 15.0


def _setup(name: str):
    if name not in SIMULATORS:
        pytest.skip(f"driver '{name}' has no simulator in simulators.SIMULATORS")
    try:
        module = importlib.import_module(DRIVERS[name])
    except ImportError as exc:
        pytest.skip(f"{DRIVERS[name]} cannot be imported yet ({exc})")
    setup = getattr(module, "conformance_setup", None)
    if setup is None:
        pytest.skip(f"{DRIVERS[name]} defines no conformance_setup(shared_file, tmp_dir) yet")
    return setup


@pytest.fixture(params=sorted(DRIVERS))
def rig(request, tmp_path):
    rig: ConformanceRig = _setup(request.param)(shared_file, tmp_path)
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


def test_close_is_idempotent(rig):
    _collect(rig, 1)
    rig.driver.close()
    rig.driver.close()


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
