"""DualSense driver: calibration from feature report 0x05, one IMU sample per USB report 0x01.

Device time is the report's sensor timestamp (u32, 1/3 µs), unwrapped across its 2³² wrap
(about 24 minutes); gaps in the report sequence byte count as ``stats.lost``; short or garbled
reports count as ``stats.malformed`` and are dropped.  ``capture_ns`` is ``time.monotonic_ns()``
right after the HID read that returned the report (before parsing).
"""

from __future__ import annotations

from typing import Callable

from coach_live.errors import DecodeError, DeviceError
from coach_live.model import ImuSample
from drivers.base import Driver, DriverStats
from drivers.hid_imu import HidImuDriver, SampleConsumer, read_reports
from drivers.hid_transport import HidTransport

from . import protocol as p


class DualSenseSession:
    """One DualSense on an open transport."""

    MAX_REPORTS_PER_READ = 128

    def __init__(self, transport: HidTransport, stats: DriverStats | None = None,
                 sensor_id: str = "dualsense") -> None:
        self.transport = transport
        self.stats = stats or DriverStats()
        self.sensor_id = sensor_id
        self.calibration: p.Calibration | None = None
        self.last_report: p.InputReport | None = None
        self._ticks: int | None = None
        self._last_ts = 0
        self._last_seq: int | None = None

    def setup(self) -> None:
        """Read the IMU calibration (feature 0x05); on USB the controller already streams 0x01."""
        data = self.transport.get_feature_report(p.FEATURE_CALIBRATION, p.CALIBRATION_SIZE)
        try:
            self.calibration = p.Calibration.from_feature(data)
        except DecodeError as exc:
            raise DeviceError(f"DualSense calibration unusable ({exc}); reconnect the controller") from exc

    def read_samples(self, timeout_s: float) -> list[ImuSample]:
        """Samples from the reports available now, waiting at most ``timeout_s`` for the first."""
        return read_reports(self.transport, p.USB_INPUT_SIZE, timeout_s, self.MAX_REPORTS_PER_READ, self.stats,
                            lambda report, read_ns: [self.sample_from(p.parse_input_report(report), read_ns)])

    def sample_from(self, report: p.InputReport, capture_ns: int) -> ImuSample:
        """One decoded report as an SI sample in the DualSense frame (see the protocol module)."""
        if self._ticks is None:
            self._ticks = 0
        else:
            self._ticks += (report.timestamp - self._last_ts) & 0xFFFFFFFF
        self._last_ts = report.timestamp
        if self._last_seq is not None:
            self.stats.lost += max(0, ((report.seq - self._last_seq) & 0xFF) - 1)
        self._last_seq = report.seq
        self.last_report = report
        cal = self.calibration
        return ImuSample(sensor_id=self.sensor_id, time_s=self._ticks / p.TIMESTAMP_UNITS_PER_S,
                         capture_ns=capture_ns, acc=cal.acc_si(report.acc_raw),
                         gyr=cal.gyro_si(report.gyro_raw), counter=report.seq)


class DualSenseDriver(HidImuDriver, Driver):
    """A DualSense as a driver: reconnects when unplugged, counts bad reports."""

    name = "dualsense"
    source_kind = "inertial"

    def __init__(self, open_transport: Callable[[], HidTransport], sensor_id: str = "dualsense",
                 consumer: SampleConsumer | None = None) -> None:
        Driver.__init__(self)

        def make_session(transport: HidTransport, stats: DriverStats) -> DualSenseSession:
            return DualSenseSession(transport, stats, sensor_id=sensor_id)

        self._init_hid(open_transport, make_session, consumer)
