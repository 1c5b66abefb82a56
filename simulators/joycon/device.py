"""A simulated Joy-Con / Pro Controller: SPI flash with calibration, subcommands, reports 0x30.

The device answers the subcommands a host sends (0x02 device info, 0x03 input mode, 0x10 SPI
read, 0x30 player lights, 0x40 IMU enable, 0x41 sensitivity, 0x48 vibration; anything else is
acknowledged without data) with 0x21 replies, and once the host selects mode 0x30 it streams full
reports every 15 ms, each with three IMU samples 5 ms apart (200 Hz), taken from a real IMU
recording and turned into raw counts through its calibration — the inverse of the scaling in
:mod:`drivers.joycon.protocol`, including the right Joy-Con's negated Y and Z axes.

The default calibration is deliberately not the nominal one (non-zero offsets, coefficients off
0x4000/0x343B), so a host that ignores calibration reads visibly wrong values.
"""

from __future__ import annotations

import numpy as np

from drivers.joycon import protocol as p

from .hidsim import SimulatedHidDevice
from .recording import ImuRecording

#: Factory calibration of the simulated controller (SPI 0x6020).
FACTORY_CALIBRATION = p.ImuCalibration(acc_origin=(-110, 62, 185), acc_coeff=(16210, 16455, 16302),
                                       gyro_offset=(14, -21, 9), gyro_coeff=(13355, 13412, 13301))
#: Body and button colours (SPI 0x6050).
COLOURS = bytes([0x1E, 0xDC, 0x00, 0x1E, 0x0A, 0x0A])


class SimulatedJoyCon(SimulatedHidDevice):
    """A Joy-Con (default: right) or Pro Controller replaying ``recording``.

    ``user_calibration`` adds a user IMU block (with the ``B2 A1`` magic at 0x8026), which a
    correct host must prefer to the factory block.  Stick, button and battery state are plain
    attributes a test may change.
    """

    def __init__(self, recording: ImuRecording, product_id: int = p.PRODUCT_JOYCON_RIGHT,
                 calibration: p.ImuCalibration = FACTORY_CALIBRATION,
                 user_calibration: p.ImuCalibration | None = None, realtime: bool = True,
                 loop: bool = False, serial: str = "SIM-JC-0001") -> None:
        super().__init__(p.REPORT_PERIOD_S, realtime=realtime)
        self.name = f"simulated {p.PRODUCT_NAMES.get(product_id, 'controller')}"
        self.recording = recording
        self.product_id = product_id
        self.serial = serial
        self.loop = loop
        self.flash = bytearray(b"\xFF" * 0x10000)
        self.flash[p.SPI_IMU_FACTORY:p.SPI_IMU_FACTORY + 24] = calibration.to_bytes()
        self.flash[p.SPI_COLOURS:p.SPI_COLOURS + 6] = COLOURS
        self.active_calibration = calibration
        if user_calibration is not None:
            self.flash[p.SPI_USER_IMU_MAGIC:p.SPI_USER_IMU_MAGIC + 2] = p.USER_MAGIC
            self.flash[p.SPI_IMU_USER:p.SPI_IMU_USER + 24] = user_calibration.to_bytes()
            self.active_calibration = user_calibration
        self.buttons = 0
        self.left_stick = (2048, 2048)
        self.right_stick = (2048, 2048)
        self.battery_level = 8
        self.charging = False
        self.subcommands: list[tuple[int, bytes]] = []
        self._reset()

    def _reset(self) -> None:
        super()._reset()
        self.imu_enabled = False
        self.mode = p.MODE_SIMPLE
        self._idle_timer = 0

    # -- reports ------------------------------------------------------------------------------
    def _header(self, report_id: int, timer: int) -> bytes:
        return p.header_bytes(report_id, timer, battery_level=self.battery_level, charging=self.charging,
                              connection=0x0E if self.product_id != p.PRODUCT_PRO else 0x00,
                              buttons=self.buttons, left_stick=self.left_stick,
                              right_stick=self.right_stick)

    def raw_samples(self, k: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Raw (acc, gyro) counts, (3, 3) each, of streamed report ``k`` (None after the end)."""
        t = (p.SAMPLES_PER_REPORT * k + np.arange(p.SAMPLES_PER_REPORT)) * p.SAMPLE_PERIOD_S
        if not self.loop and t[-1] > self.recording.duration:
            return None
        acc, gyr = self.recording.at(t, loop=self.loop)
        signs = p.axis_signs(self.product_id)
        cal = self.active_calibration
        acc_raw = acc * signs * cal.acc_counts_per_ms2()
        gyr_raw = gyr * signs * cal.gyro_counts_per_rads() + np.asarray(cal.gyro_offset, float)
        return acc_raw, gyr_raw

    def _make_report(self, k: int) -> bytes | None:
        if self.mode != p.MODE_FULL:
            return None
        raw = self.raw_samples(k)
        if raw is None:
            return None
        acc_raw, gyr_raw = raw if self.imu_enabled else (np.zeros((3, 3)), np.zeros((3, 3)))
        timer = p.SAMPLES_PER_REPORT * k + p.SAMPLES_PER_REPORT - 1
        return self._header(p.REPORT_FULL, timer) + p.imu_bytes(acc_raw, gyr_raw)

    # -- host requests ------------------------------------------------------------------------
    def _on_output(self, data: bytes) -> None:
        if data[:1] == bytes([p.OUTPUT_USB]) and len(data) >= 2:
            self._reply(bytes([0x81, data[1]]) + bytes(62))
            return
        if data[:1] != bytes([p.OUTPUT_SUBCOMMAND]) or len(data) < 11:
            return  # rumble-only (0x10) or unknown output: no reply, as on the real device
        sub, args = data[10], bytes(data[11:])
        self.subcommands.append((sub, args))
        ack, body = 0x80, b""
        if sub == p.SUB_SPI_READ and len(args) >= 5:
            address, length = int.from_bytes(args[0:4], "little"), args[4]
            if length > p.SPI_MAX_READ or address + length > len(self.flash):
                ack = 0x00  # NACK
            else:
                ack, body = 0x90, args[:5] + bytes(self.flash[address:address + length])
        elif sub == p.SUB_DEVICE_INFO:
            ack, body = 0x82, bytes([0x04, 0x33, {p.PRODUCT_JOYCON_LEFT: 1, p.PRODUCT_JOYCON_RIGHT: 2}
                                     .get(self.product_id, 3), 0x02]) + bytes(6) + b"\x01\x01"
        elif sub == p.SUB_INPUT_MODE and args:
            self.mode = args[0]
            if self.mode == p.MODE_FULL:
                self.start_streaming()
        elif sub == p.SUB_ENABLE_IMU and args:
            self.imu_enabled = args[0] != 0
        self._idle_timer = (self._idle_timer + 1) & 0xFF
        reply = self._header(p.REPORT_REPLY, self._idle_timer) + bytes([ack, sub]) + body
        self._reply(reply.ljust(p.FULL_REPORT_SIZE, b"\x00"))
