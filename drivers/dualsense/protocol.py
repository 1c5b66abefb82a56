"""Sony DualSense HID protocol (USB): input report 0x01 and the calibration feature report 0x05.

Byte layouts follow ``protocols.md`` §6 (Linux ``hid-playstation.c``, SDL ``SDL_hidapi_ps5.c``);
offsets below count the report id at index 0, as hidapi returns it.

Scaling (current Linux kernel):
- gyro ``°/s = raw·(speed+ + speed−) / (|plus − bias| + |minus − bias|)`` per axis; the bias
  sets the sensitivity only and is **not** subtracted from raw;
- accel ``bias = plus − (plus − minus)/2``, ``g = (raw − bias)·2 / (plus − minus)``.

Sensor frame (right-handed, as Linux and SDL report it, no axis flips): **X to the right, Y up
out of the touchpad face, Z toward the player**; gyro x, y, z are pitch, yaw, roll rates.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from coach_live.errors import DecodeError

VENDOR_ID = 0x054C
PRODUCT_DUALSENSE, PRODUCT_DUALSENSE_EDGE = 0x0CE6, 0x0DF2
PRODUCT_IDS: tuple[int, ...] = (PRODUCT_DUALSENSE, PRODUCT_DUALSENSE_EDGE)

REPORT_USB_INPUT = 0x01
USB_INPUT_SIZE = 64
FEATURE_CALIBRATION = 0x05
CALIBRATION_SIZE = 41
REPORT_PERIOD_S = 0.004           # USB reports at 250 Hz
TIMESTAMP_UNITS_PER_S = 3_000_000  # sensor timestamp counts 1/3 µs
STANDARD_GRAVITY = 9.80665

#: Bits of buttons[0] (high nibble), buttons[1] and buttons[2] (report bytes 8, 9, 10).
BUTTONS: dict[str, tuple[int, int]] = {
    "square": (8, 4), "cross": (8, 5), "circle": (8, 6), "triangle": (8, 7),
    "l1": (9, 0), "r1": (9, 1), "l2": (9, 2), "r2": (9, 3), "create": (9, 4), "options": (9, 5),
    "l3": (9, 6), "r3": (9, 7), "ps": (10, 0), "touchpad": (10, 1), "mute": (10, 2),
}
#: D-pad hat values of the low nibble of byte 8 (8 = released).
DPAD = ("n", "ne", "e", "se", "s", "sw", "w", "nw")


@dataclass(frozen=True)
class Calibration:
    """The IMU calibration of feature report 0x05 (int16 values)."""

    gyro_bias: tuple[int, int, int]          # pitch, yaw, roll
    gyro_plus: tuple[int, int, int]
    gyro_minus: tuple[int, int, int]
    gyro_speed_plus: int
    gyro_speed_minus: int
    acc_plus: tuple[int, int, int]
    acc_minus: tuple[int, int, int]

    @classmethod
    def from_feature(cls, data: bytes) -> "Calibration":
        """Decode feature report 0x05 (41 bytes, report id at 0)."""
        if len(data) < 1 + 2 * 17 or data[0] != FEATURE_CALIBRATION:
            raise DecodeError(f"calibration feature report is {len(data)} bytes with id "
                              f"0x{data[0] if data else 0:02x}; expected 0x05 of {CALIBRATION_SIZE} bytes")
        v = struct.unpack_from("<17h", data, 1)
        cal = cls(gyro_bias=v[0:3], gyro_plus=(v[3], v[5], v[7]), gyro_minus=(v[4], v[6], v[8]),
                  gyro_speed_plus=v[9], gyro_speed_minus=v[10],
                  acc_plus=(v[11], v[13], v[15]), acc_minus=(v[12], v[14], v[16]))
        if np.any(cal._gyro_span() == 0) or np.any(np.asarray(cal.acc_plus) == np.asarray(cal.acc_minus)):
            raise DecodeError("DualSense calibration has a zero range (plus equals minus); the "
                              "controller's calibration data is blank or corrupt")
        return cal

    def to_feature(self) -> bytes:
        """Encode as feature report 0x05 (used by the simulator)."""
        gp, gm, ap, am = self.gyro_plus, self.gyro_minus, self.acc_plus, self.acc_minus
        body = struct.pack("<17h", *self.gyro_bias, gp[0], gm[0], gp[1], gm[1], gp[2], gm[2],
                           self.gyro_speed_plus, self.gyro_speed_minus,
                           ap[0], am[0], ap[1], am[1], ap[2], am[2])
        return (bytes([FEATURE_CALIBRATION]) + body).ljust(CALIBRATION_SIZE, b"\x00")

    def _gyro_span(self) -> np.ndarray:
        b = np.asarray(self.gyro_bias, float)
        return np.abs(np.asarray(self.gyro_plus, float) - b) + np.abs(np.asarray(self.gyro_minus, float) - b)

    def gyro_counts_per_rads(self) -> np.ndarray:
        """Raw gyro counts per rad/s, per axis."""
        dps_per_count = (self.gyro_speed_plus + self.gyro_speed_minus) / self._gyro_span()
        return 180.0 / math.pi / dps_per_count

    def acc_bias(self) -> np.ndarray:
        p, m = np.asarray(self.acc_plus, float), np.asarray(self.acc_minus, float)
        return p - (p - m) / 2.0

    def acc_counts_per_ms2(self) -> np.ndarray:
        """Raw accelerometer counts per m/s², per axis (after the bias is removed)."""
        p, m = np.asarray(self.acc_plus, float), np.asarray(self.acc_minus, float)
        return (p - m) / 2.0 / STANDARD_GRAVITY

    def gyro_si(self, raw: np.ndarray) -> np.ndarray:
        return np.asarray(raw, float) / self.gyro_counts_per_rads()

    def acc_si(self, raw: np.ndarray) -> np.ndarray:
        return (np.asarray(raw, float) - self.acc_bias()) / self.acc_counts_per_ms2()


@dataclass(frozen=True)
class TouchPoint:
    active: bool
    contact_id: int
    x: int                        # 0..1919
    y: int                        # 0..1079


@dataclass(frozen=True)
class InputReport:
    """A decoded USB input report 0x01 (raw counts; scale with :class:`Calibration`)."""

    sticks: tuple[int, int, int, int]         # LX, LY, RX, RY (0..255, 128 centred)
    triggers: tuple[int, int]                 # L2, R2 (0..255)
    seq: int
    buttons: int                              # bytes 8..11 as a little-endian u32
    gyro_raw: np.ndarray                      # (3,) pitch, yaw, roll
    acc_raw: np.ndarray                       # (3,)
    timestamp: int                            # u32, 1/3 µs
    touch: tuple[TouchPoint, TouchPoint]
    battery_data: int                         # low nibble of byte 53
    charging_status: int                      # high nibble: 0 discharging, 1 charging, 2 full

    @property
    def dpad(self) -> str | None:
        hat = self.buttons & 0x0F
        return DPAD[hat] if hat < 8 else None

    def pressed(self) -> set[str]:
        return {name for name, (byte, bit) in BUTTONS.items() if self.buttons >> (8 * (byte - 8) + bit) & 1}

    @property
    def battery_percent(self) -> int:
        """Battery capacity as Linux computes it (100 when full)."""
        return 100 if self.charging_status == 2 else min(self.battery_data * 10 + 5, 100)


def _touch(b: bytes) -> TouchPoint:
    return TouchPoint(active=not b[0] & 0x80, contact_id=b[0] & 0x7F,
                      x=b[1] | (b[2] & 0x0F) << 8, y=b[2] >> 4 | b[3] << 4)


def touch_bytes(point: TouchPoint) -> bytes:
    """Encode one touch point (4 bytes)."""
    return bytes([(0 if point.active else 0x80) | point.contact_id & 0x7F, point.x & 0xFF,
                  (point.x >> 8) & 0x0F | (point.y & 0x0F) << 4, (point.y >> 4) & 0xFF])


def parse_input_report(report: bytes) -> InputReport:
    """Decode a USB input report 0x01 (64 bytes); raises :class:`DecodeError` otherwise."""
    if len(report) < USB_INPUT_SIZE:
        raise DecodeError(f"DualSense input report is {len(report)} bytes, expected {USB_INPUT_SIZE}")
    if report[0] != REPORT_USB_INPUT:
        raise DecodeError(f"expected DualSense USB input report 0x01, got 0x{report[0]:02x}")
    imu = np.array(struct.unpack_from("<6h", report, 16), dtype=np.int64)
    return InputReport(
        sticks=tuple(report[1:5]), triggers=(report[5], report[6]), seq=report[7],
        buttons=int.from_bytes(report[8:12], "little"), gyro_raw=imu[0:3], acc_raw=imu[3:6],
        timestamp=int.from_bytes(report[28:32], "little"),
        touch=(_touch(report[33:37]), _touch(report[37:41])),
        battery_data=report[53] & 0x0F, charging_status=report[53] >> 4)
