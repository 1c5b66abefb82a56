"""The PyPI ``joycon-python`` client (module ``pyjoycon``) reads our simulated Joy-Con.

This is the one sanctioned simulation boundary: above hidapi, with the same device interface.
Within this test only, ``hid.device`` is replaced by a factory of hidapi-compatible objects
(``open(vid, pid, serial)``, ``read(n, timeout_ms)`` → list of ints, ``write(buf)``, ``close()``)
backed by :class:`~simulators.joycon.device.SimulatedJoyCon`.  pyjoycon does its own handshake
(SPI 0x6050, 0x8026, 0x6020, then ``40 01``, ``03 30``) and parses 0x30 reports itself; its
calibrated values must equal ours for the same reports.

pyjoycon's package ``__init__`` imports ``pyglm``; where that is missing only its ``joycon``
submodule is loaded (it needs nothing but ``hid``).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import threading
import time
import types
from pathlib import Path

import numpy as np
import pytest

from conftest import shared_file
from drivers.joycon import protocol as p
from drivers.joycon.driver import JoyConSession
from simulators.joycon.device import FACTORY_CALIBRATION, SimulatedJoyCon
from simulators.joycon.recording import load_imu_recording

hid = pytest.importorskip("hid")


class HidapiLikeDevice:
    """A ``hid.device`` look-alike in front of a simulated controller."""

    def __init__(self, sim: SimulatedJoyCon) -> None:
        self.sim = sim
        self.full_reports: list[bytes] = []      # every 0x30 report handed out, in order
        self._parked = threading.Event()

    def open(self, vendor_id: int, product_id: int, serial_number: str | None = None) -> None:
        if (vendor_id, product_id) != (p.VENDOR_ID, self.sim.product_id):
            raise OSError("open failed")

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        # cython-hidapi: timeout_ms == 0 means a blocking read
        while True:
            if self._parked.is_set():
                threading.Event().wait()         # test over: block this reader thread for good
            data = self.sim.read(max_length, timeout_ms or 50)
            if data or timeout_ms:
                if data[:1] == b"\x30":
                    self.full_reports.append(data)
                return list(data)

    def write(self, buf) -> int:
        return self.sim.write(bytes(buf))

    def close(self) -> None:
        self.sim.close()

    def park(self) -> None:
        self._parked.set()


def _import_pyjoycon_joycon(monkeypatch):
    spec = importlib.util.find_spec("pyjoycon")
    if spec is None:
        pytest.skip("joycon-python is not installed (pip install joycon-python)")
    before = set(sys.modules)
    try:
        import pyjoycon.joycon as mod
    except ImportError:  # pyglm missing: load the submodule under an empty package
        for name in set(sys.modules) - before:
            sys.modules.pop(name, None)
        pkg = types.ModuleType("pyjoycon")
        pkg.__path__ = [str(Path(spec.origin).parent)]
        monkeypatch.setitem(sys.modules, "pyjoycon", pkg)
        mod = importlib.import_module("pyjoycon.joycon")
    for name in set(sys.modules) - before:
        if name.startswith("pyjoycon"):
            monkeypatch.setitem(sys.modules, name, sys.modules[name])
    return mod


@pytest.mark.filterwarnings("ignore:setDaemon:DeprecationWarning")
def test_pyjoycon_reads_our_simulated_joycon(monkeypatch):
    recording = load_imu_recording(shared_file("imu/scikit-kinematics/data_xsens.txt"))
    sim = SimulatedJoyCon(recording, product_id=p.PRODUCT_JOYCON_RIGHT, realtime=True)
    dev = HidapiLikeDevice(sim)
    monkeypatch.setattr(hid, "device", lambda: dev)
    pyjoycon = _import_pyjoycon_joycon(monkeypatch)

    jc = pyjoycon.JoyCon(p.VENDOR_ID, p.PRODUCT_JOYCON_RIGHT)
    seen: list[tuple[bytes, list[float]]] = []
    lock = threading.Lock()

    def hook(j):
        values = [j.get_accel_x(k) for k in range(3)] + [j.get_accel_y(k) for k in range(3)] \
            + [j.get_accel_z(k) for k in range(3)] + [j.get_gyro_x(k) for k in range(3)] \
            + [j.get_gyro_y(k) for k in range(3)] + [j.get_gyro_z(k) for k in range(3)]
        with lock:
            seen.append((bytes(j._input_report), values))

    jc.register_update_hook(hook)
    deadline = time.monotonic() + 10
    while len(seen) < 30 and time.monotonic() < deadline:
        time.sleep(0.02)
    dev.park()
    with lock:
        captured = list(seen)
    assert len(captured) >= 30

    # pyjoycon's handshake, as the reference records it
    spi = [int.from_bytes(a[0:4], "little") for s, a in sim.subcommands if s == p.SUB_SPI_READ]
    assert spi == [p.SPI_COLOURS, p.SPI_USER_IMU_MAGIC, p.SPI_IMU_FACTORY]
    assert [s for s, _ in sim.subcommands][-2:] == [p.SUB_ENABLE_IMU, p.SUB_INPUT_MODE]
    # the calibration it read is the one in our flash
    cal = FACTORY_CALIBRATION
    assert (jc._ACCEL_OFFSET_X, jc._ACCEL_OFFSET_Y, jc._ACCEL_OFFSET_Z) == cal.acc_origin
    assert (jc._GYRO_OFFSET_X, jc._GYRO_OFFSET_Y, jc._GYRO_OFFSET_Z) == cal.gyro_offset
    assert jc.color_body == (0x1E, 0xDC, 0x00)

    # our driver on a fresh device gives the samples of the same reports
    ours_sim = SimulatedJoyCon(recording, product_id=p.PRODUCT_JOYCON_RIGHT, realtime=False)
    session = JoyConSession(ours_sim)
    session.setup()
    ours = []
    while len(ours) < 3 * (len(dev.full_reports) + 1):
        got = session.read_samples(0.05)
        assert got
        ours += got
    signs = p.axis_signs(p.PRODUCT_JOYCON_RIGHT)
    acc_coeff, gyr_coeff = np.asarray(cal.acc_coeff, float), np.asarray(cal.gyro_coeff, float)
    for report, values in captured:
        k = dev.full_reports.index(report)
        v = np.array(values).reshape(6, 3).T          # sample × (ax, ay, az, gx, gy, gz)
        for i in range(3):
            s = ours[3 * k + i]
            # back from our SI values to counts, then through pyjoycon's own calibration formula
            acc_raw = np.rint(s.acc * signs * cal.acc_counts_per_ms2())
            gyr_raw = np.rint(s.gyr * signs * cal.gyro_counts_per_rads() + cal.gyro_offset)
            assert v[i, 0:3] == pytest.approx((acc_raw - cal.acc_origin) * 0x4000 / acc_coeff, abs=1e-9)
            assert v[i, 3:6] == pytest.approx((gyr_raw - cal.gyro_offset) * 0x343B / gyr_coeff, abs=1e-9)
            # and, independently, pyjoycon's values at dekuNukem's nominal 0.070 °/s per count
            # are the recording's angular rate (to within the nominal-vs-calibrated scale, ~1 %)
            _, want = recording.at(np.array([s.time_s]))
            dps = v[i, 3:6] * 0.070 * signs
            assert np.radians(dps) == pytest.approx(want[0], rel=0.02, abs=np.radians(0.2))
