"""The DualSense driver against the simulated controller: real recording in, SI samples out."""

from __future__ import annotations


import numpy as np
import pytest

from conftest import shared_file
from coach_live.errors import DeviceError
from drivers.dualsense import protocol as p
from drivers.dualsense.driver import DualSenseDriver, DualSenseSession
from drivers.hid_socket import SocketTransport
from simulators.dualsense.device import CALIBRATION, SimulatedDualSense
from simulators.joycon.hidsim import BackgroundServer
from simulators.joycon.recording import load_imu_recording


@pytest.fixture(scope="module")
def recording():
    return load_imu_recording(shared_file("imu/xio-fusion/sensor_data.csv"))


def _steps(cal: p.Calibration) -> tuple[np.ndarray, np.ndarray]:
    """One raw count in SI units, per axis (acc, gyro)."""
    return 1 / cal.acc_counts_per_ms2(), 1 / cal.gyro_counts_per_rads()


def _check(samples, recording):
    t = np.array([s.time_s for s in samples])
    acc, gyr = np.array([s.acc for s in samples]), np.array([s.gyr for s in samples])
    want_acc, want_gyr = recording.at(t)
    acc_step, gyr_step = _steps(CALIBRATION)
    assert np.all(np.abs(acc - want_acc) <= acc_step / 2 + 1e-12)
    assert np.all(np.abs(gyr - want_gyr) <= gyr_step / 2 + 1e-12)
    return t


def test_driver_yields_recording_in_si_units(recording):
    sim = SimulatedDualSense(recording, realtime=False)
    session = DualSenseSession(sim)
    session.setup()
    assert session.calibration == CALIBRATION
    samples = []
    while len(samples) < 5000:                    # 20 s at 250 Hz, across the timestamp wrap
        got = session.read_samples(0.05)
        assert got
        samples += got
    t = _check(samples, recording)
    assert np.allclose(np.diff(t), 0.004)         # sensor timestamp: 12 000 × 1/3 µs per report
    assert session.stats.lost == 0 and session.stats.malformed == 0


def test_garbled_reports_counted_and_lost_reports_from_sequence(recording):
    sim = SimulatedDualSense(recording, realtime=False)
    session = DualSenseSession(sim)
    session.setup()
    first = session.read_samples(0.0)
    sim.inject(bytes([0x01]) + bytes(20))         # short
    sim.inject(bytes([0x31]) + bytes(77))         # Bluetooth report: not ours
    sim.drop(3)                                   # three reports never arrive
    rest = session.read_samples(0.0)
    assert first and rest
    assert session.stats.malformed == 2 and session.stats.lost == 3
    _check(first + rest, recording)


def test_unplug_mid_stream_counted_then_reconnect(recording):
    sim = SimulatedDualSense(recording, realtime=False)
    driver = DualSenseDriver(lambda: sim)
    driver.reconnect_period_s = 0.0
    assert driver.read_samples(0.0)
    sim.unplug()
    assert driver.read_samples(0.0) == []
    assert driver.stats.errors == 1 and "\n" not in driver.stats.last_error
    sim.replug()
    assert driver.read_samples(0.0) and driver.stats.reconnects == 1


def test_session_raises_one_line_device_error_on_unplug(recording):
    sim = SimulatedDualSense(recording, realtime=False)
    session = DualSenseSession(sim)
    session.setup()
    sim.unplug()
    with pytest.raises(DeviceError) as err:
        session.read_samples(0.0)
    assert "\n" not in str(err.value)


def test_bad_calibration_is_a_device_error(recording):
    bad = p.Calibration((0, 0, 0), (0, 0, 0), (0, 0, 0), 540, 540, (8192,) * 3, (-8192,) * 3)
    sim = SimulatedDualSense(recording, calibration=bad, realtime=False)
    with pytest.raises(DeviceError, match="calibration"):
        DualSenseSession(sim).setup()


def test_driver_over_socket_transport(recording):
    with BackgroundServer(lambda: SimulatedDualSense(recording, realtime=True)) as server:
        driver = DualSenseDriver(lambda: SocketTransport(server.endpoint))
        samples = []
        while len(samples) < 100:
            samples += driver.read_samples(0.2)
        driver.close()
        t = _check(samples, recording)
        assert np.allclose(np.diff(t), 0.004)
