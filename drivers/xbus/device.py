"""One Xsens MTi (or a bus of them) on a serial port: handshake, samples, reconnect after unplug.

Handshake (protocols.md §4.4): GoToConfig, ReqDID, SetOutputConfiguration (quaternion,
acceleration, rate of turn, magnetic field, packet counter, sample time fine), GoToMeasurement.
Every request is retried until its acknowledgement (MID+1) arrives, skipping whatever else the
device sends meanwhile (a WakeUp at boot is answered so the device stays in config mode).
When the port disappears (USB unplug, pty closed) the device is reopened every
``retry_s`` and the handshake is repeated; samples keep their device timestamps.

A sample's ``capture_ns`` is ``time.monotonic_ns()`` taken right after the serial read that
brought its bytes (before any parsing): the earliest moment the host knows of it.  Messages that
share one read share its time.
"""

from __future__ import annotations

import time

import numpy as np
import serial

from coach_live.errors import DecodeError, DeviceError
from coach_live.inertial.samples import check_sample
from coach_live.model import ImuSample

from . import protocol as xp

_ROLLOVER_S = 2 ** 32 / 10000.0  # SampleTimeFine is a u32 of 10 kHz ticks


def output_configuration(precision: int = xp.PREC_FLOAT32, coords: int = xp.COORD_ENU,
                         rate_hz: int = 0xFFFF, quaternion: bool = True) -> list[tuple[int, int]]:
    """The (XDI, rate) pairs the driver asks for."""
    p = precision | coords
    pairs = [(0x1020, 0xFFFF), (0x1060, 0xFFFF)]
    if quaternion:
        pairs.append((0x2010 | p, rate_hz))
    pairs += [(0x4020 | precision, rate_hz), (0x8020 | precision, rate_hz), (0xC020 | precision, rate_hz)]
    return pairs


class MtiDevice:
    """Host side of one MTi, or of a bus of sensors on one port (``bus``): :meth:`connect`, then
    :meth:`read` samples; reconnects by itself.  A bus is configured through its master (BID 0xFF)
    and each sensor's MTData2 arrives with its own bus id."""

    def __init__(self, port: str, sensor_id: str | None = None, *, bus: dict[int, str] | None = None,
                 baudrate: int = 115200,
                 precision: int = xp.PREC_FLOAT32, coords: int = xp.COORD_ENU, rate_hz: int = 0xFFFF,
                 quaternion: bool = True, ack_timeout_s: float = 0.3, retries: int = 5,
                 retry_s: float = 0.1) -> None:
        self.port = port
        self.sensor_id = sensor_id or port
        #: Bus id → sensor id when several sensors share this port (their messages carry their
        #: bus id in the BID byte); by default the port is one device answering as master (0xFF).
        self.bus = dict(bus) if bus else {xp.BID_MASTER: self.sensor_id}
        self.baudrate = baudrate
        self.config = output_configuration(precision, coords, rate_hz, quaternion)
        self.ack_timeout_s = ack_timeout_s
        self.retries = retries
        self.retry_s = retry_s
        self.device_id: int | None = None
        self.serial: serial.Serial | None = None
        self.parser = xp.XbusParser()
        #: MTData2 that arrived behind a handshake reply, with the time of the read that brought it
        self._pending: list[tuple[int, xp.Message]] = []
        self.messages = 0
        self.decode_errors = 0
        self.lost = 0
        self.reconnects = 0
        self.last_error = ""
        self._last_counter: dict[int, int] = {}
        self._stf_offset: dict[int, float] = {}
        self._last_stf: dict[int, int] = {}
        self._next_try = 0.0
        self._ever_connected = False
        self._closed = False        # close() was called: no reconnect until connect() again

    # ---------------------------------------------------------------- connection
    @property
    def connected(self) -> bool:
        return self.serial is not None

    def fileno(self) -> int:
        return self.serial.fileno() if self.serial is not None else -1

    def connect(self, measure: bool = True) -> None:
        """Open the port and run the handshake; raises DeviceError when the device does not answer.

        With ``measure=False`` the device is left configured in config mode; :meth:`start` then
        sends GoToMeasurement (a driver starts all its sensors together that way).
        """
        self._closed = False
        try:
            self.serial = serial.Serial(self.port, self.baudrate, timeout=0)
        except (serial.SerialException, OSError) as exc:
            self.serial = None
            raise DeviceError(f"cannot open serial port '{self.port}' ({exc}); check the cable and the path") from None
        self.parser = xp.XbusParser()
        self._pending = []
        try:
            self._request(xp.MID_GOTO_CONFIG)
            did = self._request(xp.MID_REQ_DID)
            self.device_id = int.from_bytes(did[:4], "big") if len(did) >= 4 else None
            self._request(xp.MID_SET_OUTPUT_CONFIGURATION, xp.encode_output_configuration(self.config))
            if measure:
                self._request(xp.MID_GOTO_MEASUREMENT)
        except (serial.SerialException, OSError) as exc:
            self._drop(f"serial port '{self.port}' failed during the handshake ({exc})")
            raise DeviceError(self.last_error + "; is the device plugged in?") from None
        except DeviceError:
            self._drop("")
            raise
        if self._ever_connected:
            self.reconnects += 1
        self._ever_connected = True
        self._last_counter = {}

    def start(self) -> None:
        """GoToMeasurement after ``connect(measure=False)``."""
        if self.serial is None:
            return
        try:
            self._request(xp.MID_GOTO_MEASUREMENT)
        except (serial.SerialException, OSError) as exc:
            self._drop(f"serial port '{self.port}' failed while starting measurement ({exc})")
        except DeviceError as exc:
            self._drop(str(exc))

    def _request(self, mid: int, data: bytes = b"") -> bytes:
        assert self.serial is not None
        msg = xp.encode_message(mid, data)
        for _ in range(self.retries):
            self.serial.write(msg)
            deadline = time.monotonic() + self.ack_timeout_s
            while time.monotonic() < deadline:
                chunk = self.serial.read(4096)
                read_ns = time.monotonic_ns()
                if not chunk:
                    time.sleep(0.002)
                    continue
                msgs = self.parser.feed(chunk)
                for i, m in enumerate(msgs):
                    if m.mid == mid + 1:
                        self._pending += [(read_ns, d) for d in msgs[i + 1:]]  # data behind the ack is kept
                        return m.data
                    if m.mid == xp.MID_WAKEUP:
                        self.serial.write(xp.encode_message(xp.MID_WAKEUP_ACK))
                    elif m.mid == xp.MID_ERROR:
                        code = m.data[0] if m.data else -1
                        raise DeviceError(f"MTi on '{self.port}' answered request 0x{mid:02X} with error {code}")
        raise DeviceError(f"MTi on '{self.port}' did not acknowledge request 0x{mid:02X}; "
                          "check the baud rate and that the device is an Xsens MTi")

    def _drop(self, why: str) -> None:
        if why:
            self.last_error = why
        if self.serial is not None:
            try:
                self.serial.close()
            except (serial.SerialException, OSError):
                pass
        self.serial = None
        self._next_try = time.monotonic() + self.retry_s

    def close(self) -> None:
        """Put the device back in config mode and release the port; it stays closed (a later
        read reconnects only an unplugged port, never a closed one)."""
        self._closed = True
        if self.serial is not None:
            try:
                self.serial.write(xp.encode_message(xp.MID_GOTO_CONFIG))
            except (serial.SerialException, OSError):
                pass
        self._drop("")

    def maybe_reconnect(self) -> bool:
        """Try to reopen an unplugged port (at most every ``retry_s``); True when connected."""
        if self.serial is not None:
            return True
        if self._closed or time.monotonic() < self._next_try:
            return False
        try:
            self.connect()
        except DeviceError as exc:
            self.last_error = str(exc)
            self._next_try = time.monotonic() + self.retry_s
            return False
        return True

    # ---------------------------------------------------------------- samples
    @property
    def checksum_errors(self) -> int:
        return self.parser.checksum_errors

    @property
    def garbage_bytes(self) -> int:
        return self.parser.garbage_bytes

    def read(self) -> list[ImuSample]:
        """Samples that have arrived (never blocks); a vanished port turns into a reconnect."""
        if not self.maybe_reconnect():
            return []
        try:
            chunk = self.serial.read(self.serial.in_waiting or 1)
            read_ns = time.monotonic_ns()  # capture time: the bytes are in, nothing parsed yet
        except (serial.SerialException, OSError) as exc:
            self._drop(f"serial port '{self.port}' went away ({exc})")
            return []
        out = []
        msgs, self._pending = self._pending + [(read_ns, m) for m in self.parser.feed(chunk)], []
        for capture_ns, m in msgs:
            if m.mid != xp.MID_MTDATA2:
                if m.mid == xp.MID_WAKEUP:  # the device rebooted: configure it again
                    self._drop(f"MTi on '{self.port}' rebooted")
                    self._next_try = 0.0
                continue
            if m.bid not in self.bus:
                self.decode_errors += 1
                self.last_error = (f"MTData2 from unknown bus id 0x{m.bid:02X} on '{self.port}'; "
                                   f"known: {', '.join(f'0x{b:02X}' for b in self.bus)}")
                continue
            try:
                out.append(self.to_sample(xp.decode_mtdata2(m.data), capture_ns, m.bid))
            except DecodeError as exc:
                self.decode_errors += 1
                self.last_error = str(exc)
            self.messages += 1
        return out

    @property
    def sensor_ids(self) -> list[str]:
        return list(self.bus.values())

    def to_sample(self, items: list[xp.DataItem], capture_ns: int, bid: int = xp.BID_MASTER) -> ImuSample:
        """An :class:`ImuSample` (ENU orientation, sensor-frame signals) from decoded items, checked
        by :func:`~coach_live.inertial.samples.check_sample` (a DecodeError refuses it)."""
        s = ImuSample(self.bus.get(bid, self.sensor_id), capture_ns / 1e9, capture_ns)
        stf = None
        for it in items:
            name = it.spec.name
            if name == "PacketCounter":
                s.counter = it.value
            elif name == "SampleTimeFine":
                stf = it.value
            elif name == "Quaternion":
                s.quat = xp.to_enu(it)
            elif name == "Acceleration":
                s.acc = np.array(it.value)
            elif name == "RateOfTurn":
                s.gyr = np.array(it.value)
            elif name == "MagneticField":
                s.mag = np.array(it.value)
        if stf is not None:
            last = self._last_stf.get(bid)
            if last is not None and stf < last and last - stf > 2 ** 31:
                self._stf_offset[bid] = self._stf_offset.get(bid, 0.0) + _ROLLOVER_S
            self._last_stf[bid] = stf
            s.time_s = stf / 10000.0 + self._stf_offset.get(bid, 0.0)
        if s.counter is not None:
            last = self._last_counter.get(bid)
            if last is not None:
                gap = (s.counter - last - 1) & 0xFFFF
                if gap < 0x8000:
                    self.lost += gap
            self._last_counter[bid] = s.counter
        return check_sample(s)
