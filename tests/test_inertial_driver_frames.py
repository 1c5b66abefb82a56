"""What the inertial drivers put in their frames: ``source`` "inertial" (in the wire header too,
so the engine can choose the per-frame placement), and ``capture_ns`` = ``time.monotonic_ns()``
at the read that brought the bytes (serial read for Xbus, HID read for Joy-Con/DualSense), not a
later point such as the end of a batch of reads or publishing.

Each device is wrapped in a pass-through that notes the monotonic time just before and just after
every read; a sample must carry a time between the end of the read that completed it and the
start of the next read.  The simulators are the devices; the driver code is unchanged.
"""

from __future__ import annotations

import threading
import time
import types

import numpy as np
import pytest

from _runtime_util import wait_for
from conftest import shared_file
from drivers.dualsense.driver import DualSenseSession
from drivers.joycon.driver import JoyConSession
from drivers.xbus import protocol as xp
from drivers.xbus.device import MtiDevice
from drivers.xbus.driver import XbusDriver
from simulators.dualsense.device import SimulatedDualSense
from simulators.joycon.device import SimulatedJoyCon
from simulators.joycon.recording import load_imu_recording


class _Stamped:
    """Pass-through around a transport or serial port that notes (before, after, data) per read."""

    def __init__(self, inner) -> None:
        self._inner = inner
        self.reads: list[tuple[int, int, bytes]] = []

    def read(self, *args):
        before = time.monotonic_ns()
        data = self._inner.read(*args)
        self.reads.append((before, time.monotonic_ns(), bytes(data or b"")))
        return data

    def __getattr__(self, name):
        return getattr(self._inner, name)


def _interval(reads, k: int) -> tuple[int, int]:
    """From the end of read ``k`` to the start of the next read (or now)."""
    nxt = reads[k + 1][0] if k + 1 < len(reads) else time.monotonic_ns()
    return reads[k][1], nxt


@pytest.mark.parametrize("kind", ["joycon", "dualsense"])
def test_hid_samples_carry_the_time_of_their_report_read(kind):
    if kind == "joycon":
        sim = SimulatedJoyCon(load_imu_recording(shared_file("imu/scikit-kinematics/data_xsens.txt")),
                              realtime=False)
        stamped = _Stamped(sim)
        session, per_report = JoyConSession(stamped), 3
    else:
        sim = SimulatedDualSense(load_imu_recording(shared_file("imu/xio-fusion/sensor_data.csv")),
                                 realtime=False)
        stamped = _Stamped(sim)
        session, per_report = DualSenseSession(stamped), 1
    session.setup()
    stamped.reads.clear()
    samples = []
    for _ in range(4):                       # whole batches: many reports per read_samples call
        samples += session.read_samples(0.05)
    reports = [k for k, (_, _, data) in enumerate(stamped.reads) if data and data[0] in (0x30, 0x01)]
    assert len(samples) == per_report * len(reports) and len(reports) > 10
    for n, s in enumerate(samples):
        lo, hi = _interval(stamped.reads, reports[n // per_report])
        assert lo <= s.capture_ns <= hi, f"sample {n}: capture_ns is not the time of its report's read"


class _StampedMti(MtiDevice):
    """An MtiDevice whose serial port is wrapped once it is open (handshake reads included from
    GoToMeasurement on, which is when MTData2 starts)."""

    def connect(self, measure: bool = True) -> None:
        super().connect(measure)
        self.stamped = self.serial = _Stamped(self.serial)


def test_xbus_frames_carry_the_time_of_the_serial_read_that_completed_their_sample(tmp_path):
    from coach_live.inertial.body import Body, template_offsets
    from simulators.xbus.recordings import load_broad
    from simulators.xbus.virtual import VirtualMti

    sim = VirtualMti(load_broad(shared_file("imu/broad/02_undisturbed_slow_rotation_B.hdf5")),
                     link=str(tmp_path / "mti"), loop=True)
    sim.start()
    device = _StampedMti(sim.path, "pelvis", quaternion=False)
    driver = XbusDriver([device], Body(template_offsets(), {"pelvis": "pelvis"}), "p1", calibration_s=0.2)
    frames = []
    try:
        driver.connect()
        deadline = time.monotonic() + 20
        while len(frames) < 20 and time.monotonic() < deadline:
            frames += driver.read(0.1)
        # let samples pile up on the port (256 bytes: about four MTData2 messages), so the next
        # read brings several at once
        wait_for(lambda: device.stamped.in_waiting >= 256, 10, 0.005)
        frames += driver.read(0.1)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and len(frames) < 60:
            frames += driver.read(0.1)
    finally:
        driver.close()
        sim.stop()
    reads = device.stamped.reads
    assert len(frames) >= 60 and device.reconnects == 0
    # which read completed which sample: replay the bytes through a fresh parser
    parser, completed_in = xp.XbusParser(), {}
    for k, (_, _, data) in enumerate(reads):
        for m in parser.feed(data):
            if m.mid == xp.MID_MTDATA2:
                stf = next(it.value for it in xp.decode_mtdata2(m.data) if it.spec.name == "SampleTimeFine")
                completed_in.setdefault(stf, k)
    stf0 = min(completed_in, key=completed_in.get)       # the driver's time zero: the first sample
    by_read: dict[int, set[int]] = {}
    for f in frames:
        k = completed_in[int(round(f.time_s * 10000)) + stf0]
        lo, hi = _interval(reads, k)
        assert lo <= f.capture_ns <= hi, f"frame {f.seq}: capture_ns is not its serial read's time"
        by_read.setdefault(k, set()).add(f.capture_ns)
    assert max(len(v) for v in by_read.values()) == 1   # frames of one read share its time exactly
    assert any(sum(1 for f in frames if completed_in[int(round(f.time_s * 10000)) + stf0] == k) > 3
               for k in by_read)                          # and the pause did bring several in one read
    assert np.all(np.diff([f.capture_ns for f in frames]) >= 0)


@pytest.mark.parametrize("kind", ["joycon", "dualsense"])
def test_hid_frames_say_inertial_on_the_wire(kind, tmp_path):
    from coach_live.runtime.bus import Subscriber
    from drivers.dualsense.driver import DualSenseDriver
    from drivers.hid_imu import run_imu_driver
    from drivers.joycon.driver import JoyConDriver

    suit = tmp_path / "one.toml"
    suit.write_text('[suit]\nname = "one"\ncalibration_s = 0.2\n\n[sensors.pelvis]\nhid_serial = "S"\nid = "imu"\n')
    sub = Subscriber("tcp://127.0.0.1:0", topics=("frame/",), bind=True)
    args = types.SimpleNamespace(suit=str(suit), serial=None, sensor_id="imu", performer="ath1",
                                 frames=sub.endpoint, count=0, config=None)
    if kind == "joycon":
        sim = SimulatedJoyCon(load_imu_recording(shared_file("imu/scikit-kinematics/data_xsens.txt")))
        driver = JoyConDriver(lambda: sim, sensor_id="imu")
    else:
        sim = SimulatedDualSense(load_imu_recording(shared_file("imu/xio-fusion/sensor_data.csv")))
        driver = DualSenseDriver(lambda: sim, sensor_id="imu")
    stop = threading.Event()
    t = threading.Thread(target=run_imu_driver, args=(driver, args), kwargs=dict(stop=stop))
    t.start()
    try:
        msg = None
        while msg is None or msg.kind != "frame":
            msg = sub.recv(10.0)
            assert msg is not None, "no frames published"
    finally:
        stop.set()
        t.join(5)
        sub.close()
    assert msg.source == "inertial" and msg.body.source == "inertial"
    assert 0 < msg.capture_ns == msg.body.capture_ns <= time.monotonic_ns()
