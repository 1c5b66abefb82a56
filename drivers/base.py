"""The small base class every driver derives from (after python-can's ``BusABC``).

A driver implements only :meth:`Driver._read_internal` (return the frames decoded since the last
call, waiting at most ``timeout_s``) and :meth:`Driver.close`.  The base owns the public
:meth:`read`, the statistics every driver reports in ``status/<process>``, and the :meth:`run`
loop that hands frames to a sink (in production a ZeroMQ publisher, in tests a list).  Drivers
never import the engine.

Operator commands (:meth:`Driver.command`: ``reset_heading``, ``recalibrate``; see
``coach_live.wire.COMMAND_OPS``) run the driver's method of the same name when it has one; they
reach a driver process from the engine (``drivers.publish.CommandInbox``) and :meth:`run` serves
them between two reads, on the reading thread, so a command never races :meth:`read`.
"""

from __future__ import annotations

import abc
import threading
import time
from dataclasses import asdict, dataclass
from typing import Callable

from coach_live import wire
from coach_live.errors import CoachLiveError
from coach_live.model import Frame

FrameSink = Callable[[Frame], None]
StatusSink = Callable[[dict], None]
#: Serves the operator commands waiting for a driver; True when it served any (see :meth:`Driver.run`).
CommandServer = Callable[[], bool]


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
    commands: int = 0         #: operator commands carried out
    command_errors: int = 0   #: operator commands refused (malformed, unsupported, or failed)
    last_command: str = ""    #: what became of the last command, e.g. "reset_heading done"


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

    def command_ops(self) -> list[str]:
        """The operator commands this driver carries out: those of ``wire.COMMAND_OPS`` it has a method for."""
        return [op for op in wire.COMMAND_OPS if callable(getattr(self, op, None))]

    def command(self, request: object) -> dict:
        """Carry out one operator command, e.g. ``{"op": "reset_heading", "segments": ["r_thigh"]}``
        or ``{"op": "recalibrate"}``: checked strictly (``wire.check_command``), then the driver's
        method of that name is called with the command's arguments.

        Returns ``{"ok": True, "op": ...}``, or ``{"ok": False, "op": ..., "error": "..."}`` for a
        malformed command, an op this driver lacks, or a method that failed (not calibrated yet,
        a segment without a sensor); either way it is counted in :attr:`stats` (``commands``,
        ``command_errors``, ``last_command``) and so reported in ``status``.  Call it from the
        thread that reads (as :meth:`run` does): the methods change what :meth:`read` computes.
        """
        op = request.get("op") if isinstance(request, dict) else None
        op = op if isinstance(op, str) and op in wire.COMMAND_OPS else None  # named in the outcome when known
        try:
            checked = wire.check_command(request)
            op = checked.pop("op")
            if op not in self.command_ops():
                raise CoachLiveError(f"driver '{self.name}' does not support {op}; it supports "
                                     f"{', '.join(self.command_ops()) or 'no commands'}")
            getattr(self, op)(**checked)
        except Exception as exc:  # noqa: BLE001 - a refused or failed command is counted, the driver goes on
            why = str(exc) if isinstance(exc, (CoachLiveError, ValueError)) else f"{type(exc).__name__}: {exc}"
            why = (why.splitlines() or [""])[0][:200]  # one short line: it travels in every status
            self.stats.command_errors += 1
            self.stats.last_command = f"{op or 'command'} refused: {why}"
            return {"ok": False, "op": op, "error": why}
        self.stats.commands += 1
        self.stats.last_command = f"{op} done"
        return {"ok": True, "op": op}

    def run(self, sink: FrameSink, status_sink: StatusSink | None = None,
            stop: threading.Event | None = None, status_period_s: float = 1.0,
            commands: CommandServer | None = None) -> None:
        """Read frames until ``stop`` is set, passing each to ``sink`` and status to ``status_sink``.

        ``commands`` (optional) is called after every read, on this thread, to serve the operator
        commands waiting (through :meth:`command`); when it served one, the status goes out at
        once, so the outcome is reported without waiting for the next period.
        """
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
                if commands is not None and commands():
                    next_status = time.monotonic()
                if status_sink is not None and time.monotonic() >= next_status:
                    status_sink(self.status())
                    next_status = time.monotonic() + status_period_s
        finally:
            self.close()

    def __enter__(self) -> "Driver":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
