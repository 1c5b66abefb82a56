"""Driver ↔ virtual MTi over real ptys: handshake, precisions, unplug/replug, garbage, bad checksums."""

from __future__ import annotations

import os
import random
import select
import time

import numpy as np
import pytest
import serial

from conftest import shared_file
from drivers.xbus import protocol as xp
from drivers.xbus.device import MtiDevice, output_configuration
from drivers.xbus.driver import XbusDriver
from coach_live.errors import DeviceError
from coach_live.inertial.body import Body, template_offsets
from simulators.imu_synth import ImuRecording
from simulators.xbus.recordings import load_broad
from simulators.xbus.virtual import VirtualMti


#: Seconds the sensor is held still at the start: the calibration pose the driver waits for.
HOLD_S = 0.4
#: The straggler wait (stream seconds) of drivers fed by several virtual MTis: they are threads of
#: this process, and on a loaded machine one can fall 50 ms (wall) behind another, which the
#: driver's default (0.1 s of stream, 50 ms at 2x) would rightly treat as a stalled sensor, held
#: and marked estimated.  Unplugged sensors are not waited for, so this delays no unplug test.
_SHARED_GIL_WAIT_S = 0.5


def _recording(n: int = 2000, rate: float = 100.0, seed: int = 1) -> ImuRecording:
    """A sensor held still for :data:`HOLD_S`, then slowly turning, with consistent quaternion,
    gyro and gravity (deterministic)."""
    t = np.arange(n) / rate
    moving = np.maximum(t - HOLD_S, 0.0)
    ang = 0.5 * np.sin(0.7 * moving)
    quat = np.stack([np.cos(ang / 2), np.zeros(n), np.zeros(n), np.sin(ang / 2)], 1)
    gyr = np.stack([np.zeros(n), np.zeros(n), np.where(t > HOLD_S, 0.35 * np.cos(0.7 * moving), 0.0)], 1)
    acc = np.tile([0.0, 0.0, 9.81], (n, 1)) + np.random.default_rng(seed).normal(0, 0.01, (n, 3))
    mag = np.stack([20 * np.sin(ang), 20 * np.cos(ang), -40 * np.ones(n)], 1)
    return ImuRecording("pelvis", t, acc, gyr, mag, quat)


def _collect(dev: MtiDevice, count: int, timeout_s: float = 20.0) -> list:
    """At least ``count`` samples from ``dev``, waiting on its port for bytes (fail after ``timeout_s``)."""
    out = []
    deadline = time.monotonic() + timeout_s
    while len(out) < count:
        assert time.monotonic() < deadline, f"only {len(out)} of {count} samples within {timeout_s} s"
        select.select([dev.serial.fileno()], [], [], 0.1)
        out += dev.read()
    return out


@pytest.fixture
def sim(tmp_path):
    v = VirtualMti(_recording(), link=str(tmp_path / "mti0"), speed=2.0)
    v.start()
    yield v
    v.stop()


def test_handshake_sequence_and_decoded_samples(sim):
    dev = MtiDevice(sim.path, "pelvis")
    dev.connect()
    try:
        assert sim.requests[:4] == [xp.MID_GOTO_CONFIG, xp.MID_REQ_DID, xp.MID_SET_OUTPUT_CONFIGURATION,
                                    xp.MID_GOTO_MEASUREMENT]
        assert dev.device_id == 0x037003F8
        assert sim.output == output_configuration()
        samples = _collect(dev, 25)
    finally:
        dev.close()
    assert len(samples) > 20
    rec = sim.rec
    for s in samples:
        k = s.counter
        assert s.time_s == pytest.approx(rec.times[k], abs=1e-4)
        assert np.allclose(s.acc, rec.acc[k], atol=1e-5)
        assert np.allclose(s.gyr, rec.gyr[k], atol=1e-6)
        assert np.allclose(s.mag, rec.mag[k], atol=1e-4)
        assert np.allclose(s.quat, rec.quat[k], atol=1e-6)
    assert dev.lost == 0 and dev.checksum_errors == 0


@pytest.mark.parametrize("precision", [xp.PREC_FP1220, xp.PREC_FP1632, xp.PREC_FLOAT64])
@pytest.mark.parametrize("coords", [xp.COORD_ENU, xp.COORD_NED, xp.COORD_NWU])
def test_precisions_and_coordinate_systems_round_trip(sim, precision, coords):
    dev = MtiDevice(sim.path, "pelvis", precision=precision, coords=coords)
    dev.connect()
    try:
        samples = _collect(dev, 10)
    finally:
        dev.close()
    assert samples
    tol = 2e-6 if precision == xp.PREC_FP1220 else 1e-9
    for s in samples:
        assert np.allclose(s.quat, sim.rec.quat[s.counter], atol=tol)  # back in ENU whatever was asked
        assert np.allclose(s.gyr, sim.rec.gyr[s.counter], atol=tol)


def test_no_device_is_a_clear_error(tmp_path):
    with pytest.raises(DeviceError, match="cannot open serial port"):
        MtiDevice(str(tmp_path / "absent")).connect()
    master, slave = os.openpty()  # a port where nobody answers
    try:
        dev = MtiDevice(os.ttyname(slave), ack_timeout_s=0.05, retries=2)
        with pytest.raises(DeviceError, match="did not acknowledge"):
            dev.connect()
    finally:
        os.close(master)
        os.close(slave)


def _driver(sim: VirtualMti) -> XbusDriver:
    body = Body(template_offsets(), {"pelvis": "pelvis"})
    return XbusDriver([MtiDevice(sim.path, "pelvis", retry_s=0.05)], body, calibration_s=0.2)


def _frames_for(driver: XbusDriver, seconds: float) -> list:
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        out += driver.read(0.05)
    return out


def test_unplug_and_replug_within_a_second(sim):
    driver = _driver(sim)
    driver.connect()
    try:
        before = _frames_for(driver, 0.5)
        assert before
        sim.unplug()
        _frames_for(driver, 0.2)
        assert not driver.devices[0].connected
        sim.replug()
        t0 = time.monotonic()
        after = []
        while not after and time.monotonic() - t0 < 1.0:
            after = driver.read(0.05)
        assert after, "no frames within 1 s of replugging"
        assert time.monotonic() - t0 < 1.0
        assert driver.stats.reconnects == 1
        assert after[0].seq > before[-1].seq and after[0].time_s > before[-1].time_s
        assert sim.path in driver.status()["last_error"]  # the unplug was reported, naming the port
    finally:
        driver.close()


def test_garbage_and_bad_checksums_are_counted_and_frames_keep_flowing(sim):
    driver = _driver(sim)
    driver.connect()
    try:
        _frames_for(driver, 0.4)
        n0 = driver.stats.frames
        sim.inject(b"\x00\x13\x11noise\xfa\xff")
        sim.corrupt_next(3)
        # the same garbage every run (random bytes could hold a frame header that swallows one of
        # the corrupted frames, and the count would vary with the draw)
        sim.inject(random.Random(64).randbytes(64).replace(b"\xfa", b"\x00"))
        frames, deadline = [], time.monotonic() + 20.0
        while (len(frames) <= 20 or driver.stats.malformed < 3 or driver.stats.lost < 3) \
                and time.monotonic() < deadline:   # a busy machine may take longer than usual
            frames += driver.read(0.05)
        st = driver.status()
    finally:
        driver.close()
    assert len(frames) > 20 and driver.stats.frames > n0
    assert st["malformed"] >= 3 and st["lost"] >= 3
    assert st["ports"][sim.path]["garbage_bytes"] >= 64
    assert all(np.isfinite(f.positions).all() for f in frames)


def test_real_imu_recording_streams_through_pty(tmp_path):
    rec = load_broad(shared_file("imu/broad/02_undisturbed_slow_rotation_B.hdf5"))
    sim = VirtualMti(rec, link=str(tmp_path / "broad"), speed=1.0)
    sim.start()
    try:
        dev = MtiDevice(sim.path, "broad", quaternion=False)
        dev.connect()
        samples = _collect(dev, 10)
        dev.close()
    finally:
        sim.stop()
    assert samples and samples[0].counter == 0 and samples[0].quat is None
    # BROAD's first sample, through float32 on the wire
    assert np.allclose(samples[0].acc, [0.08702, 0.11293, 9.85026], atol=1e-5)
    assert np.allclose(samples[0].gyr, [0.0031957, 0.0031957, 0.0], atol=1e-7)


def test_pyserial_sees_a_binary_transparent_port(sim):
    """All 256 byte values survive the pty in both directions (raw mode)."""
    port = serial.Serial(sim.path, 115200, timeout=0.5)
    try:
        port.write(xp.encode_message(xp.MID_GOTO_CONFIG))
        payload = bytes(range(256))
        port.write(xp.encode_message(xp.MID_SET_OUTPUT_CONFIGURATION, payload[:252]))
        parser = xp.XbusParser()
        msgs = []
        end = time.monotonic() + 1.0
        while time.monotonic() < end and not any(m.mid == 0xC1 for m in msgs):
            msgs += parser.feed(port.read(512))
    finally:
        port.close()
    ack = [m for m in msgs if m.mid == 0xC1][0]
    assert ack.data == payload[:252]


def _pelvis_and_thigh(tmp_path):
    """Two virtual MTis (pelvis, the reference, and right thigh) on their own ptys, streaming at
    2x, and a driver of both: (pelvis sim, thigh sim, body, driver)."""
    a = VirtualMti(_recording(), link=str(tmp_path / "a"), speed=2.0)
    rec_b = _recording(seed=2)
    rec_b.sensor_id = "r_thigh"
    b = VirtualMti(rec_b, link=str(tmp_path / "b"), speed=2.0)
    a.start()
    b.start()
    body = Body(template_offsets(), {"pelvis": "pelvis", "r_thigh": "r_thigh"})
    driver = XbusDriver([MtiDevice(a.path, "pelvis", retry_s=0.05), MtiDevice(b.path, "r_thigh", retry_s=0.05)],
                        body, calibration_s=0.2, max_wait_s=_SHARED_GIL_WAIT_S)
    return a, b, body, driver


def test_one_of_two_sensors_unplugged_frames_keep_flowing_marked_estimated(tmp_path):
    a, b, body, driver = _pelvis_and_thigh(tmp_path)
    knee = body.joints.index("r_knee")
    try:
        driver.connect()
        before = _frames_for(driver, 0.5)
        assert before and not before[-1].estimated[knee]
        b.unplug()
        during = _frames_for(driver, 0.5)
        assert len(during) > 20 and during[-1].estimated[knee]
        b.replug()
        after = _frames_for(driver, 0.8)
        assert after and not after[-1].estimated[knee]
        assert driver.stats.reconnects == 1
        # the replugged sensor's clock stood still for the second it was away (0.5 s at 2x, and
        # the reconnect): put back on the suit's time base, it is current again, not a second or
        # more behind the reference (at most the straggler wait, if this machine delayed it)
        assert abs(driver.latest["pelvis"] - driver.latest["r_thigh"]) <= _SHARED_GIL_WAIT_S + 0.1
    finally:
        driver.close()
        a.stop()
        b.stop()


def test_a_connected_sensor_that_goes_quiet_is_marked_estimated_until_it_is_current(tmp_path):
    """A stalled link (the sensor still connected, its line quiet): once the straggler wait is
    over, frames hold its last orientation, and its joints say so (and the calibration takes no
    still evidence from it); when its samples flow again the marks go."""
    a, b, body, driver = _pelvis_and_thigh(tmp_path)
    knee, hip = body.joints.index("r_knee"), body.joints.index("pelvis")
    try:
        driver.connect()
        before = _frames_for(driver, 0.6)
        assert before and not before[-1].estimated[knee]
        b.pause()
        during = _frames_for(driver, 0.6)
        assert len(during) > 20 and during[-1].estimated[knee] and not during[-1].estimated[hip]
        assert driver.latest["pelvis"] - driver.latest["r_thigh"] > 0.2   # held, while the reference ran on
        status = driver.status()
        assert status["held_sensors"] == ["r_thigh"] and status["held_frames"] >= 20
        b.pause(False)
        after = _frames_for(driver, 0.6)
        assert after and not after[-1].estimated[knee]
        assert driver.stats.reconnects == 0 and driver.devices[1].connected
        assert driver.status()["held_sensors"] == []
    finally:
        driver.close()
        a.stop()
        b.stop()


def test_xsens_text_export_streams_with_its_device_quaternion(tmp_path):
    from simulators.xbus.recordings import load_recordings
    (rec,) = load_recordings(shared_file("imu/scikit-kinematics/data_xsens.txt"))
    assert rec.rate_hz == pytest.approx(50.0) and len(rec.times) == 953
    assert rec.gyr[0, 2] == pytest.approx(0.05086)
    sim = VirtualMti(rec, link=str(tmp_path / "txt"), speed=4.0)
    sim.start()
    try:
        dev = MtiDevice(sim.path, "x")
        dev.connect()
        samples = _collect(dev, 10)
        dev.close()
    finally:
        sim.stop()
    assert samples[0].counter == 0
    assert np.allclose(samples[0].quat, [0.567189, 0.769786, 0.003829, 0.292765], atol=1e-6)
    assert np.allclose(samples[0].gyr, [0.059158, -0.030138, 0.050860], atol=1e-6)


def test_several_sensors_on_one_port_as_a_bus(tmp_path):
    recs = []
    for k, seg in enumerate(("pelvis", "r_thigh", "l_thigh")):
        r = _recording(seed=k)
        r.sensor_id = seg
        recs.append(r)
    sim = VirtualMti(recs, link=str(tmp_path / "bus"), speed=2.0)
    sim.start()
    bus = {1: "pelvis", 2: "r_thigh", 3: "l_thigh"}
    body = Body(template_offsets(), {s: s for s in bus.values()})
    dev = MtiDevice(sim.path, "pelvis", bus=bus)
    driver = XbusDriver([dev], body, calibration_s=0.2)
    try:
        driver.connect()
        frames = _frames_for(driver, 0.6)
    finally:
        driver.close()
        sim.stop()
    assert len(frames) > 20 and driver.stats.lost == 0 and driver.stats.malformed == 0
    assert set(driver.latest) == set(bus.values())
    assert not frames[-1].estimated[body.joints.index("l_knee")]
    # a bus id nobody configured is counted, not crashed on
    dev2 = MtiDevice("unused", "x", bus={1: "pelvis"})
    dev2.serial = serial.serial_for_url("loop://", timeout=0)
    dev2.serial.write(xp.encode_message(xp.MID_MTDATA2, xp.encode_mtdata2([(0x1020, 1)]), bid=7))
    assert dev2.read() == [] and dev2.decode_errors == 1 and "bus id 0x07" in dev2.last_error


def test_body_sensors_without_a_port_are_a_config_error():
    from coach_live.errors import ConfigError
    body = Body(template_offsets(), {"pelvis": "pelvis", "trunk": "trunk"})
    with pytest.raises(ConfigError, match="trunk"):
        XbusDriver([MtiDevice("/dev/null-x", "pelvis")], body)


def test_a_sensor_unplugged_during_the_pose_does_not_count_as_still(tmp_path):
    """Its held orientation is no measurement: the driver does not calibrate while one sensor of
    the pose is away, and does once it is back and the performer holds still."""
    n = 3000
    still = ImuRecording("pelvis", np.arange(n) / 100.0, np.tile([0.0, 0.0, 9.81], (n, 1)), np.zeros((n, 3)),
                         np.tile([20.0, 0.0, -40.0], (n, 1)), np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)))
    thigh = ImuRecording("r_thigh", still.times, still.acc, still.gyr, still.mag, still.quat)
    a = VirtualMti(still, link=str(tmp_path / "a"), speed=2.0)
    b = VirtualMti(thigh, link=str(tmp_path / "b"), speed=2.0)
    a.start()
    b.start()
    body = Body(template_offsets(), {"pelvis": "pelvis", "r_thigh": "r_thigh"})
    driver = XbusDriver([MtiDevice(a.path, "pelvis", retry_s=0.05), MtiDevice(b.path, "r_thigh", retry_s=0.05)],
                        body, calibration_s=1.0, max_wait_s=_SHARED_GIL_WAIT_S)
    try:
        driver.connect()
        deadline = time.monotonic() + 10.0
        while "r_thigh" not in {sid for sid, f in driver.filters.items() if f.q is not None}:
            assert time.monotonic() < deadline
            driver.read(0.05)
        b.unplug()
        away = _frames_for(driver, 1.5)           # 3 s of recording: longer than the still period
        assert not driver.devices[1].connected and not away and not body.calibrated
        b.replug()
        deadline = time.monotonic() + 10.0
        while not body.calibrated:
            assert time.monotonic() < deadline, driver.status()["calibration"]
            driver.read(0.05)
    finally:
        driver.close()
        a.stop()
        b.stop()
