"""IMU samples are checked where they enter: device quaternions must be unit, signals finite.

A virtual MTi on a real pty streams a recording whose quaternions include NaN, infinite, zero,
doubled and slightly-off ones; the driver's device must hand out only finite samples with unit
quaternions, renormalising the near-unit ones (within ``QUAT_NORM_TOLERANCE``) and counting the
rest as decode errors.
"""

from __future__ import annotations

import time

import numpy as np

from drivers.xbus.device import MtiDevice
from simulators.imu_synth import ImuRecording
from simulators.xbus.virtual import VirtualMti

N = 60
#: the documented tolerance (``coach_live.inertial.samples.QUAT_NORM_TOLERANCE``, docs/protocol.md)
QUAT_NORM_TOLERANCE = 0.01
#: rows of the recording with a broken quaternion, and those only slightly off unit
BAD = {10: [np.nan, 0, 0, 1], 20: [np.inf, 0, 0, 0], 30: [0, 0, 0, 0], 40: [2, 0, 0, 0],
       50: [1 + 3 * QUAT_NORM_TOLERANCE, 0, 0, 0]}
NEAR = {15: [1 + 0.5 * QUAT_NORM_TOLERANCE, 0, 0, 0], 25: [0, 0, 0, 1 - 0.5 * QUAT_NORM_TOLERANCE]}


def _recording() -> ImuRecording:
    t = np.arange(N) / 100.0
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (N, 1))
    for k, q in {**BAD, **NEAR}.items():
        quat[k] = q
    acc = np.tile([0.0, 0.0, 9.81], (N, 1))
    return ImuRecording("pelvis", t, acc, np.zeros((N, 3)), np.tile([20.0, 0.0, -40.0], (N, 1)), quat)


def _until(pred, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, "the expected samples did not arrive"


def test_broken_device_quaternions_are_dropped_counted_and_near_unit_ones_renormalised(tmp_path):
    sim = VirtualMti(_recording(), link=str(tmp_path / "mti"), speed=4.0)
    sim.start()
    dev = MtiDevice(sim.path, "pelvis")
    try:
        dev.connect()
        samples: list = []

        def done() -> bool:
            samples.extend(dev.read())
            return len(samples) + dev.decode_errors >= N
        _until(done)
    finally:
        dev.close()
        sim.stop()
    assert dev.decode_errors == len(BAD) and len(samples) == N - len(BAD)
    norms = np.array([np.linalg.norm(s.quat) for s in samples])
    assert np.isfinite(norms).all() and np.abs(norms - 1).max() < 1e-12
    assert dev.last_error.startswith("IMU sample from 'pelvis' has a quaternion of norm")
    from coach_live.inertial.samples import QUAT_NORM_TOLERANCE as documented
    assert documented == QUAT_NORM_TOLERANCE
