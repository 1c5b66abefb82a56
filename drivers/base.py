"""The small base class every driver derives from (after python-can's ``BusABC``).

A driver implements only :meth:`Driver._read_internal` (return the frames decoded since the last
call, waiting at most ``timeout_s``) and :meth:`Driver.close`.  The base owns the public
:meth:`read`, the statistics every driver reports in ``status/<process>``, and the :meth:`run`
loop that hands frames to a sink (in production a ZeroMQ publisher, in tests a list).  Drivers
never import the engine.
"""

from __future__ import annotations

import abc
import threading
import time
from dataclasses import asdict, dataclass
from typing import Callable

from coach_live.errors import CoachLiveError
from coach_live.model import Frame

FrameSink = Callable[[Frame], None]
StatusSink = Callable[[dict], None]


@dataclass
class DriverStats:
    """Counters a driver keeps; all are totals since the driver started."""

    frames: int = 0
    malformed: int = 0
    lost: int = 0
    late: int = 0
    reconnects: int = 0
    errors: int = 0
    last_error: str = ""


class Driver(abc.ABC):
    """A source of joint-centre :class:`~coach_live.model.Frame` s from one device or stream."""

    #: Registry name (``coach-live drive NAME``) and source kind in the wire header.
    name: str = "driver"
    source_kind: str = "unknown"

    def __init__(self) -> None:
        self.stats = DriverStats()
        self._started_ns = time.monotonic_ns()
        self._window_frames = 0
        self._window_start_ns = self._started_ns
        self.fps = 0.0

    @abc.abstractmethod
    def _read_internal(self, timeout_s: float) -> list[Frame]:
        """Frames decoded since the last call; wait at most ``timeout_s`` for the first one.

        Count malformed input in ``self.stats`` and return what could be decoded; raise only for
        problems the driver cannot recover from by itself.
        """

    @abc.abstractmethod
    def close(self) -> None:
        """Release the device or socket.  Safe to call twice."""

    def read(self, timeout_s: float = 0.1) -> list[Frame]:
        """Frames available now (at most ``timeout_s`` of waiting), with statistics updated."""
        frames = self._read_internal(timeout_s)
        self.stats.frames += len(frames)
        self._window_frames += len(frames)
        now = time.monotonic_ns()
        if now - self._window_start_ns >= 1_000_000_000:
            self.fps = self._window_frames * 1e9 / (now - self._window_start_ns)
            self._window_frames, self._window_start_ns = 0, now
        return frames

    def status(self) -> dict:
        """Health summary published once a second as ``status/<process>``."""
        return {"driver": self.name, "fps": round(self.fps, 2),
                "uptime_s": round((time.monotonic_ns() - self._started_ns) / 1e9, 3),
                **asdict(self.stats)}

    def note_error(self, message: str) -> None:
        """Count a recoverable problem and keep its one-line description for ``status``."""
        self.stats.errors += 1
        self.stats.last_error = message

    def run(self, sink: FrameSink, status_sink: StatusSink | None = None,
            stop: threading.Event | None = None, status_period_s: float = 1.0) -> None:
        """Read frames until ``stop`` is set, passing each to ``sink`` and status to ``status_sink``."""
        stop = stop or threading.Event()
        next_status = time.monotonic()
        try:
            while not stop.is_set():
                try:
                    frames = self.read(0.05)
                except CoachLiveError as exc:  # recoverable device trouble: count, report, go on
                    self.note_error(str(exc))
                    frames = []
                for frame in frames:
                    sink(frame)
                if status_sink is not None and time.monotonic() >= next_status:
                    status_sink(self.status())
                    next_status = time.monotonic() + status_period_s
        finally:
            self.close()

    def __enter__(self) -> "Driver":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
