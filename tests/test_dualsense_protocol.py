"""DualSense USB report 0x01 and calibration feature 0x05 against protocols.md §6.

Reports are written byte by byte (or with ``struct``) from the reference offsets, which count
the report id at index 0, not with our simulator's encoder.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest

from coach_live.errors import DecodeError
from drivers.dualsense import protocol as p

G = 9.80665


def _report() -> bytes:
    r = bytearray(64)
    r[0] = 0x01
    r[1:7] = bytes([10, 20, 200, 250, 33, 44])            # LX LY RX RY L2 R2
    r[7] = 0x7E                                           # sequence
    r[8:12] = bytes([0x23, 0x81, 0x03, 0x00])             # d-pad 3 (se) + cross; L1 + R3; PS + touchpad
    r[16:22] = struct.pack("<3h", 1200, -2400, 32767)     # gyro pitch, yaw, roll
    r[22:28] = struct.pack("<3h", -8192, 100, 8000)       # accel x, y, z
    r[28:32] = struct.pack("<I", 0xDEADBEEF)              # sensor timestamp, 1/3 µs
    r[33:37] = bytes([0x05, 0x80, 0x47, 0x21])            # touch 0: active, id 5, x = 0x780, y = 0x214
    r[37:41] = bytes([0x86, 0x10, 0x00, 0x00])            # touch 1: inactive (bit 7), id 6, x = 0x010
    r[53] = 0x17                                          # charging (1), battery data 7
    return bytes(r)


def _feature() -> bytes:
    f = bytearray(41)
    f[0] = 0x05
    struct.pack_into("<h", f, 1, 3)       # pitch bias
    struct.pack_into("<h", f, 3, -5)      # yaw bias
    struct.pack_into("<h", f, 5, 2)       # roll bias
    for off, v in zip(range(7, 19, 2), (8840, -8760, 8790, -8805, 8815, -8790)):
        struct.pack_into("<h", f, off, v)  # pitch+, pitch−, yaw+, yaw−, roll+, roll−
    struct.pack_into("<h", f, 19, 540)    # speed+
    struct.pack_into("<h", f, 21, 520)    # speed−
    for off, v in zip(range(23, 35, 2), (8250, -8110, 8140, -8230, 8305, -8080)):
        struct.pack_into("<h", f, off, v)  # acc x+, x−, y+, y−, z+, z−
    return bytes(f)


def test_sticks_and_triggers():
    r = p.parse_input_report(_report())
    assert r.sticks == (10, 20, 200, 250) and r.triggers == (33, 44)


def test_sequence():
    assert p.parse_input_report(_report()).seq == 0x7E


def test_buttons_and_dpad():
    r = p.parse_input_report(_report())
    assert r.dpad == "se"
    assert r.pressed() == {"cross", "l1", "r3", "ps", "touchpad"}
    released = bytearray(_report())
    released[8] = 0x08
    assert p.parse_input_report(bytes(released)).dpad is None


def test_gyro_raw():
    assert p.parse_input_report(_report()).gyro_raw.tolist() == [1200, -2400, 32767]


def test_accel_raw():
    assert p.parse_input_report(_report()).acc_raw.tolist() == [-8192, 100, 8000]


def test_timestamp():
    assert p.parse_input_report(_report()).timestamp == 0xDEADBEEF
    assert p.TIMESTAMP_UNITS_PER_S == 3_000_000   # µs = ts / 3


def test_touch_points():
    t0, t1 = p.parse_input_report(_report()).touch
    assert (t0.active, t0.contact_id, t0.x, t0.y) == (True, 5, 0x780, 0x214)
    assert (t1.active, t1.contact_id, t1.x) == (False, 6, 0x010)


def test_battery_status():
    r = p.parse_input_report(_report())
    assert (r.charging_status, r.battery_data, r.battery_percent) == (1, 7, 75)
    full = bytearray(_report())
    full[53] = 0x2A
    assert p.parse_input_report(bytes(full)).battery_percent == 100


def test_calibration_fields():
    cal = p.Calibration.from_feature(_feature())
    assert cal.gyro_bias == (3, -5, 2)
    assert cal.gyro_plus == (8840, 8790, 8815) and cal.gyro_minus == (-8760, -8805, -8790)
    assert (cal.gyro_speed_plus, cal.gyro_speed_minus) == (540, 520)
    assert cal.acc_plus == (8250, 8140, 8305) and cal.acc_minus == (-8110, -8230, -8080)
    assert cal.to_feature() == _feature()


def test_gyro_scaling_follows_kernel_formula():
    cal = p.Calibration.from_feature(_feature())
    raw = np.array([1200, -2400, 32767])
    # °/s = raw · (speed+ + speed−) / (|plus − bias| + |minus − bias|); bias not subtracted from raw
    want = [1200 * 1060 / (abs(8840 - 3) + abs(-8760 - 3)),
            -2400 * 1060 / (abs(8790 + 5) + abs(-8805 + 5)),
            32767 * 1060 / (abs(8815 - 2) + abs(-8790 - 2))]
    assert cal.gyro_si(raw) == pytest.approx(np.radians(want), rel=1e-12)


def test_accel_scaling_follows_kernel_formula():
    cal = p.Calibration.from_feature(_feature())
    raw = np.array([-8192, 100, 8000])
    # bias = plus − (plus − minus)/2;  g = (raw − bias) · 2 / (plus − minus)
    want = []
    for r, plus, minus in zip(raw, (8250, 8140, 8305), (-8110, -8230, -8080)):
        bias = plus - (plus - minus) / 2
        want.append((r - bias) * 2 / (plus - minus))
    assert cal.acc_si(raw) == pytest.approx(np.array(want) * G, rel=1e-12)
    # a symmetric ±8192 calibration is the nominal 8192 counts per g (±4 g)
    sym = p.Calibration((0, 0, 0), (1, 1, 1), (-1, -1, -1), 1, 1, (8192,) * 3, (-8192,) * 3)
    assert sym.acc_si(np.array([8192, 0, -4096])) == pytest.approx([G, 0, -G / 2])


def test_bad_reports_raise_decode_error():
    with pytest.raises(DecodeError):
        p.parse_input_report(_report()[:40])
    with pytest.raises(DecodeError):
        p.parse_input_report(b"\x31" + _report()[1:])
    with pytest.raises(DecodeError):
        p.Calibration.from_feature(_feature()[:20])
    with pytest.raises(DecodeError):
        p.Calibration.from_feature(bytes([0x05]) + bytes(40))   # all zero: no range
