"""A simulated HID device behind the transport interface, streaming reports on a real-time clock.

:class:`SimulatedHidDevice` implements :class:`drivers.hid_transport.HidTransport`, so a driver
uses it exactly like a real device.  Subclasses say what a report looks like
(:meth:`~SimulatedHidDevice._make_report`) and how to answer output and feature reports; the base
owns the clock, the queue of pending replies, unplugging and fault injection.

Timing: once streaming starts, report *k* is due at ``start + k·period``.  With ``realtime=False``
reports are produced as fast as they are read (tests); the device time inside the reports is the
same either way.  A reader that falls more than ``queue_limit`` reports behind loses the oldest,
as with a kernel hidraw buffer, and the gap shows in the device's counters.

The simulators serve a device to another process with :func:`serve` (one TCP client at a time on
``tcp://127.0.0.1:PORT``, see :func:`drivers.hid_socket.serve_transport`), or to a driver in the
same process by passing the device object as the driver's transport.
"""

from __future__ import annotations

import collections
import socket
import sys
import threading
import time
from typing import Callable

from coach_live.errors import DeviceError
from drivers.hid_socket import check_loopback, serve_transport


class SimulatedHidDevice:
    """Base of the simulated controllers: transport interface, clock, replies, unplug."""

    name = "simulated HID device"

    def __init__(self, period_s: float, realtime: bool = True, queue_limit: int = 64) -> None:
        self.period_s = period_s
        self.realtime = realtime
        self.queue_limit = queue_limit
        self.reports_sent = 0
        self.writes: list[bytes] = []
        self._lock = threading.RLock()
        self._replies: collections.deque[bytes] = collections.deque()
        self._next_k = 0
        self._start: float | None = None
        self._plugged = True
        self._closed = False

    # -- to implement -------------------------------------------------------------------------
    def _make_report(self, k: int) -> bytes | None:
        """Streamed report number ``k`` (None when the recording has ended)."""
        raise NotImplementedError

    def _on_output(self, data: bytes) -> None:
        """Handle an output report (e.g. queue a reply with :meth:`_reply`)."""

    def _on_get_feature(self, report_id: int, size: int) -> bytes:
        raise DeviceError(f"{self.name} has no feature report 0x{report_id:02x}")

    def _on_send_feature(self, data: bytes) -> None:
        """Handle a feature report sent by the host."""

    # -- for subclasses -----------------------------------------------------------------------
    def _reply(self, report: bytes) -> None:
        self._replies.append(report)

    def start_streaming(self) -> None:
        """Begin (or restart) the report stream at report 0, now."""
        with self._lock:
            if self._start is None:
                self._start = time.monotonic()
                self._next_k = 0

    @property
    def streaming(self) -> bool:
        return self._start is not None

    # -- faults -------------------------------------------------------------------------------
    def inject(self, report: bytes) -> None:
        """Return ``report`` from the next read, before anything else (fault injection)."""
        with self._lock:
            self._replies.appendleft(bytes(report))

    def drop(self, n: int) -> None:
        """The next ``n`` streamed reports are lost on the way (radio loss, a full buffer)."""
        with self._lock:
            self._next_k += n

    def unplug(self) -> None:
        """From now on every call fails as an unplugged hidraw device does."""
        with self._lock:
            self._plugged = False

    def replug(self) -> None:
        """Plug back in: a fresh connection, so the host must redo its handshake."""
        with self._lock:
            self._plugged, self._closed = True, False
            self._replies.clear()
            self._reset()

    def _reset(self) -> None:
        self._start = None

    def _check(self) -> None:
        if not self._plugged:
            raise DeviceError(f"{self.name} was unplugged; plug it back in (replug)")
        if self._closed:
            raise DeviceError(f"{self.name} is closed; open it again")

    # -- transport interface ------------------------------------------------------------------
    def read(self, size: int, timeout_ms: int) -> bytes:
        deadline = time.monotonic() + max(0, timeout_ms) / 1000.0
        while True:
            with self._lock:
                self._check()
                if self._replies:
                    return self._replies.popleft()[:size]
                wait = self._due_in()
                if wait is not None and wait <= 0:
                    report = self._next_report()
                    if report is not None:
                        return report[:size]
                    wait = None
            left = deadline - time.monotonic()
            if left <= 0:
                return b""
            time.sleep(min(left, wait if wait is not None else 0.005, 0.005))

    def _due_in(self) -> float | None:
        """Seconds until the next streamed report is due (None when not streaming)."""
        if self._start is None:
            return None
        if not self.realtime:
            return 0.0
        return self._start + self._next_k * self.period_s - time.monotonic()

    def _next_report(self) -> bytes | None:
        if self.realtime:
            due = int((time.monotonic() - self._start) / self.period_s) + 1
            if due - self._next_k > self.queue_limit:  # the reader fell behind: drop the oldest
                self._next_k = due - self.queue_limit
        report = self._make_report(self._next_k)
        if report is None:
            self._start = None  # recording over: the device goes quiet
            return None
        self._next_k += 1
        self.reports_sent += 1
        return report

    def write(self, data: bytes) -> int:
        with self._lock:
            self._check()
            self.writes.append(bytes(data))
            self._on_output(bytes(data))
        return len(data)

    def get_feature_report(self, report_id: int, size: int) -> bytes:
        with self._lock:
            self._check()
            return self._on_get_feature(report_id, size)[:size]

    def send_feature_report(self, data: bytes) -> int:
        with self._lock:
            self._check()
            self._on_send_feature(bytes(data))
        return len(data)

    def close(self) -> None:
        with self._lock:
            self._closed = True


def serve(make_device: Callable[[], SimulatedHidDevice], host: str = "127.0.0.1", port: int = 0,
          stop: threading.Event | None = None, announce: Callable[[str], None] | None = None,
          allow_remote: bool = False) -> None:
    """Serve fresh devices from ``make_device()`` to one TCP client at a time until ``stop``.

    ``announce(endpoint)`` is called once the socket listens (default: print it), so a caller
    can pass the printed ``tcp://`` endpoint to ``coach-live drive … --device``.  A ``host``
    other than loopback (``0.0.0.0`` included) is refused unless ``allow_remote``
    (``--allow-remote``): anyone who can reach the port can drive the simulated device.
    """
    check_loopback(f"--host {host}", host, allow_remote, "--allow-remote")
    stop = stop or threading.Event()
    with socket.create_server((host, port)) as server:
        server.settimeout(0.2)
        endpoint = f"tcp://{host}:{server.getsockname()[1]}"
        (announce or (lambda e: print(f"simulated device listening on {e}", file=sys.stderr, flush=True)))(endpoint)
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except TimeoutError:
                continue
            with conn:
                serve_transport(make_device(), conn, stop)


class BackgroundServer:
    """:func:`serve` on a daemon thread of this process (tests, the driver conformance rigs):
    ``endpoint`` is the ``tcp://`` address once the socket listens; ``close()`` stops serving."""

    def __init__(self, make_device: Callable[[], SimulatedHidDevice], host: str = "127.0.0.1",
                 port: int = 0, timeout_s: float = 5.0) -> None:
        self._stop, ready, found = threading.Event(), threading.Event(), []
        self._thread = threading.Thread(target=serve, daemon=True, kwargs=dict(
            make_device=make_device, host=host, port=port, stop=self._stop,
            announce=lambda e: (found.append(e), ready.set())))
        self._thread.start()
        if not ready.wait(timeout_s):
            self.close()
            raise RuntimeError(f"the simulated HID device did not start listening within {timeout_s:g} s")
        self.endpoint: str = found[0]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)

    def __enter__(self) -> "BackgroundServer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
