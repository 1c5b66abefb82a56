"""A simulated DualSense on USB: calibration feature report 0x05 and input reports 0x01 at 250 Hz.

The IMU signals come from a real recording, turned into raw counts through the calibration —
the inverse of the scaling in :mod:`drivers.dualsense.protocol`.  The default calibration has
non-zero biases and asymmetric ranges, so a host that ignores or misreads it gets visibly wrong
values.  Like the real controller on USB, it streams from the moment it is opened; the sensor
timestamp advances 12 000 counts (4 ms at 1/3 µs) per report and the sequence byte by one.
"""

from __future__ import annotations

import numpy as np

from drivers.dualsense import protocol as p
from simulators.joycon.hidsim import SimulatedHidDevice
from simulators.joycon.recording import ImuRecording

CALIBRATION = p.Calibration(gyro_bias=(3, -5, 2), gyro_plus=(8840, 8790, 8815),
                            gyro_minus=(-8760, -8805, -8790), gyro_speed_plus=540, gyro_speed_minus=540,
                            acc_plus=(8250, 8140, 8305), acc_minus=(-8110, -8230, -8080))
#: First sensor timestamp (arbitrary, close to the u32 wrap so that unwrapping gets exercised).
FIRST_TIMESTAMP = 0xFFFF_0000


class SimulatedDualSense(SimulatedHidDevice):
    """A DualSense replaying ``recording``; sticks, buttons, touch and battery are attributes."""

    name = "simulated DualSense"

    def __init__(self, recording: ImuRecording, calibration: p.Calibration = CALIBRATION,
                 realtime: bool = True, loop: bool = False, serial: str = "SIM-DS-0001") -> None:
        super().__init__(p.REPORT_PERIOD_S, realtime=realtime)
        self.recording = recording
        self.calibration = calibration
        self.loop = loop
        self.serial = serial
        self.sticks = (128, 128, 128, 128)
        self.triggers = (0, 0)
        self.buttons = 0x08                   # d-pad released
        self.touch = (p.TouchPoint(False, 0, 0, 0), p.TouchPoint(False, 1, 0, 0))
        self.status = 0x08                    # discharging, battery_data 8 (85 %)
        self.start_streaming()

    def replug(self) -> None:
        super().replug()
        self.start_streaming()

    def raw_sample(self, k: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Raw (gyro, acc) counts of report ``k`` (None after the end of the recording)."""
        t = k * p.REPORT_PERIOD_S
        if not self.loop and t > self.recording.duration:
            return None
        acc, gyr = self.recording.at(np.array([t]), loop=self.loop)
        cal = self.calibration
        return gyr[0] * cal.gyro_counts_per_rads(), acc[0] * cal.acc_counts_per_ms2() + cal.acc_bias()

    def _make_report(self, k: int) -> bytes | None:
        raw = self.raw_sample(k)
        if raw is None:
            return None
        imu = np.clip(np.rint(np.concatenate(raw)), -32768, 32767).astype("<i2").tobytes()
        ts = (FIRST_TIMESTAMP + k * round(p.REPORT_PERIOD_S * p.TIMESTAMP_UNITS_PER_S)) & 0xFFFFFFFF
        report = bytearray(p.USB_INPUT_SIZE)
        report[0] = p.REPORT_USB_INPUT
        report[1:5] = bytes(self.sticks)
        report[5:7] = bytes(self.triggers)
        report[7] = k & 0xFF
        report[8:12] = (self.buttons & 0xFFFFFFFF).to_bytes(4, "little")
        report[16:28] = imu
        report[28:32] = ts.to_bytes(4, "little")
        report[33:41] = p.touch_bytes(self.touch[0]) + p.touch_bytes(self.touch[1])
        report[53] = self.status
        return bytes(report)

    def _on_get_feature(self, report_id: int, size: int) -> bytes:
        if report_id == p.FEATURE_CALIBRATION:
            return self.calibration.to_feature()
        if report_id == 0x09:  # pairing info: report id, MAC (LE), padding
            return bytes([0x09]) + bytes.fromhex("0a0b0c0d0e0f") + bytes(13)
        return super()._on_get_feature(report_id, size)
