"""Nintendo Joy-Con / Pro Controller HID protocol: subcommands, SPI calibration, report 0x30.

Byte layouts follow ``protocols.md`` §5 (dekuNukem's reverse-engineering notes, Linux
``hid-nintendo.c``, SDL's ``SDL_hidapi_switch.c``).  This module is pure bytes ↔ values; the
driver (:mod:`drivers.joycon.driver`) and the simulator (:mod:`simulators.joycon`) both use it.

Scaling to SI follows Linux ``hid-nintendo.c``: accelerometer ``g = raw·coeff/(coeff − origin)
/ 4096`` (origin folded into the divisor, not subtracted), gyroscope ``°/s = (raw − offset)·coeff
/(coeff − offset) / 14.247``.  With the typical coefficients (0x4000, 0x343B) and zero offsets
that is 0.000244 g and 0.0702 °/s per count (±8 g, ±2000 °/s).

Sensor frame (right-handed, as Linux reports it): **X toward the triggers, Y to the left, Z up
out of the buttons/sticks**.  The right Joy-Con's IMU is mounted rotated 180° about X, so its raw
Y and Z are negated (:func:`axis_signs`); the left Joy-Con and the Pro Controller are used as is.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from coach_live.errors import DecodeError

VENDOR_ID = 0x057E
PRODUCT_JOYCON_LEFT, PRODUCT_JOYCON_RIGHT, PRODUCT_PRO, PRODUCT_GRIP = 0x2006, 0x2007, 0x2009, 0x200E
PRODUCT_NAMES: dict[int, str] = {PRODUCT_JOYCON_LEFT: "Joy-Con (L)", PRODUCT_JOYCON_RIGHT: "Joy-Con (R)",
                                 PRODUCT_PRO: "Pro Controller", PRODUCT_GRIP: "Charging Grip"}
PRODUCT_IDS: tuple[int, ...] = tuple(PRODUCT_NAMES)
#: The controllers a user can name (``--product``): the IMU-bearing ones, not the grip.
PRODUCT_CHOICES: dict[str, int] = {"left": PRODUCT_JOYCON_LEFT, "right": PRODUCT_JOYCON_RIGHT,
                                   "pro": PRODUCT_PRO}

OUTPUT_SUBCOMMAND = 0x01          # output report: rumble + subcommand
OUTPUT_USB = 0x80                 # USB-only commands (Pro / Grip): 80 02 handshake, 80 04 no timeout
REPORT_REPLY = 0x21               # input report: standard header + subcommand reply
REPORT_FULL = 0x30                # input report: standard header + 3 IMU samples
NEUTRAL_RUMBLE = bytes.fromhex("0001404000014040")

SUB_DEVICE_INFO, SUB_INPUT_MODE, SUB_SPI_READ = 0x02, 0x03, 0x10
SUB_PLAYER_LIGHTS, SUB_ENABLE_IMU, SUB_IMU_SENSITIVITY, SUB_VIBRATION = 0x30, 0x40, 0x41, 0x48
MODE_FULL, MODE_SIMPLE = 0x30, 0x3F

SPI_IMU_FACTORY = 0x6020          # 24 bytes: 12 × int16 LE
SPI_COLOURS = 0x6050              # 6 bytes: body RGB, buttons RGB
SPI_USER_IMU_MAGIC = 0x8026       # b"\xB2\xA1" when user IMU calibration exists
SPI_IMU_USER = 0x8028             # 24 bytes, same layout as the factory block
USER_MAGIC = b"\xB2\xA1"
SPI_MAX_READ = 0x1D

FULL_REPORT_SIZE = 49
HEADER_SIZE = 13                  # id, timer, battery, 3 buttons, 2 × 3 stick, vibrator
SAMPLES_PER_REPORT = 3
SAMPLE_PERIOD_S = 0.005           # the three samples of a report are 5 ms apart
REPORT_PERIOD_S = SAMPLES_PER_REPORT * SAMPLE_PERIOD_S
TIMER_TICK_S = SAMPLE_PERIOD_S    # assumed: the timer byte advances once per IMU sample

ACC_COUNTS_PER_G = 4096.0         # Linux JC_IMU_ACCEL_RES_PER_G
GYRO_COUNTS_PER_DPS = 14.247      # Linux JC_IMU_GYRO_RES_PER_DPS / JC_IMU_PREC_RANGE_SCALE
STANDARD_GRAVITY = 9.80665

#: Button name → (byte index in the report, bit), after dekuNukem's input-report notes.
BUTTONS: dict[str, tuple[int, int]] = {
    "y": (3, 0), "x": (3, 1), "b": (3, 2), "a": (3, 3), "right_sr": (3, 4), "right_sl": (3, 5),
    "r": (3, 6), "zr": (3, 7),
    "minus": (4, 0), "plus": (4, 1), "r_stick": (4, 2), "l_stick": (4, 3), "home": (4, 4),
    "capture": (4, 5), "charging_grip": (4, 7),
    "down": (5, 0), "up": (5, 1), "right": (5, 2), "left": (5, 3), "left_sr": (5, 4),
    "left_sl": (5, 5), "l": (5, 6), "zl": (5, 7),
}


def axis_signs(product_id: int) -> np.ndarray:
    """Per-axis signs that turn raw counts into the common sensor frame (see module docstring)."""
    if product_id == PRODUCT_JOYCON_RIGHT:
        return np.array([1.0, -1.0, -1.0])
    return np.ones(3)


# --------------------------------------------------------------------------------------------
# Output reports and subcommand replies

def subcommand_report(counter: int, subcommand: int, args: bytes = b"") -> bytes:
    """Output report 0x01: ``01, counter & 0xF, neutral rumble, subcommand, args``."""
    return bytes([OUTPUT_SUBCOMMAND, counter & 0xF]) + NEUTRAL_RUMBLE + bytes([subcommand]) + bytes(args)


def spi_read_args(address: int, length: int) -> bytes:
    """Arguments of subcommand 0x10: ``u32 LE address, u8 length`` (length ≤ 0x1D)."""
    if not 0 < length <= SPI_MAX_READ:
        raise ValueError(f"SPI read length {length} out of range 1..{SPI_MAX_READ}")
    return struct.pack("<IB", address, length)


@dataclass(frozen=True)
class SubcommandReply:
    """An input report 0x21: the subcommand it answers, its ACK byte and its data."""

    header: "StandardHeader"
    ack: int
    subcommand: int
    data: bytes

    @property
    def ok(self) -> bool:
        """Bit 7 of the ACK byte is set for an acknowledged subcommand."""
        return bool(self.ack & 0x80)

    def spi_data(self, address: int, length: int) -> bytes:
        """The data of an SPI read reply, checking that it echoes ``address`` and ``length``."""
        args = spi_read_args(address, length)
        if self.subcommand != SUB_SPI_READ or not self.ok or self.data[:5] != args:
            raise DecodeError(f"SPI read reply does not match request at 0x{address:04x}")
        body = self.data[5:5 + length]
        if len(body) != length:
            raise DecodeError(f"SPI read reply at 0x{address:04x} is short ({len(body)} of {length} bytes)")
        return body


def parse_reply(report: bytes) -> SubcommandReply:
    """Decode an input report 0x21 (raises :class:`DecodeError` if it is not one)."""
    if len(report) < 15 or report[0] != REPORT_REPLY:
        raise DecodeError(f"not a subcommand reply (id 0x{report[0] if report else 0:02x}, {len(report)} bytes)")
    return SubcommandReply(parse_header(report), report[13], report[14], bytes(report[15:]))


# --------------------------------------------------------------------------------------------
# Calibration

@dataclass(frozen=True)
class ImuCalibration:
    """The 24-byte IMU calibration block (12 × int16 LE) from SPI flash 0x6020 or 0x8028."""

    acc_origin: tuple[int, int, int] = (0, 0, 0)
    acc_coeff: tuple[int, int, int] = (0x4000, 0x4000, 0x4000)
    gyro_offset: tuple[int, int, int] = (0, 0, 0)
    gyro_coeff: tuple[int, int, int] = (0x343B, 0x343B, 0x343B)

    @classmethod
    def from_bytes(cls, data: bytes) -> "ImuCalibration":
        if len(data) < 24:
            raise DecodeError(f"IMU calibration block is {len(data)} bytes, expected 24")
        v = struct.unpack_from("<12h", data)
        cal = cls(v[0:3], v[3:6], v[6:9], v[9:12])
        if any(c == o for c, o in zip(cal.acc_coeff + cal.gyro_coeff, cal.acc_origin + cal.gyro_offset)):
            raise DecodeError("IMU calibration has a coefficient equal to its offset (divisor 0); "
                              "the SPI flash is blank or corrupt")
        if 0 in cal.acc_coeff + cal.gyro_coeff:  # every reading would scale to 0 (a divide by 0 here)
            raise DecodeError("IMU calibration has a zero coefficient; the SPI flash is blank or corrupt")
        return cal

    def to_bytes(self) -> bytes:
        return struct.pack("<12h", *self.acc_origin, *self.acc_coeff, *self.gyro_offset, *self.gyro_coeff)

    def acc_counts_per_ms2(self) -> np.ndarray:
        """Raw accelerometer counts per m/s², per axis."""
        c, o = np.asarray(self.acc_coeff, float), np.asarray(self.acc_origin, float)
        return ACC_COUNTS_PER_G * (c - o) / c / STANDARD_GRAVITY

    def gyro_counts_per_rads(self) -> np.ndarray:
        """Raw gyroscope counts per rad/s, per axis (after the offset is subtracted)."""
        c, o = np.asarray(self.gyro_coeff, float), np.asarray(self.gyro_offset, float)
        return GYRO_COUNTS_PER_DPS * (c - o) / c * 180.0 / math.pi

    def acc_si(self, raw: np.ndarray) -> np.ndarray:
        """Raw accelerometer counts (…, 3) → m/s² in the raw axes."""
        return np.asarray(raw, float) / self.acc_counts_per_ms2()

    def gyro_si(self, raw: np.ndarray) -> np.ndarray:
        """Raw gyroscope counts (…, 3) → rad/s in the raw axes."""
        return (np.asarray(raw, float) - np.asarray(self.gyro_offset, float)) / self.gyro_counts_per_rads()


# --------------------------------------------------------------------------------------------
# Input reports

@dataclass(frozen=True)
class StandardHeader:
    """Bytes 0–12, common to input reports 0x21 and 0x30."""

    report_id: int
    timer: int
    battery_level: int            # 0 (empty), 2 (critical), 4 (low), 6 (medium), 8 (full)
    charging: bool
    connection: int               # low nibble of byte 2
    buttons: int                  # bytes 3..5 as a 24-bit little-endian number
    left_stick: tuple[int, int]   # 12-bit raw (horizontal, vertical)
    right_stick: tuple[int, int]
    vibrator: int

    def pressed(self) -> set[str]:
        """Names of the buttons held down (see :data:`BUTTONS`)."""
        return {name for name, (byte, bit) in BUTTONS.items() if self.buttons >> (8 * (byte - 3) + bit) & 1}


def _stick(b: bytes) -> tuple[int, int]:
    return b[0] | (b[1] & 0x0F) << 8, b[1] >> 4 | b[2] << 4


def parse_header(report: bytes) -> StandardHeader:
    if len(report) < HEADER_SIZE:
        raise DecodeError(f"input report is {len(report)} bytes, shorter than its 13-byte header")
    return StandardHeader(
        report_id=report[0], timer=report[1], battery_level=(report[2] >> 4) & 0x0E,
        charging=bool(report[2] & 0x10), connection=report[2] & 0x0F,
        buttons=report[3] | report[4] << 8 | report[5] << 16,
        left_stick=_stick(report[6:9]), right_stick=_stick(report[9:12]), vibrator=report[12])


@dataclass(frozen=True)
class FullReport:
    """An input report 0x30: header plus three IMU samples in raw counts (oldest first)."""

    header: StandardHeader
    acc_raw: np.ndarray           # (3, 3) int: sample × (x, y, z)
    gyro_raw: np.ndarray          # (3, 3) int


_IMU = struct.Struct("<18h")


def parse_full_report(report: bytes) -> FullReport:
    """Decode input report 0x30 (49 bytes); raises :class:`DecodeError` on anything else."""
    if len(report) < FULL_REPORT_SIZE:
        raise DecodeError(f"report 0x30 is {len(report)} bytes, expected {FULL_REPORT_SIZE}")
    if report[0] != REPORT_FULL:
        raise DecodeError(f"expected input report 0x30, got 0x{report[0]:02x}")
    imu = np.array(_IMU.unpack_from(report, HEADER_SIZE), dtype=np.int64).reshape(3, 6)
    return FullReport(parse_header(report), imu[:, 0:3], imu[:, 3:6])


def stick_bytes(x: int, y: int) -> bytes:
    """Pack a 12-bit stick pair the way the controller does."""
    return bytes([x & 0xFF, (x >> 8) & 0x0F | (y & 0x0F) << 4, (y >> 4) & 0xFF])


def header_bytes(report_id: int, timer: int, battery_level: int = 8, charging: bool = False,
                 connection: int = 0x0E, buttons: int = 0, left_stick: tuple[int, int] = (2048, 2048),
                 right_stick: tuple[int, int] = (2048, 2048), vibrator: int = 0x70) -> bytes:
    """The 13-byte standard header (used by the simulator)."""
    battery = (battery_level & 0x0E | int(charging)) << 4 | connection & 0x0F
    return (bytes([report_id, timer & 0xFF, battery]) + (buttons & 0xFFFFFF).to_bytes(3, "little")
            + stick_bytes(*left_stick) + stick_bytes(*right_stick) + bytes([vibrator]))


def imu_bytes(acc_raw: np.ndarray, gyro_raw: np.ndarray) -> bytes:
    """Three samples of (acc xyz, gyro xyz) int16 LE; counts are clipped to the int16 range."""
    imu = np.concatenate([np.asarray(acc_raw), np.asarray(gyro_raw)], axis=1)
    imu = np.clip(np.rint(imu), -32768, 32767).astype("<i2")
    return imu.tobytes()
