"""The small HID transport every HID driver talks through, and its two implementations.

A driver needs only five operations from a HID device: read an input report, write an output
report, get and send a feature report, close.  :class:`HidTransport` names them, so that the same
driver code runs on a real device (:class:`HidapiTransport`, wrapping cython-hidapi's
``hid.device``), on a simulated device in the same process (``simulators.joycon`` /
``simulators.dualsense`` implement this interface directly), or on a simulated device in another
process over loopback TCP (:class:`SocketTransport`, served by :func:`serve_transport`).

Reports are ``bytes`` with the report id at index 0, as hidapi returns them on Linux for devices
with numbered reports.  Every failure of the device (unplugged, not found, refused) is raised as
:class:`~coach_live.errors.DeviceError` with a one-line message.

Socket framing (``tcp://127.0.0.1:PORT``): each message is ``u8 kind, u16 LE length, payload``.
Kinds: ``R`` input report (device → host), ``W`` output report (host → device), ``G`` get feature
(host → device, payload ``u8 report_id, u16 LE size``) answered by ``F`` (device → host, the
report), ``S`` send feature (host → device).  The server pushes input reports as the device
produces them; the client buffers them while it waits for a feature reply.

The module also holds what the HID IMU drivers (Joy-Con, DualSense) share on top of the
transport: :class:`HidImuDriver` (reconnection and statistics around a protocol session),
:class:`SuitFrames` (one controller's samples → frames through a suit's body model) and the
command-line options and loop (:func:`add_imu_driver_arguments`, :func:`run_imu_driver`).
"""

from __future__ import annotations

import collections
import select
import socket
import struct
import sys
import threading
import time
from typing import TYPE_CHECKING, Callable, Protocol, TextIO, runtime_checkable

from coach_live.errors import DeviceError

if TYPE_CHECKING:
    import argparse

    from coach_live.model import Frame, ImuSample
    from drivers.base import DriverStats

    SampleConsumer = Callable[[list[ImuSample]], list[Frame]]


@runtime_checkable
class HidTransport(Protocol):
    """What a HID driver needs from a device (real, simulated, or remote)."""

    def read(self, size: int, timeout_ms: int) -> bytes:
        """Next input report (at most ``size`` bytes), or ``b""`` when none came within the timeout."""

    def write(self, data: bytes) -> int:
        """Send an output report (report id first); returns the number of bytes written."""

    def get_feature_report(self, report_id: int, size: int) -> bytes:
        """Read feature report ``report_id`` (report id first, ``size`` bytes at most)."""

    def send_feature_report(self, data: bytes) -> int:
        """Send a feature report (report id first)."""

    def close(self) -> None:
        """Release the device; safe to call twice."""


def enumerate_devices(vendor_id: int, product_ids: tuple[int, ...] | None = None) -> list[dict]:
    """hidapi's device descriptions for ``vendor_id`` (optionally only some product ids)."""
    hid = _import_hid()
    return [d for d in hid.enumerate(vendor_id, 0)
            if product_ids is None or d.get("product_id") in product_ids]


def _import_hid():
    try:
        import hid
    except ImportError as exc:  # pragma: no cover - hidapi is a declared dependency
        raise DeviceError(f"cannot use HID devices: {exc}; install it with 'pip install hidapi'") from exc
    return hid


class HidapiTransport:
    """A real HID device through cython-hidapi (``hid.device``), opened by path or by ids."""

    def __init__(self, path: bytes | None = None, vendor_id: int = 0, product_id: int = 0,
                 serial: str | None = None) -> None:
        hid = _import_hid()
        self._dev = hid.device()
        what = path.decode(errors="replace") if path else f"{vendor_id:04x}:{product_id:04x}"
        try:
            if path is not None:
                self._dev.open_path(path)
            else:
                self._dev.open(vendor_id, product_id, serial)
        except (OSError, ValueError) as exc:
            raise DeviceError(f"cannot open HID device {what}: {exc}; check that it is connected "
                              "and that you may access /dev/hidraw* (udev rule)") from exc
        self._what = what
        self._open = True

    @classmethod
    def find(cls, vendor_id: int, product_ids: tuple[int, ...], serial: str | None = None,
             what: str = "device") -> tuple["HidapiTransport", dict]:
        """Open the first matching device (by serial number when given) and its description."""
        found = enumerate_devices(vendor_id, product_ids)
        if serial:
            found = [d for d in found if (d.get("serial_number") or "") == serial]
        if not found:
            ids = ", ".join(f"{vendor_id:04x}:{p:04x}" for p in product_ids)
            which = f" with serial {serial!r}" if serial else ""
            raise DeviceError(f"no {what}{which} found (looked for USB/Bluetooth HID ids {ids}); "
                              "connect or pair it, or pass --device tcp://HOST:PORT for a simulator")
        info = found[0]
        return cls(path=info["path"]), info

    def _fail(self, op: str, exc: Exception) -> DeviceError:
        self._open = False
        return DeviceError(f"HID device {self._what} failed on {op} ({exc}); it was probably "
                           "unplugged: reconnect it")

    def read(self, size: int, timeout_ms: int) -> bytes:
        try:
            data = self._dev.read(size, timeout_ms)
        except (OSError, ValueError) as exc:
            raise self._fail("read", exc) from exc
        return bytes(data)

    def write(self, data: bytes) -> int:
        try:
            n = self._dev.write(bytes(data))
        except (OSError, ValueError) as exc:
            raise self._fail("write", exc) from exc
        if n < 0:
            raise self._fail("write", OSError("write returned -1"))
        return n

    def get_feature_report(self, report_id: int, size: int) -> bytes:
        try:
            return bytes(self._dev.get_feature_report(report_id, size))
        except (OSError, ValueError) as exc:
            raise self._fail("get_feature_report", exc) from exc

    def send_feature_report(self, data: bytes) -> int:
        try:
            return self._dev.send_feature_report(bytes(data))
        except (OSError, ValueError) as exc:
            raise self._fail("send_feature_report", exc) from exc

    def close(self) -> None:
        if self._open:
            self._open = False
            self._dev.close()


# --------------------------------------------------------------------------------------------
# Loopback TCP transport (for simulated devices in another process)

_HEADER = struct.Struct("<BH")
KIND_INPUT, KIND_WRITE, KIND_GET_FEATURE, KIND_FEATURE, KIND_SEND_FEATURE = b"RWGFS"


def _pack(kind: int, payload: bytes) -> bytes:
    return _HEADER.pack(kind, len(payload)) + payload


class _Framer:
    """Splits a TCP byte stream into ``(kind, payload)`` messages."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        self._buf += data
        out = []
        while len(self._buf) >= _HEADER.size:
            kind, length = _HEADER.unpack_from(self._buf)
            if len(self._buf) < _HEADER.size + length:
                break
            out.append((kind, bytes(self._buf[_HEADER.size:_HEADER.size + length])))
            del self._buf[:_HEADER.size + length]
        return out


def parse_tcp_endpoint(endpoint: str) -> tuple[str, int]:
    """``tcp://127.0.0.1:PORT`` → (host, port); raises DeviceError for anything else."""
    rest = endpoint[len("tcp://"):] if endpoint.startswith("tcp://") else None
    host, _, port = (rest or "").rpartition(":")
    if not host or not port.isdigit():
        raise DeviceError(f"bad device endpoint {endpoint!r}; use tcp://127.0.0.1:PORT as printed "
                          "by 'coach-live simulate'")
    return host, int(port)


class SocketTransport:
    """A device served by :func:`serve_transport` on a loopback TCP port."""

    def __init__(self, endpoint: str, connect_timeout_s: float = 2.0) -> None:
        host, port = parse_tcp_endpoint(endpoint)
        self._endpoint = endpoint
        try:
            self._sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        except OSError as exc:
            raise DeviceError(f"cannot connect to simulated HID device at {endpoint} ({exc}); "
                              "start it with 'coach-live simulate joycon|dualsense RECORDING'") from exc
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._framer = _Framer()
        self._inputs: collections.deque[bytes] = collections.deque()
        self._features: collections.deque[bytes] = collections.deque()
        self._closed = False

    def _pump(self, timeout_s: float) -> None:
        """Receive whatever arrives within ``timeout_s`` (at least one recv when data is ready)."""
        if self._closed:
            raise DeviceError(f"simulated HID device {self._endpoint} is closed")
        ready, _, _ = select.select([self._sock], [], [], max(0.0, timeout_s))
        if not ready:
            return
        try:
            data = self._sock.recv(65536)
        except OSError as exc:
            raise self._gone(exc) from exc
        if not data:
            raise self._gone("connection closed")
        for kind, payload in self._framer.feed(data):
            (self._features if kind == KIND_FEATURE else self._inputs).append(payload)

    def _gone(self, why: object) -> DeviceError:
        self.close()
        return DeviceError(f"simulated HID device {self._endpoint} went away ({why}); restart the "
                           "simulator and the driver reconnects")

    def _send(self, kind: int, payload: bytes) -> None:
        if self._closed:
            raise DeviceError(f"simulated HID device {self._endpoint} is closed")
        try:
            self._sock.sendall(_pack(kind, payload))
        except OSError as exc:
            raise self._gone(exc) from exc

    def read(self, size: int, timeout_ms: int) -> bytes:
        if self._closed:
            raise DeviceError(f"simulated HID device {self._endpoint} is closed")
        deadline = time.monotonic() + timeout_ms / 1000.0
        while not self._inputs:
            left = deadline - time.monotonic()
            if left <= 0:
                return b""
            self._pump(left)
        return self._inputs.popleft()[:size]

    def write(self, data: bytes) -> int:
        self._send(KIND_WRITE, bytes(data))
        return len(data)

    def get_feature_report(self, report_id: int, size: int) -> bytes:
        self._send(KIND_GET_FEATURE, struct.pack("<BH", report_id, size))
        deadline = time.monotonic() + 2.0
        while not self._features:
            left = deadline - time.monotonic()
            if left <= 0:
                raise DeviceError(f"simulated HID device {self._endpoint} did not answer feature "
                                  f"report 0x{report_id:02x}; restart the simulator")
            self._pump(left)
        return self._features.popleft()[:size]

    def send_feature_report(self, data: bytes) -> int:
        self._send(KIND_SEND_FEATURE, bytes(data))
        return len(data)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._sock.close()


def serve_transport(device: HidTransport, conn: socket.socket, stop: threading.Event,
                    report_size: int = 64) -> None:
    """Expose ``device`` to one :class:`SocketTransport` client on ``conn`` until either side stops.

    Input reports are pushed as ``device.read`` produces them; requests from the client are
    answered in order.  Returns when ``stop`` is set or the client disconnects.
    """
    framer = _Framer()
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    try:
        while not stop.is_set():
            ready, _, _ = select.select([conn], [], [], 0)
            if ready:
                data = conn.recv(65536)
                if not data:
                    return
                for kind, payload in framer.feed(data):
                    if kind == KIND_WRITE:
                        device.write(payload)
                    elif kind == KIND_SEND_FEATURE:
                        device.send_feature_report(payload)
                    elif kind == KIND_GET_FEATURE and len(payload) == 3:
                        rid, size = struct.unpack("<BH", payload)
                        try:
                            feature = device.get_feature_report(rid, size)
                        except DeviceError:  # no such report: hidapi would fail, the host sees b""
                            feature = b""
                        conn.sendall(_pack(KIND_FEATURE, feature))
            report = device.read(report_size, 2)
            if report:
                conn.sendall(_pack(KIND_INPUT, report))
    except (OSError, DeviceError):
        return


# --------------------------------------------------------------------------------------------
# A driver for IMUs behind a HID transport, with reconnection

class ImuSession(Protocol):
    """One open device: handshake done in :meth:`setup`, then samples from :meth:`read_samples`."""

    def setup(self) -> None: ...

    def read_samples(self, timeout_s: float) -> "list[ImuSample]": ...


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
        """IMU samples (:class:`~coach_live.model.ImuSample`) received within ``timeout_s``."""
        if self.session is None:
            if time.monotonic() < self._next_attempt or not self._connect():
                time.sleep(min(timeout_s, max(0.0, self._next_attempt - time.monotonic())))
                return []
        try:
            samples = self.session.read_samples(timeout_s)
        except DeviceError as exc:
            self.note_error(str(exc))
            _close_quietly(self.transport)
            self.transport = self.session = None
            self._next_attempt = time.monotonic() + self.reconnect_period_s
            return []
        self.samples += len(samples)
        return samples

    def _read_internal(self, timeout_s: float) -> "list[Frame]":
        samples = self.read_samples(timeout_s)
        return self.consumer(samples) if self.consumer is not None and samples else []

    def status(self) -> dict:
        return {**super().status(), "samples": self.samples, "connected": self.session is not None}

    def close(self) -> None:
        if self.transport is not None:
            _close_quietly(self.transport)
        self.transport = self.session = None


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
    parser.add_argument("--performer", default="p1", help="performer id of the published frames (default p1)")
    parser.add_argument("--frames", default="tcp://127.0.0.1:5560", metavar="EP",
                        help="endpoint to publish frame/<performer> on (default tcp://127.0.0.1:5560)")
    parser.add_argument("--suit", metavar="TOML",
                        help="suit config placing this controller on a body segment; frames are "
                             "published only with a suit (without one the samples are printed)")
    parser.add_argument("--sensor-id", help="sensor id in the samples (default: the driver name)")
    parser.add_argument("--count", type=int, default=0,
                        help="without --suit: stop after this many samples (default 0: run until Ctrl-C)")


def suit_sensor_id(suit_path: str, serial: str | None, default: str) -> str:
    """The sensor id a suit gives this controller: the sensor whose ``hid_serial`` is ``serial``,
    else the suit's only HID sensor."""
    from coach_live.errors import ConfigError
    from coach_live.inertial.suit import load_suit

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

    The first ``calibration_s`` of samples is the calibration pose (no frames); then every sample
    gives one frame.  Segments without a sensor are held to their parent and marked estimated.
    """

    def __init__(self, suit_path: str, sensor_id: str, performer_id: str) -> None:
        from coach_live.inertial.fusion import OrientationFilter
        from coach_live.inertial.suit import load_suit

        self.suit = load_suit(suit_path)
        self.body = self.suit.body()
        self.sensor_id = sensor_id
        self.performer_id = performer_id
        self.filter = OrientationFilter(self.suit.filter, self.suit.gain)
        self._t0: float | None = None
        self._seq = 0

    def __call__(self, samples: "list[ImuSample]") -> "list[Frame]":
        import numpy as np

        from coach_live.model import Frame

        frames = []
        for s in samples:
            if s.sensor_id != self.sensor_id:
                continue
            q = self.filter.update(s)
            self._t0 = s.time_s if self._t0 is None else self._t0
            if not self.body.calibrated:
                if s.time_s - self._t0 >= self.suit.calibration_s:
                    self.body.calibrate({self.sensor_id: q}, self.suit.pose)
                continue
            pos = self.body.solve({self.sensor_id: q})
            frames.append(Frame(self.performer_id, self._seq, s.time_s, s.capture_ns, self.body.joints, pos,
                                np.ones(len(self.body.joints), bool), source="inertial",
                                estimated=self.body.estimated.copy()))
            self._seq += 1
        return frames


def run_imu_driver(driver: HidImuDriver, args: "argparse.Namespace", out: TextIO | None = None,
                   stop: threading.Event | None = None) -> int:
    """Run ``driver`` from the command line: publish frames with a suit, else print samples as CSV.

    ``stop`` ends the frame-publishing loop (Ctrl-C does too).
    """
    out = out or sys.stdout
    if args.suit:
        return _publish_frames(driver, args, stop or threading.Event())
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


def _publish_frames(driver: HidImuDriver, args: "argparse.Namespace", stop: threading.Event) -> int:
    from coach_live.runtime.bus import Publisher

    driver.consumer = SuitFrames(args.suit, driver_sensor_id(driver), args.performer)
    with Publisher(args.frames) as pub:
        try:
            driver.run(pub.send_frame, lambda st: pub.send_status(f"drive-{driver.name}", st), stop)
        except KeyboardInterrupt:
            stop.set()
    return 0


def driver_sensor_id(driver: HidImuDriver) -> str:
    """The sensor id the driver's session stamps on its samples."""
    return getattr(driver.session, "sensor_id", driver.name) if driver.session else driver.name
