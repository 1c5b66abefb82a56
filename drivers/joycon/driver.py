"""Joy-Con / Pro Controller driver: handshake, calibration, and IMU samples in SI units.

:class:`JoyConSession` speaks the protocol over any :class:`~drivers.hid_transport.HidTransport`
(a real device, the in-process simulator, or the simulator over TCP): it reads the colours and the
IMU calibration from SPI flash (user block at 0x8028 when the magic ``B2 A1`` is at 0x8026, else
the factory block at 0x6020), enables the IMU (subcommand 0x40), selects the full input mode 0x30,
and turns every 0x30 report into three :class:`~coach_live.model.ImuSample` s (5 ms apart).

Device time comes from the report's timer byte, unwrapped (``TIMER_TICK_S`` per tick); a jump of
more than one report's worth of ticks counts the missing reports in ``stats.lost``.  Short or
garbled reports count in ``stats.malformed`` and are dropped.  ``capture_ns`` is
``time.monotonic_ns()`` right after the HID read that returned the report (before parsing); the
three samples of one report share it.
"""

from __future__ import annotations

import time
from typing import Callable

from coach_live.errors import DecodeError, DeviceError
from coach_live.model import ImuSample
from drivers.base import Driver, DriverStats
from drivers.hid_imu import HidImuDriver, SampleConsumer, read_reports
from drivers.hid_transport import HidTransport

from . import protocol as p


class JoyConSession:
    """One Joy-Con or Pro Controller on an open transport."""

    #: Controller type byte of the device-info reply (subcommand 0x02) → product id.
    DEVICE_TYPES = {1: p.PRODUCT_JOYCON_LEFT, 2: p.PRODUCT_JOYCON_RIGHT, 3: p.PRODUCT_PRO}
    #: Most reports handled per :meth:`read_samples` call, so a fast source cannot starve the caller.
    MAX_REPORTS_PER_READ = 64

    def __init__(self, transport: HidTransport, stats: DriverStats | None = None,
                 product_id: int | None = None, sensor_id: str = "joycon",
                 usb: bool = False, reply_timeout_s: float = 1.0) -> None:
        self.transport = transport
        self.stats = stats or DriverStats()
        self.product_id = product_id
        self.sensor_id = sensor_id
        self.usb = usb
        self.reply_timeout_s = reply_timeout_s
        self.calibration = p.ImuCalibration()
        self.calibration_source = "none"
        self.colours: tuple[tuple[int, int, int], tuple[int, int, int]] | None = None
        self.last_header: p.StandardHeader | None = None
        self.last_report: p.FullReport | None = None
        self._signs = p.axis_signs(product_id or 0)
        self._counter = 0
        self._ticks: int | None = None
        self._last_timer = 0

    # -- handshake ----------------------------------------------------------------------------
    def setup(self) -> None:
        """Identify the controller, read calibration, enable the IMU, select input mode 0x30.

        When no product id was given (e.g. a device behind a TCP transport) it is taken from the
        device-info reply; it matters because the right Joy-Con's axes are mirrored.
        """
        if self.usb:  # Pro / Charging Grip over USB: handshake, then force USB (no BT timeout)
            for cmd in (b"\x80\x02", b"\x80\x03", b"\x80\x02", b"\x80\x04"):
                self.transport.write(cmd)
        info = self.subcommand(p.SUB_DEVICE_INFO).data
        if self.product_id is None:
            if len(info) < 3 or info[2] not in self.DEVICE_TYPES:
                raise DeviceError("controller reports an unknown type in its device info; pass "
                                  "the product explicitly (--product left|right|pro)")
            self.product_id = self.DEVICE_TYPES[info[2]]
        self._signs = p.axis_signs(self.product_id)
        colours = self.spi_read(p.SPI_COLOURS, 6)
        self.colours = (tuple(colours[:3]), tuple(colours[3:]))
        try:
            if self.spi_read(p.SPI_USER_IMU_MAGIC, 2) == p.USER_MAGIC:
                self.calibration = p.ImuCalibration.from_bytes(self.spi_read(p.SPI_IMU_USER, 24))
                self.calibration_source = "user"
            else:
                self.calibration = p.ImuCalibration.from_bytes(self.spi_read(p.SPI_IMU_FACTORY, 24))
                self.calibration_source = "factory"
        except DecodeError as exc:
            raise DeviceError(f"{p.PRODUCT_NAMES.get(self.product_id, 'controller')} has unusable "
                              f"IMU calibration ({exc}); recalibrate it on a Switch") from exc
        self.subcommand(p.SUB_ENABLE_IMU, b"\x01")
        self.subcommand(p.SUB_INPUT_MODE, bytes([p.MODE_FULL]))

    def subcommand(self, subcommand: int, args: bytes = b"") -> p.SubcommandReply:
        """Send a subcommand and wait for its 0x21 reply (other reports meanwhile are skipped)."""
        self.transport.write(p.subcommand_report(self._counter, subcommand, args))
        self._counter = (self._counter + 1) & 0xF
        deadline = time.monotonic() + self.reply_timeout_s
        while (left := deadline - time.monotonic()) > 0:
            report = self.transport.read(64, max(1, int(left * 1000)))
            if not report or report[0] != p.REPORT_REPLY:
                continue
            try:
                reply = p.parse_reply(report)
            except DecodeError:
                self.stats.malformed += 1
                continue
            if reply.subcommand == subcommand:
                if not reply.ok:
                    raise DeviceError(f"controller refused subcommand 0x{subcommand:02x} (NACK "
                                      f"0x{reply.ack:02x}); reconnect it and try again")
                return reply
        raise DeviceError(f"controller did not answer subcommand 0x{subcommand:02x} within "
                          f"{self.reply_timeout_s:.1f} s; re-pair it or check the connection")

    def spi_read(self, address: int, length: int) -> bytes:
        """Read ``length`` bytes of SPI flash at ``address`` (subcommand 0x10)."""
        reply = self.subcommand(p.SUB_SPI_READ, p.spi_read_args(address, length))
        try:
            return reply.spi_data(address, length)
        except DecodeError as exc:
            raise DeviceError(f"{exc}; reconnect the controller") from exc

    # -- streaming ----------------------------------------------------------------------------
    def read_samples(self, timeout_s: float) -> list[ImuSample]:
        """Samples from the reports available now, waiting at most ``timeout_s`` for the first
        (subcommand replies that arrive meanwhile carry none)."""
        return read_reports(self.transport, 64, timeout_s, self.MAX_REPORTS_PER_READ, self.stats,
                            lambda report, read_ns: [] if report[0] == p.REPORT_REPLY
                            else self.samples_from(p.parse_full_report(report), read_ns))

    def samples_from(self, report: p.FullReport, capture_ns: int) -> list[ImuSample]:
        """The three samples of one decoded 0x30 report, scaled to SI in the common frame."""
        timer = report.header.timer
        if self._ticks is None:
            self._ticks = p.SAMPLES_PER_REPORT - 1
        else:
            delta = (timer - self._last_timer) & 0xFF
            expected = p.SAMPLES_PER_REPORT
            if delta > expected:
                self.stats.lost += round(delta / expected) - 1
            self._ticks += delta
        self._last_timer = timer
        self.last_header, self.last_report = report.header, report
        acc = self.calibration.acc_si(report.acc_raw) * self._signs
        gyr = self.calibration.gyro_si(report.gyro_raw) * self._signs
        n = p.SAMPLES_PER_REPORT
        return [ImuSample(sensor_id=self.sensor_id,
                          time_s=(self._ticks - (n - 1 - k)) * p.TIMER_TICK_S,
                          capture_ns=capture_ns, acc=acc[k].copy(), gyr=gyr[k].copy(),
                          counter=self._ticks - (n - 1 - k))
                for k in range(n)]


class JoyConDriver(HidImuDriver, Driver):
    """A Joy-Con or Pro Controller as a driver: reconnects when unplugged, counts bad reports.

    ``open_transport`` opens the device (see :func:`drivers.joycon.open_transport`);
    ``consumer`` turns :class:`ImuSample` s into frames (the inertial body model).
    """

    name = "joycon"
    source_kind = "inertial"

    def __init__(self, open_transport: Callable[[], HidTransport], product_id: int | None = None,
                 sensor_id: str = "joycon", consumer: SampleConsumer | None = None,
                 usb: bool = False) -> None:
        Driver.__init__(self)
        self.product_id = product_id

        def make_session(transport: HidTransport, stats: DriverStats) -> JoyConSession:
            return JoyConSession(transport, stats, product_id=product_id, sensor_id=sensor_id, usb=usb)

        self._init_hid(open_transport, make_session, consumer)

