"""A HID device served over loopback TCP, for simulated devices in another process.

:class:`SocketTransport` is the driver's side (a :class:`~drivers.hid_transport.HidTransport`);
:func:`serve_transport` exposes any transport (in practice a simulated controller) to one such
client.  ``coach-live simulate joycon|dualsense`` serves; ``coach-live drive … --device
tcp://127.0.0.1:PORT`` connects.  Both ends stay on loopback unless the user opts in
(:func:`check_loopback`; ``--allow-remote`` for the simulators, ``--allow-remote-device`` for
the drivers): the link has neither authentication nor encryption.

Framing: each message is ``u8 kind, u16 LE length, payload``.  Kinds: ``R`` input report
(device → host), ``W`` output report (host → device), ``G`` get feature (host → device, payload
``u8 report_id, u16 LE size``) answered by ``F`` (device → host, the report), ``S`` send feature
(host → device).  The server pushes input reports as the device produces them; the client
buffers them while it waits for a feature reply.
"""

from __future__ import annotations

import collections
import select
import socket
import struct
import threading
import time

from coach_live.errors import DeviceError
from drivers.hid_transport import HidTransport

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


def check_loopback(endpoint: str, host: str, allow_remote: bool, flag: str) -> None:
    """Refuse a non-loopback ``host`` unless the user opted in with ``flag``: the HID link is
    plain TCP without authentication or encryption, so it stays on this machine by default."""
    from coach_live.runtime.security import SecurityError, is_loopback_host

    if not allow_remote and not is_loopback_host(host):
        raise SecurityError(f"refusing {endpoint}: the simulated HID link is unencrypted, so only "
                            f"127.0.0.1 (or ::1, localhost) is used by default; pass {flag} to allow it")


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
