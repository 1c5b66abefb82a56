"""What the HID IMU drivers (Joy-Con, DualSense) share on top of the transport.

:class:`HidImuDriver` (reconnection and statistics around a protocol session), :class:`SuitFrames`
(one controller's samples → frames through a suit's body model) and the command-line options and
loop (:func:`add_imu_driver_arguments`, :func:`imu_sensor_id`, :func:`run_imu_cli`,
:func:`run_imu_driver`).
"""

from __future__ import annotations

import sys
import threading
import time
from typing import TYPE_CHECKING, Callable, Protocol, TextIO

from coach_live.errors import ConfigError, DecodeError, DeviceError
from coach_live.inertial.samples import check_sample
from coach_live.model import Frame, ImuSample
from drivers.hid_socket import check_loopback, parse_tcp_endpoint
from drivers.hid_transport import HidTransport
from drivers.publish import add_publisher_arguments, open_frames_publisher, open_with_publisher, publish_frames

if TYPE_CHECKING:
    import argparse

    from coach_live.runtime.bus import Publisher
    from drivers.base import DriverStats

#: Turns a batch of IMU samples into joint-centre frames (in production :class:`SuitFrames`).
SampleConsumer = Callable[[list[ImuSample]], list[Frame]]


class ImuSession(Protocol):
    """One open device: handshake done in :meth:`setup`, then samples from :meth:`read_samples`."""

    def setup(self) -> None: ...

    def read_samples(self, timeout_s: float) -> "list[ImuSample]": ...


def read_reports(transport: HidTransport, size: int, timeout_s: float, max_reports: int,
                 stats: "DriverStats", samples_of: "Callable[[bytes, int], list[ImuSample]]") -> "list[ImuSample]":
    """The samples of the input reports available now (at most ``max_reports``), waiting at most
    ``timeout_s`` for the first: the read loop every HID IMU session shares.

    ``samples_of(report, read_ns)`` decodes one report (``read_ns``: ``time.monotonic_ns()`` as
    soon as it was read, before any parsing: the capture time); a report it rejects with
    :class:`~coach_live.errors.DecodeError` is counted in ``stats.malformed`` and skipped, and so
    is each sample :func:`~coach_live.inertial.samples.check_sample` refuses (a non-finite signal).
    """
    out: list[ImuSample] = []
    wait_ms = max(0, int(timeout_s * 1000))
    for _ in range(max_reports):
        report = transport.read(size, wait_ms)
        read_ns = time.monotonic_ns()
        if not report:
            break
        wait_ms = 0
        try:
            samples = samples_of(report, read_ns)
        except DecodeError:
            stats.malformed += 1
            continue
        for sample in samples:
            try:
                out.append(check_sample(sample))
            except DecodeError:
                stats.malformed += 1
    return out


class HidImuDriver:
    """Mixin for :class:`drivers.base.Driver` subclasses that read one IMU over a HID transport.

    ``open_transport()`` opens (or reopens) the device; ``make_session(transport, stats)`` wraps
    it in the protocol session.  When the device fails (unplugged, stopped answering) the error is
    counted in ``stats`` and reopening is tried every ``reconnect_period_s``; a successful reopen
    counts one ``reconnect``.  Samples go to ``consumer`` (in production the inertial body model,
    which turns sensor readings into joint-centre frames); without one, no frames are produced
    and :meth:`read_samples` is the way to get the readings.
    """

    reconnect_period_s = 0.5

    def _init_hid(self, open_transport: Callable[[], HidTransport],
                  make_session: "Callable[[HidTransport, DriverStats], ImuSession]",
                  consumer: "SampleConsumer | None" = None) -> None:
        self._open_transport = open_transport
        self._make_session = make_session
        self.consumer = consumer
        self.transport: HidTransport | None = None
        self.session: ImuSession | None = None
        self.samples = 0
        self._next_attempt = 0.0
        self._connected_once = False
        self._closed = False
        self._connect()

    def _connect(self) -> bool:
        """Open and set up the device; on failure count the error and return False."""
        self._next_attempt = time.monotonic() + self.reconnect_period_s
        transport = None
        try:
            transport = self._open_transport()
            session = self._make_session(transport, self.stats)
            session.setup()
        except DeviceError as exc:
            if transport is not None:
                _close_quietly(transport)
            if not self._connected_once:
                raise
            self.note_error(str(exc))
            return False
        if self._connected_once:
            self.stats.reconnects += 1
        self._connected_once = True
        self.transport, self.session = transport, session
        return True

    def read_samples(self, timeout_s: float = 0.1) -> "list[ImuSample]":
        """IMU samples (:class:`~coach_live.model.ImuSample`) received within ``timeout_s``
        (none once :meth:`close` was called: a closed driver does not reopen its device)."""
        if self._closed:
            return []
        if self.session is None:
            if time.monotonic() < self._next_attempt or not self._connect():
                time.sleep(min(timeout_s, max(0.0, self._next_attempt - time.monotonic())))
                return []
        try:
            samples = self.session.read_samples(timeout_s)
        except DeviceError as exc:
            self.note_error(str(exc))
            self._drop()
            self._next_attempt = time.monotonic() + self.reconnect_period_s
            return []
        self.samples += len(samples)
        return samples

    def _read_internal(self, timeout_s: float) -> "list[Frame]":
        samples = self.read_samples(timeout_s)
        return self.consumer(samples) if self.consumer is not None and samples else []

    def recalibrate(self) -> None:
        """Calibrate again from the next still period (no frames until it is found)."""
        calibrator = getattr(self.consumer, "calibrator", None)
        if calibrator is None:
            raise ConfigError(f"driver '{self.name}' has no suit, so nothing to recalibrate; start it with --suit")
        calibrator.recalibrate()

    def status(self) -> dict:
        st = {**super().status(), "samples": self.samples, "connected": self.session is not None}
        calibrator = getattr(self.consumer, "calibrator", None)
        if calibrator is not None:
            st["calibration"] = calibrator.status()
        return st

    def close(self) -> None:
        """Release the device for good (reads return nothing and never reopen it)."""
        self._closed = True
        self._drop()

    def _drop(self) -> None:
        """Close the transport after a failure; :meth:`read_samples` reopens it in time."""
        transport, self.transport, self.session = self.transport, None, None  # safe from another thread
        if transport is not None:
            _close_quietly(transport)


def _close_quietly(transport: HidTransport) -> None:
    try:
        transport.close()
    except (OSError, DeviceError):
        pass


# --------------------------------------------------------------------------------------------
# Command line shared by the HID IMU drivers

def add_imu_driver_arguments(parser: "argparse.ArgumentParser") -> None:
    """Options common to ``coach-live drive joycon|dualsense``."""
    parser.add_argument("--serial", help="open the controller with this HID serial number (default: the first found)")
    parser.add_argument("--device", metavar="tcp://HOST:PORT",
                        help="use a simulated controller served by 'coach-live simulate' instead of hidapi")
    parser.add_argument("--allow-remote-device", action="store_true",
                        help="let --device name a host other than 127.0.0.1 (the link is unencrypted)")
    parser.add_argument("--performer", default="p1", help="performer id of the published frames (default p1)")
    add_publisher_arguments(parser, bind=False)
    parser.add_argument("--suit", metavar="TOML",
                        help="suit config placing this controller on a body segment; frames are "
                             "published only with a suit (without one the samples are printed)")
    parser.add_argument("--sensor-id", help="sensor id in the samples (default: the driver name)")
    parser.add_argument("--count", type=int, default=0,
                        help="without --suit: stop after this many samples (default 0: run until Ctrl-C)")


def imu_sensor_id(args: "argparse.Namespace", default: str) -> str:
    """The sensor id stamped on this controller's samples: ``--sensor-id``, else the one its
    ``--suit`` gives it (the sensor whose ``hid_serial`` is ``--serial``, else the suit's only HID
    sensor), else ``default`` (the driver name)."""
    from coach_live.inertial.suit import load_suit

    if args.sensor_id:
        return args.sensor_id
    if not args.suit:
        return default
    suit_path, serial = args.suit, args.serial
    suit = load_suit(suit_path)
    hid = [s for s in suit.sensors.values() if s.hid_serial is not None]
    match = [s for s in hid if serial and s.hid_serial == serial]
    if not match and len(hid) == 1 and not serial:
        match = hid
    if len(match) != 1:
        raise ConfigError(f"suit '{suit_path}' must place exactly one HID sensor for this controller "
                          f"(found {len(hid)} with hid_serial); add hid_serial = \"{serial or 'SERIAL'}\" "
                          "to its [sensors.<segment>] table and pass --serial")
    return match[0].id or default


class SuitFrames:
    """Samples of one controller → joint-centre frames through a suit's body model.

    Calibration is :class:`~coach_live.inertial.calibration.SuitCalibrator`'s: no frames until the
    controller has been still for the suit's ``calibration_s`` (the calibration pose, wherever it
    is held); then every sample gives one frame.  One sensor makes no thigh+shank pair, so the
    heading cannot come from knee flexion: it is the suit's explicit ``heading`` angle, else the
    sensor's own +x taken as the performer's right (the pelvis rule, as before).  Segments
    without a sensor are held to their parent and marked estimated.
    """

    def __init__(self, suit_path: str, sensor_id: str, performer_id: str) -> None:
        from coach_live.inertial.calibration import SuitCalibrator
        from coach_live.inertial.fusion import OrientationFilter
        from coach_live.inertial.suit import load_suit

        self.suit = load_suit(suit_path)
        self.body = self.suit.body()
        if self.body.sensor_ids != [sensor_id]:
            raise ConfigError(f"suit '{suit_path}' places sensor(s) {', '.join(self.body.sensor_ids) or 'none'} "
                              f"but this driver streams one sensor, '{sensor_id}'; give the suit a single "
                              f"[sensors.<segment>] with id = \"{sensor_id}\" (or --sensor-id)")
        self.calibrator = SuitCalibrator.from_suit(self.suit, self.body)
        self.sensor_id = sensor_id
        self.performer_id = performer_id
        self.filter = OrientationFilter(self.suit.filter, self.suit.gain)
        self._seq = 0

    def __call__(self, samples: list[ImuSample]) -> list[Frame]:
        import numpy as np

        frames = []
        for s in samples:
            if s.sensor_id != self.sensor_id:
                continue
            q = self.filter.update(s)
            self.calibrator.update(s.time_s, {self.sensor_id: q})
            if not self.body.calibrated:
                continue
            pos = self.body.solve({self.sensor_id: q})
            frames.append(Frame(self.performer_id, self._seq, s.time_s, s.capture_ns, self.body.joints, pos,
                                np.ones(len(self.body.joints), bool), source="inertial",
                                estimated=self.body.estimated.copy(), calibration=self.calibrator.epoch))
            self._seq += 1
        return frames


def run_imu_cli(args: "argparse.Namespace", open_driver: "Callable[[], HidImuDriver]") -> int:
    """``run(args)`` of a HID IMU driver module: with ``--suit`` the frames publisher is opened
    before ``open_driver()`` touches the controller, so a bad endpoint, config or missing keys stop
    there (and the publisher is closed if opening the controller fails); then :func:`run_imu_driver`.
    A ``--device`` off loopback is refused first, without ``--allow-remote-device``."""
    if args.device:
        host, _ = parse_tcp_endpoint(args.device)
        check_loopback(args.device, host, args.allow_remote_device, "--allow-remote-device")
    if not args.suit:
        return run_imu_driver(open_driver(), args)
    publisher, driver = open_with_publisher(args, open_driver)
    return run_imu_driver(driver, args, publisher=publisher)


def run_imu_driver(driver: HidImuDriver, args: "argparse.Namespace", out: TextIO | None = None,
                   stop: threading.Event | None = None, publisher: "Publisher | None" = None) -> int:
    """Run ``driver`` from the command line: publish frames with a suit, else print samples as CSV.

    With a suit, frames go to ``publisher`` (default:
    :func:`drivers.publish.open_frames_publisher`), which is closed at the end.  ``stop`` ends the frame-publishing loop (Ctrl-C does too).
    """
    out = out or sys.stdout
    if args.suit:
        driver.consumer = SuitFrames(args.suit, driver_sensor_id(driver), args.performer)
        publish_frames(driver, publisher or open_frames_publisher(args), args.performer, stop)
        return 0
    print("sensor,time_s,acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z", file=out, flush=True)
    n = 0
    try:
        while not args.count or n < args.count:
            for s in driver.read_samples(0.1):
                print(f"{s.sensor_id},{s.time_s:.4f}," + ",".join(f"{v:.5f}" for v in (*s.acc, *s.gyr)),
                      file=out)
                n += 1
                if args.count and n >= args.count:
                    break
            out.flush()
    finally:
        driver.close()
    return 0


def driver_sensor_id(driver: HidImuDriver) -> str:
    """The sensor id the driver's session stamps on its samples."""
    return getattr(driver.session, "sensor_id", driver.name) if driver.session else driver.name
