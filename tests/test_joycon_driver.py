"""The Joy-Con driver against the simulated controller: real recording in, SI samples out.

The simulator is the device behind the transport interface (in process, and over the loopback
TCP transport); the driver code is the production code, unchanged.
"""

from __future__ import annotations

import io
import threading
import time
import types

import numpy as np
import pytest

from conftest import shared_file
from coach_live.errors import DeviceError
from coach_live.model import Frame
from drivers.hid_imu import run_imu_driver
from drivers.hid_socket import SocketTransport
from drivers.joycon import protocol as p
from drivers.joycon.driver import JoyConDriver, JoyConSession
from simulators.joycon.device import FACTORY_CALIBRATION, SimulatedJoyCon
from simulators.joycon.hidsim import BackgroundServer
from simulators.joycon.recording import load_imu_recording

ACC_STEP = 9.80665 / 4096 * 1.02          # one count, with margin for the calibration factor
GYR_STEP = np.radians(1 / 14.247) * 1.02


@pytest.fixture(scope="module")
def recording():
    return load_imu_recording(shared_file("imu/scikit-kinematics/data_xsens.txt"))


def _drain(driver_or_session, max_calls=1000) -> list:
    out = []
    for _ in range(max_calls):
        got = driver_or_session.read_samples(0.05)
        if not got:
            break
        out += got
    return out


def _check_against_recording(samples, recording):
    t = np.array([s.time_s for s in samples])
    acc = np.array([s.acc for s in samples])
    gyr = np.array([s.gyr for s in samples])
    want_acc, want_gyr = recording.at(t)
    assert np.abs(acc - want_acc).max() <= ACC_STEP / 2
    assert np.abs(gyr - want_gyr).max() <= GYR_STEP / 2
    return t


@pytest.mark.parametrize("product", [p.PRODUCT_JOYCON_RIGHT, p.PRODUCT_JOYCON_LEFT, p.PRODUCT_PRO])
def test_driver_yields_recording_in_si_units(recording, product):
    sim = SimulatedJoyCon(recording, product_id=product, realtime=False)
    session = JoyConSession(sim)
    session.setup()
    assert session.product_id == product                  # learned from device info (0x02)
    assert session.calibration == FACTORY_CALIBRATION and session.calibration_source == "factory"
    samples = _drain(session)
    # 200 Hz for the whole recording, three samples per report
    assert len(samples) == 3 * sim.reports_sent and abs(len(samples) / 200 - recording.duration) < 0.02
    t = _check_against_recording(samples, recording)
    assert np.allclose(np.diff(t), 0.005)
    assert session.stats.malformed == 0 and session.stats.lost == 0
    # the handshake the reference describes: SPI reads, IMU on, then mode 0x30
    subs = [s for s, _ in sim.subcommands]
    assert subs[-2:] == [p.SUB_ENABLE_IMU, p.SUB_INPUT_MODE] and p.SUB_SPI_READ in subs


def test_right_joycon_raw_y_z_are_mirrored(recording):
    """Right Joy-Con: raw Y/Z counts have the opposite sign of the common frame (Linux)."""
    sim = SimulatedJoyCon(recording, product_id=p.PRODUCT_JOYCON_RIGHT, realtime=False)
    session = JoyConSession(sim)
    session.setup()
    report = p.parse_full_report(sim.read(64, 10))
    sample = session.samples_from(report, 0)[0]
    cal = FACTORY_CALIBRATION
    raw = report.acc_raw[0]
    by_formula = [raw[i] * cal.acc_coeff[i] / (cal.acc_coeff[i] - cal.acc_origin[i]) / 4096 * 9.80665
                  for i in range(3)]
    assert sample.acc == pytest.approx(np.array(by_formula) * [1, -1, -1])
    acc0, _ = recording.at(np.array([0.0]))
    assert sample.acc == pytest.approx(acc0[0], abs=ACC_STEP)


def test_user_calibration_is_preferred(recording):
    user = p.ImuCalibration((5, 6, 7), (16000, 16100, 16200), (-3, 4, -5), (13000, 13100, 13200))
    sim = SimulatedJoyCon(recording, user_calibration=user, realtime=False)
    session = JoyConSession(sim)
    session.setup()
    assert session.calibration == user and session.calibration_source == "user"
    _check_against_recording(_drain(session), recording)


def test_garbled_and_short_reports_are_counted_not_fatal(recording):
    sim = SimulatedJoyCon(recording, realtime=False)
    session = JoyConSession(sim)
    session.setup()
    first = session.read_samples(0.05)
    sim.inject(b"\x30\x01\x02")                 # short 0x30
    sim.inject(bytes([0x77]) + bytes(48))       # unknown report id
    rest = _drain(session)
    assert session.stats.malformed == 2
    assert len(first) + len(rest) == 3 * sim.reports_sent


def test_lost_reports_are_counted_from_the_timer(recording):
    sim = SimulatedJoyCon(recording, realtime=False)
    session = JoyConSession(sim)
    session.setup()
    session.read_samples(0.0)
    sim.drop(5)                                 # five reports lost on the radio link
    session.read_samples(0.0)
    assert session.stats.lost == 5


def test_unplug_mid_stream_raises_one_line_device_error(recording):
    sim = SimulatedJoyCon(recording, realtime=False)
    session = JoyConSession(sim)
    session.setup()
    assert session.read_samples(0.05)
    sim.unplug()
    with pytest.raises(DeviceError) as err:
        session.read_samples(0.05)
    assert "\n" not in str(err.value) and "unplugged" in str(err.value)


def test_driver_counts_unplug_and_reconnects(recording):
    sim = SimulatedJoyCon(recording, realtime=False)
    driver = JoyConDriver(lambda: sim)
    driver.reconnect_period_s = 0.0
    assert driver.read_samples(0.05)
    sim.unplug()
    assert driver.read_samples(0.05) == []
    assert driver.stats.errors == 1 and "unplugged" in driver.stats.last_error
    assert driver.read_samples(0.05) == []      # still unplugged: reopening fails, counted
    assert driver.stats.errors == 2 and driver.stats.reconnects == 0
    sim.replug()
    again = driver.read_samples(0.05)
    assert again and driver.stats.reconnects == 1
    assert again[0].time_s == 0.0               # a fresh connection restarts the device clock
    assert driver.status()["connected"] is True


def test_driver_run_loop_feeds_frames_to_sink(recording):
    """Driver.run (the base loop) hands the consumer's frames to the sink and stops on request."""
    sim = SimulatedJoyCon(recording, realtime=True)
    seen: list = []

    def consumer(samples):
        seen.extend(samples)
        return [Frame("p1", len(seen), samples[-1].time_s, samples[-1].capture_ns, ("chest",),
                      np.zeros((1, 3)), np.ones(1, bool), source="inertial")]

    driver = JoyConDriver(lambda: sim, consumer=consumer)
    frames, stop = [], threading.Event()
    t = threading.Thread(target=driver.run, args=(frames.append, None, stop))
    t.start()
    while len(seen) < 30:
        threading.Event().wait(0.02)
    stop.set()
    t.join(5)
    assert frames and driver.stats.frames == len(frames)
    assert len(seen) >= 30 and driver.transport is None     # run() closed the driver


def test_driver_over_socket_transport(recording):
    """Driver in this process, simulator served on a loopback TCP port (as the CLI pair runs)."""
    with BackgroundServer(lambda: SimulatedJoyCon(recording, realtime=True)) as server:
        driver = JoyConDriver(lambda: SocketTransport(server.endpoint))
        samples = []
        while len(samples) < 60:
            samples += driver.read_samples(0.2)
        driver.close()
        assert driver.session is None
        t = _check_against_recording(samples, recording)
        assert np.allclose(np.diff(t), 0.005)
        assert driver.stats.malformed == 0


def test_cli_prints_samples_from_simulator(recording):
    sim = SimulatedJoyCon(recording, realtime=False)
    driver = JoyConDriver(lambda: sim)
    out = io.StringIO()
    args = types.SimpleNamespace(suit=None, count=7)
    assert run_imu_driver(driver, args, out=out) == 0
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("sensor,time_s,acc_x") and len(lines) == 8
    values = np.array([[float(v) for v in ln.split(",")[2:]] for ln in lines[1:]])
    acc, gyr = recording.at(np.arange(7) * 0.005)
    assert np.abs(values[:, :3] - acc).max() < ACC_STEP
    assert np.abs(values[:, 3:] - gyr).max() < GYR_STEP


def test_no_controller_is_a_one_line_device_error():
    from drivers.joycon import open_transport

    with pytest.raises(DeviceError) as err:     # real hidapi: no devices on this machine
        open_transport(serial="no-such-serial")
    assert "\n" not in str(err.value) and "--device" in str(err.value)


def test_suit_publishes_frames_over_zeromq(tmp_path):
    """With a suit the driver fuses the samples and publishes frame/<performer> on ZeroMQ.  The
    x-io recording starts with the sensor lying still, the calibration pose the suit waits for
    (the hand-held Xsens one is first still after about 9 s)."""
    recording = load_imu_recording(shared_file("imu/xio-fusion/sensor_data.csv"))
    from coach_live.runtime.bus import Subscriber
    from drivers.hid_imu import imu_sensor_id

    suit = tmp_path / "one.toml"
    suit.write_text('[suit]\nname = "one-joycon"\ncalibration_s = 0.3\n\n'
                    '[sensors.pelvis]\nhid_serial = "SIM-JC-0001"\nid = "jc_pelvis"\n')
    args = types.SimpleNamespace(suit=str(suit), serial=None, sensor_id=None, performer="ath1",
                                 frames="", count=0, config=None)
    assert imu_sensor_id(args, "joycon") == "jc_pelvis"
    sub = Subscriber("tcp://127.0.0.1:0", topics=("frame/",), bind=True)
    args.frames = sub.endpoint
    sim = SimulatedJoyCon(recording, realtime=True)
    driver = JoyConDriver(lambda: sim, sensor_id=imu_sensor_id(args, "joycon"))
    stop = threading.Event()
    t = threading.Thread(target=run_imu_driver, args=(driver, args), kwargs=dict(stop=stop))
    t.start()
    try:
        msgs = []
        deadline = time.monotonic() + 60    # a hang guard: the start (suit, fusion, sockets) is slow under load
        while len(msgs) < 10:
            m = sub.recv(max(deadline - time.monotonic(), 0.0))
            assert m is not None, f"{len(msgs)} of 10 frames published within 60 s"
            if m.kind == "frame":
                msgs.append(m)
    finally:
        stop.set()
        t.join(5)
        sub.close()
    f = msgs[-1].body
    assert msgs[-1].topic == "frame/ath1" and "pelvis" in f.joints
    assert np.isfinite(f.positions).all() and f.time_s >= 0.3
    assert f.estimated is not None and f.estimated.any()     # segments without a sensor
