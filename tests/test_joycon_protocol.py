"""Joy-Con report parsing and scaling against the byte layouts of protocols.md §5.

Every report here is written byte by byte (or with ``struct``) from the reference layout, not
with our own encoder, so that encoder and decoder cannot share a mistake.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from coach_live.errors import DecodeError
from drivers.joycon import protocol as p

G = 9.80665
# Three IMU samples: (acc x, y, z, gyro x, y, z) each, int16 LE at bytes 13..48.
IMU = [(4096, -2048, 1000, 143, -286, 7000),
       (-4096, 32767, -32768, -143, 0, 1),
       (12, 34, 56, 78, 90, -12)]


def _report() -> bytes:
    header = bytes([
        0x30,         # report id
        0x5A,         # timer
        0x91,         # battery: high nibble 9 = level 8 (full) + charging; low nibble 1 = connection
        0b00001001,   # right buttons: Y (bit 0), A (bit 3)
        0b00010000,   # shared: HOME (bit 4)
        0b10000001,   # left: DOWN (bit 0), ZL (bit 7)
        0x23, 0xC1, 0xAB,   # left stick: x = 0x123, y = 0xABC (12-bit packed)
        0x00, 0xF8, 0x7F,   # right stick: x = 0x800, y = 0x7FF
        0x70,         # vibrator
    ])
    imu = b"".join(struct.pack("<6h", *s) for s in IMU)
    return header + imu


def test_report_is_49_bytes_and_id_30():
    assert len(_report()) == 49
    assert p.parse_full_report(_report()).header.report_id == 0x30


def test_timer():
    assert p.parse_full_report(_report()).header.timer == 0x5A


def test_battery_and_connection():
    h = p.parse_full_report(_report()).header
    assert (h.battery_level, h.charging, h.connection) == (8, True, 1)
    low = bytearray(_report())
    low[2] = 0x40  # level 4 (low), not charging
    h = p.parse_full_report(bytes(low)).header
    assert (h.battery_level, h.charging) == (4, False)


def test_buttons():
    h = p.parse_full_report(_report()).header
    assert h.pressed() == {"y", "a", "home", "down", "zl"}
    assert h.buttons == 0b10000001_00010000_00001001


def test_left_stick():
    assert p.parse_full_report(_report()).header.left_stick == (0x123, 0xABC)


def test_right_stick():
    assert p.parse_full_report(_report()).header.right_stick == (0x800, 0x7FF)


def test_vibrator():
    assert p.parse_full_report(_report()).header.vibrator == 0x70


@pytest.mark.parametrize("k", [0, 1, 2])
def test_imu_sample(k):
    r = p.parse_full_report(_report())
    assert r.acc_raw[k].tolist() == list(IMU[k][0:3])
    assert r.gyro_raw[k].tolist() == list(IMU[k][3:6])


def test_nominal_scaling_matches_dekunukem_and_linux():
    cal = p.ImuCalibration()  # coefficients 0x4000 / 0x343B, zero offsets
    # dekuNukem: acc g = raw · 0.000244 (±8 g); Linux: 4096 counts per g.
    assert cal.acc_si(np.array([4096, 0, 0]))[0] == pytest.approx(G)
    assert cal.acc_si(np.array([1, 0, 0]))[0] / G == pytest.approx(0.000244, rel=1e-3)
    # Linux: 14247 per °/s with a precision scale of 1000 → 14.247 counts per °/s.
    dps = cal.gyro_si(np.array([14247, 0, 0]))[0] * 180 / math.pi
    assert dps == pytest.approx(1000.0)
    # dekuNukem: 0.070 °/s per count (LSM6DS3 nominal + 15 %); agrees within 0.3 %.
    assert cal.gyro_si(np.array([1, 0, 0]))[0] * 180 / math.pi == pytest.approx(0.070, rel=3e-3)


def test_calibrated_scaling_follows_linux_formula():
    block = struct.pack("<12h", -110, 62, 185, 16210, 16455, 16302, 14, -21, 9, 13355, 13412, 13301)
    cal = p.ImuCalibration.from_bytes(block)
    assert cal.acc_origin == (-110, 62, 185) and cal.acc_coeff == (16210, 16455, 16302)
    assert cal.gyro_offset == (14, -21, 9) and cal.gyro_coeff == (13355, 13412, 13301)
    raw = np.array([1000, -2000, 3000])
    # accel: g = raw · coeff / (coeff − origin) / 4096 (origin not subtracted from raw)
    want_acc = [1000 * 16210 / (16210 + 110) / 4096, -2000 * 16455 / (16455 - 62) / 4096,
                3000 * 16302 / (16302 - 185) / 4096]
    assert cal.acc_si(raw) == pytest.approx(np.array(want_acc) * G, rel=1e-12)
    # gyro: °/s = (raw − offset) · coeff / (coeff − offset) / 14.247
    want_gyr = [(1000 - 14) * 13355 / (13355 - 14) / 14.247, (-2000 + 21) * 13412 / (13412 + 21) / 14.247,
                (3000 - 9) * 13301 / (13301 - 9) / 14.247]
    assert cal.gyro_si(raw) == pytest.approx(np.radians(want_gyr), rel=1e-12)
    assert cal.to_bytes() == block


def test_right_joycon_mirrors_y_and_z():
    assert p.axis_signs(p.PRODUCT_JOYCON_RIGHT).tolist() == [1, -1, -1]
    assert p.axis_signs(p.PRODUCT_JOYCON_LEFT).tolist() == [1, 1, 1]
    assert p.axis_signs(p.PRODUCT_PRO).tolist() == [1, 1, 1]


def test_subcommand_output_report_layout():
    out = p.subcommand_report(0x13, p.SUB_SPI_READ, p.spi_read_args(0x6020, 24))
    assert out[0] == 0x01 and out[1] == 0x03          # counter & 0xF
    assert out[2:10] == bytes([0x00, 0x01, 0x40, 0x40, 0x00, 0x01, 0x40, 0x40])
    assert out[10] == 0x10
    assert out[11:16] == bytes([0x20, 0x60, 0x00, 0x00, 24])   # u32 LE address, u8 length
    with pytest.raises(ValueError):
        p.spi_read_args(0x6020, 0x1E)


def test_spi_reply_is_checked_against_the_request():
    data = bytes(range(24))
    reply = bytes(13) + bytes([0x90, 0x10]) + bytes([0x20, 0x60, 0, 0, 24]) + data
    reply = bytes([0x21]) + reply[1:]
    parsed = p.parse_reply(reply)
    assert parsed.ok and parsed.subcommand == 0x10
    assert parsed.spi_data(0x6020, 24) == data
    with pytest.raises(DecodeError):
        parsed.spi_data(0x8028, 24)             # echoes another address
    nack = bytearray(reply)
    nack[13] = 0x00
    assert not p.parse_reply(bytes(nack)).ok


def test_short_and_garbled_reports_raise_decode_error():
    with pytest.raises(DecodeError):
        p.parse_full_report(_report()[:30])
    with pytest.raises(DecodeError):
        p.parse_full_report(b"\x3F" + _report()[1:])
    with pytest.raises(DecodeError):
        p.parse_full_report(b"")
    with pytest.raises(DecodeError):
        p.parse_reply(b"\x21\x00")


def test_blank_calibration_is_rejected():
    with pytest.raises(DecodeError):
        p.ImuCalibration.from_bytes(b"\xFF" * 24)   # erased flash: every value −1
    with pytest.raises(DecodeError):
        p.ImuCalibration.from_bytes(b"\x00" * 10)
