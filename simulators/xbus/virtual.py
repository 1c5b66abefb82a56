"""A virtual Xsens MTi (or a bus of them) on a pty: answers the Xbus handshake and streams MTData2.

The device side holds the pty master (and a copy of the slave, so a host that closes and reopens
the port does not hang the line up); the host opens the slave path, or the symlink ``link``,
with pyserial.  Test hooks imitate the faults a real serial line shows: :meth:`inject` writes
garbage, :meth:`corrupt_next` spoils the checksum of the next data messages, :meth:`unplug` closes
the pty (the host sees EIO, the symlink disappears) and :meth:`replug` brings up a fresh one.
"""

from __future__ import annotations

import os
import select
import struct
import threading
import time
import tty

import numpy as np

from coach_live.inertial.rotations import matrix_to_quat, quat_conj, quat_mul
from drivers.xbus import protocol as xp
from simulators.imu_synth import ImuRecording

#: Output configuration used until the host sends SetOutputConfiguration.
DEFAULT_OUTPUT = ((0x1020, 0xFFFF), (0x1060, 0xFFFF), (0x2010, 100), (0x4020, 100), (0x8020, 100),
                  (0xC020, 100))
_Q_TO_ENU = {c: matrix_to_quat(m) for c, m in xp.COORD_TO_ENU.items()}


class VirtualMti:
    """One simulated MTi streaming ``recording`` at its own sample times (``speed`` × real time)."""

    def __init__(self, recording: ImuRecording | list[ImuRecording], link: str | None = None,
                 device_id: int = 0x037003F8, speed: float = 1.0, loop: bool = False) -> None:
        recs = list(recording) if isinstance(recording, (list, tuple)) else [recording]
        #: One recording: a single MTi (BID 0xFF).  Several: a bus, sensor k answering as BID k+1,
        #: all sampled on the first recording's clock.
        self.recs = recs
        self.bids = [xp.BID_MASTER] if len(recs) == 1 else list(range(1, len(recs) + 1))
        self.rec = recs[0]
        self._n = min(len(r.times) for r in recs)
        self.link = link
        self.device_id = device_id
        self.speed = float(speed)
        self.loop = loop
        self.output = list(DEFAULT_OUTPUT)
        self.measuring = False
        self.sent = 0
        self.requests: list[int] = []
        self._k = 0
        self._t0_wall = 0.0
        self._t0_rec = 0.0
        self._corrupt = 0
        self._paused = False
        self._inject = bytearray()
        self._master = -1
        self._slave = -1
        self.slave_path = ""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._plugged = threading.Event()
        self._thread: threading.Thread | None = None

    # ---------------------------------------------------------------- lifecycle
    @property
    def finished(self) -> bool:
        """The whole recording has been sent (never true with ``loop``)."""
        return self._k >= self._n

    @property
    def path(self) -> str:
        """Where the host should open the device: the symlink if one was asked for."""
        return self.link or self.slave_path

    def start(self) -> str:
        self._plug()
        self._thread = threading.Thread(target=self._run, name=f"virtual-mti-{self.rec.sensor_id}", daemon=True)
        self._thread.start()
        return self.path

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.unplug()

    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(master)
        with self._lock:
            self._master, self._slave = master, slave
            self.slave_path = os.ttyname(slave)
            self.measuring = False
        if self.link:
            tmp = f"{self.link}.tmp{os.getpid()}"
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(self.slave_path, tmp)
            os.replace(tmp, self.link)
        self._plugged.set()
        self._write(xp.encode_message(xp.MID_WAKEUP))

    def unplug(self) -> None:
        """Pull the cable: close the pty, remove the symlink."""
        self._plugged.clear()
        with self._lock:
            for fd in (self._master, self._slave):
                if fd >= 0:
                    os.close(fd)
            self._master = self._slave = -1
            self.measuring = False
        if self.link and os.path.lexists(self.link):
            os.unlink(self.link)

    def replug(self) -> str:
        """Plug back in: a fresh pty (a new slave path; the symlink follows it)."""
        self._plug()
        return self.path

    # ---------------------------------------------------------------- faults
    def inject(self, data: bytes) -> None:
        """Write raw bytes between two messages, as line noise would."""
        with self._lock:
            self._inject += data

    def pause(self, paused: bool = True) -> None:
        """Stop (or resume) streaming without leaving measurement mode: the line goes quiet."""
        self._paused = paused

    def corrupt_next(self, n: int = 1) -> None:
        """Send the next ``n`` data messages with a wrong checksum."""
        with self._lock:
            self._corrupt += n

    # ---------------------------------------------------------------- device
    def _write(self, data: bytes) -> None:
        fd = self._master
        if fd < 0:
            return
        try:
            os.write(fd, data)
        except OSError:  # host side gone or buffer full: a real UART drops bytes too
            pass

    def _configuration(self) -> bytes:
        period = 1152
        return struct.pack(">IHHHHI8s8s32x32xHIHHI8x", self.device_id, period, 0, 0, 0, 0, b"\0" * 8,
                           b"\0" * 8, 1, self.device_id, 0, 0, 1)

    def _answer(self, msg: xp.Message) -> None:
        mid = msg.mid
        self.requests.append(mid)
        if mid == xp.MID_WAKEUP_ACK:
            return
        data = b""
        if mid == xp.MID_GOTO_CONFIG:
            self.measuring = False
        elif mid == xp.MID_GOTO_MEASUREMENT:
            self._t0_wall = time.monotonic()
            self._t0_rec = float(self.rec.times[min(self._k, len(self.rec.times) - 1)])
            self.measuring = True
        elif mid == xp.MID_REQ_DID:
            data = struct.pack(">I", self.device_id)
        elif mid == xp.MID_REQ_CONFIGURATION:
            data = self._configuration()
        elif mid == xp.MID_REQ_FW_REV:
            data = bytes([1, 8, 2])
        elif mid == xp.MID_SET_OUTPUT_CONFIGURATION:
            if msg.data:
                self.output = xp.decode_output_configuration(msg.data)
            data = xp.encode_output_configuration(self.output)
        self._write(xp.encode_message(mid + 1, data))

    def _sample_payload(self, r: ImuRecording, k: int) -> bytes:
        items = []
        for xdi, _rate in self.output:
            fid, coords = xdi & xp.XDI_FIELD_MASK, xdi & xp.XDI_COORD_MASK
            if fid == 0x1020:
                items.append((xdi, k & 0xFFFF))
            elif fid == 0x1060:
                items.append((xdi, int(round(float(r.times[k]) * 10000)) & 0xFFFFFFFF))
            elif fid == 0x2010 and r.quat is not None:
                q = r.quat[k]
                if coords != xp.COORD_ENU:
                    q = quat_mul(quat_conj(_Q_TO_ENU[coords]), q)
                items.append((xdi, q))
            elif fid == 0x4020:
                items.append((xdi, r.acc[k]))
            elif fid == 0x8020:
                items.append((xdi, r.gyr[k]))
            elif fid == 0xC020 and r.mag is not None:
                items.append((xdi, r.mag[k]))
        return xp.encode_mtdata2(items)

    def _run(self) -> None:
        parser = xp.XbusParser()
        n = self._n
        while not self._stop.is_set():
            if not self._plugged.wait(0.05):
                continue
            fd = self._master
            wait = 0.05
            if self.measuring and self._k < n:
                due = self._t0_wall + (float(self.rec.times[self._k]) - self._t0_rec) / self.speed
                wait = max(0.0, min(wait, due - time.monotonic()))
            try:
                ready, _, _ = select.select([fd], [], [], wait)
            except (OSError, ValueError):
                continue
            if ready:
                try:
                    chunk = os.read(fd, 4096)
                except OSError:
                    chunk = b""
                for msg in parser.feed(chunk):
                    self._answer(msg)
            with self._lock:
                extra, self._inject = bytes(self._inject), bytearray()
            if extra:
                self._write(extra)
            while self.measuring and not self._paused and self._k < n:
                due = self._t0_wall + (float(self.rec.times[self._k]) - self._t0_rec) / self.speed
                if due > time.monotonic():
                    break
                for rec, bid in zip(self.recs, self.bids):
                    if rec.quat is not None and np.isnan(rec.quat[self._k]).all():
                        continue  # a packet the recording lost (an all-NaN row): replayed as lost
                    frame = bytearray(xp.encode_message(xp.MID_MTDATA2, self._sample_payload(rec, self._k), bid))
                    with self._lock:
                        if self._corrupt:
                            self._corrupt -= 1
                            frame[-1] ^= 0x5A
                    self._write(bytes(frame))
                    self.sent += 1
                self._k += 1
                if self._k >= n and self.loop:
                    self._k = 0
                    self._t0_wall = time.monotonic()
                    self._t0_rec = float(self.rec.times[0])
