"""Defects the fuzz targets found (``benchmarks/fuzz.py``), each as the exact input, built by hand.

- wire: JSON with an integer of more than 4300 digits made ``json.loads`` raise a plain
  ValueError, which escaped ``wire.load_json`` (a hello or status with one stopped the engine's
  frame loop, a control request its control loop);
- engine: ``set_sensitivity`` (any float setting) with a value of 4300 digits, valid JSON, made
  ``float()`` raise OverflowError, which escaped ``EngineProcess.control`` and ended the engine;
- xbus: an MTData2 message with neither an orientation nor accelerometer and gyroscope (only
  counters, as the MTi-G-710 capture has) reached the orientation filter, whose ValueError
  escaped ``XbusDriver.read`` and stopped the driver;
- fusion: an IMU whose first reading is all zeros (a Joy-Con before its IMU is enabled) started
  the Madgwick filter from a NaN orientation, and every frame after it had NaN joint centres
  marked valid; a huge but finite rate overflowed the quaternion's norm to the same effect;
- joycon: a calibration block with a zero coefficient passed, and scaled every reading to 0.

- comparator: a frame with no joints at all (valid on the wire) made the normaliser raise
  IndexError (the engine counted it as a comparator error); it is a bad frame now, counted.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from coach_live import wire
from coach_live.errors import DecodeError
from coach_live.model import ImuSample

DIGITS = b"7" * 5000


def _message(kind: str, name: str, payload: bytes) -> bytes:
    return wire._pack(kind, wire._topic(kind, name), payload, seq=0, capture_ns=0, send_ns=0,
                      source="unknown", flags=0, joints=0)


# ----------------------------------------------------------------------------- wire

@pytest.mark.parametrize("kind", ["hello", "status"])
def test_json_with_a_5000_digit_integer_is_a_decode_error(kind):
    data = _message(kind, "p1", b'{"performer_id": "p1", "n": ' + DIGITS + b"}")
    with pytest.raises(DecodeError, match="not JSON") as err:
        wire.decode(data)
    assert "\n" not in str(err.value) and len(str(err.value)) < 400


def test_control_request_with_a_5000_digit_integer_is_a_decode_error():
    with pytest.raises(DecodeError, match="control request is not JSON"):
        wire.load_json(b'{"cmd": "set_sensitivity", "value": ' + DIGITS + b"}", "control request")


# ----------------------------------------------------------------------------- engine

@pytest.fixture(scope="module")
def engine(tmp_path_factory):
    """A real engine on inproc sockets, with an expert from the bundled C3D."""
    import os

    from coach_live.engine.expert import Expert
    from coach_live.io import load_motion
    from coach_live.paths import bundled_data_dir
    from coach_live.runtime.engine_proc import EngineProcess

    d = tmp_path_factory.mktemp("engine")
    Expert.build(load_motion(bundled_data_dir() / "cmu_02_05.c3d").slice_time(None, 2.0), "cmu").save(d / "cmu.npz")
    eng = EngineProcess(str(d / "cmu.npz"), frames=f"inproc://reg-frames-{os.getpid()}",
                        feedback=f"inproc://reg-feedback-{os.getpid()}", control=f"inproc://reg-control-{os.getpid()}")
    yield eng
    eng.close()


def test_engine_answers_a_float_setting_of_4300_digits_with_an_error(engine):
    value = int("7" * 4300)  # json.loads accepts it (the limit is above 4300 digits); float() does not
    for cmd in ("set_sensitivity", "set_tolerance", "set_extremum_threshold"):
        reply = engine.control({"cmd": cmd, "value": value})
        assert reply["ok"] is False and "too large" in reply["error"], reply


@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan])
def test_engine_refuses_a_setting_that_is_not_a_finite_number(engine, value):
    """JSON's Infinity/NaN (or 1e999) parse as floats: no sensitivity, tolerance or threshold
    takes them, and nothing is stored."""
    for cmd in ("set_sensitivity", "set_tolerance", "set_extremum_threshold"):
        reply = engine.control({"cmd": cmd, "value": value})
        assert reply["ok"] is False and "invalid" in reply["error"], (cmd, reply)


def test_engine_counts_a_hello_with_a_5000_digit_integer_as_malformed(engine):
    before = engine.malformed
    engine.handle(_message("hello", "p1", b'{"performer_id": "p1", "joints": [], "n": ' + DIGITS + b"}"))
    assert engine.malformed == before + 1 and "not JSON" in engine.last_error


# ----------------------------------------------------------------------------- xbus

class _Port:
    """A serial port that returns the given chunks, one per read."""

    def __init__(self, chunks):
        self.chunks = list(chunks)

    @property
    def in_waiting(self):
        return len(self.chunks[0]) if self.chunks else 0

    def read(self, n=1):
        return self.chunks.pop(0) if self.chunks else b""

    def write(self, data):
        return len(data)

    def close(self):
        pass


def test_xbus_message_without_orientation_or_signals_is_a_counted_decode_error():
    from coach_live.inertial.body import Body, template_offsets
    from drivers.xbus import protocol as xp
    from drivers.xbus.device import MtiDevice
    from drivers.xbus.driver import XbusDriver

    only_counters = xp.encode_message(xp.MID_MTDATA2, xp.encode_mtdata2([(0x1020, 7), (0x1060, 123_000)]))
    device = MtiDevice("/nonexistent/mti", "s0")
    device.serial = _Port([only_counters])
    driver = XbusDriver([device], Body(template_offsets(), {"pelvis": "s0"}), "p1", calibration_s=0.0)
    assert driver.read(0.0) == []
    assert device.decode_errors == 1 and "neither a quaternion nor" in device.last_error
    assert driver.stats.malformed == 1


def test_check_sample_refuses_a_sample_with_nothing_to_fuse():
    from coach_live.inertial.samples import check_sample

    with pytest.raises(DecodeError, match="neither a quaternion nor"):
        check_sample(ImuSample("s0", 1.0, 0, acc=np.array([0.0, 0.0, 9.8])))
    assert check_sample(ImuSample("s0", 1.0, 0, acc=np.zeros(3), gyr=np.zeros(3))) is not None


# ----------------------------------------------------------------------------- fusion

def test_filter_waits_for_a_gravity_reading_before_it_starts():
    from coach_live.inertial.fusion import OrientationFilter

    up = ImuSample("s", 0.010, 0, acc=np.array([0.0, 0.5, 9.8]), gyr=np.zeros(3))
    zero = [ImuSample("s", t, 0, acc=np.zeros(3), gyr=np.zeros(3)) for t in (0.0, 0.005)]
    f = OrientationFilter()
    for s in zero:
        assert np.isfinite(f.update(s)).all()
    q = f.update(up)
    fresh = OrientationFilter().update(ImuSample("s", 0.010, 0, acc=up.acc, gyr=up.gyr))
    assert np.allclose(q, fresh)  # the zero readings were not taken as an orientation


def test_filter_survives_a_huge_finite_rate():
    from coach_live.inertial.fusion import OrientationFilter

    f = OrientationFilter()
    f.update(ImuSample("s", 0.0, 0, acc=np.array([0.0, 0.0, 9.8]), gyr=np.zeros(3)))
    for k, gyr in enumerate(([1e300, 0.0, 0.0], [1e300, -1e300, 1e300], [0.1, 0.0, 0.0])):
        q = f.update(ImuSample("s", 0.005 * (k + 1), 0, acc=np.array([1e200, 0.0, 9.8]), gyr=np.array(gyr)))
        assert np.isfinite(q).all() and math.isclose(float(q @ q), 1.0, rel_tol=1e-9)


def test_joycon_whose_first_report_reads_zero_gives_finite_frames():
    """The fuzz input: the right Joy-Con's handshake, then its first full report with the three
    IMU samples all zero, through the driver and the suit's frames consumer (``drive --suit``)."""
    import _fuzz_devices as fd

    _, flags, handshake, stream = fd.joycon_seeds()[0]
    first = bytearray(stream[0])
    first[13:49] = bytes(36)
    from drivers.joycon.driver import JoyConDriver

    transport = fd._Replay(list(handshake) + [bytes(first), *stream[1:8]])
    driver = JoyConDriver(lambda: transport, sensor_id="imu")
    transport.streaming = True
    samples = []
    while transport.reports:
        samples += driver.read_samples(0.0)
    frames = fd._fresh(fd._suit_frames())(samples)
    assert frames and all(np.isfinite(f.positions[f.valid]).all() for f in frames)


def test_joycon_calibration_with_a_zero_coefficient_is_refused():
    from drivers.joycon import protocol as p

    block = p.ImuCalibration(acc_origin=(5, 5, 5), acc_coeff=(0, 16384, 16384)).to_bytes()
    with pytest.raises(DecodeError, match="zero coefficient"):
        p.ImuCalibration.from_bytes(block)


def test_comparator_counts_a_frame_without_joints_as_bad():
    from coach_live.engine.comparator import Comparator
    from coach_live.engine.expert import Expert
    from coach_live.io import load_motion
    from coach_live.model import Frame
    from coach_live.paths import bundled_data_dir

    m = load_motion(bundled_data_dir() / "cmu_02_05.c3d").slice_time(None, 1.0)
    comp = Comparator(Expert.build(m, "cmu"))
    for k in range(4):
        comp.update(Frame("p1", k, float(m.times[k]), 0, m.joints, m.positions[k], m.valid[k]))
    bad = comp.stats()["bad_frames"]
    assert comp.update(Frame("p1", 4, float(m.times[4]), 0, (), np.zeros((0, 3)), np.zeros(0, bool))) == []
    assert comp.stats()["bad_frames"] == bad + 1
