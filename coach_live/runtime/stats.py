"""Counters that long-running processes publish in ``status/<process>``: rates, latency, loss.

Kept apart from the sockets so the same bookkeeping serves the engine, the recorder, the tap
and the benchmark.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np


class LatencyWindow:
    """The last ``size`` latencies (ns) in a ring buffer; percentiles over that window."""

    def __init__(self, size: int = 4096) -> None:
        self._buf = np.zeros(size, dtype=np.int64)
        self._n = 0

    def add(self, latency_ns: int, count: int = 1) -> None:
        """Record ``count`` outputs that left ``latency_ns`` after their capture.  Two stores per
        output: the percentiles are computed only when asked (once a second, for status)."""
        for _ in range(count):
            self._buf[self._n % len(self._buf)] = latency_ns
            self._n += 1

    def percentiles_ms(self, qs: tuple[float, ...] = (50, 99)) -> list[float | None]:
        """Percentiles in milliseconds over the window (None while it is empty)."""
        n = min(self._n, len(self._buf))
        if n == 0:
            return [None for _ in qs]
        vals = np.percentile(self._buf[:n], qs) / 1e6
        return [round(float(v), 4) for v in vals]


class RateMeter:
    """Events per second, measured over the last completed window (default 1 s)."""

    def __init__(self, window_s: float = 1.0) -> None:
        self.window_ns = int(window_s * 1e9)
        self._start = time.monotonic_ns()
        self._count = 0
        self.rate = 0.0

    def tick(self, n: int = 1) -> None:
        self._count += n
        now = time.monotonic_ns()
        if now - self._start >= self.window_ns:
            self.rate = self._count * 1e9 / (now - self._start)
            self._start, self._count = now, 0


#: Sequence numbers this far behind the newest are reordered or duplicated frames (dropped as late);
#: further behind, or further ahead than :data:`MAX_SEQ_GAP`, they are implausible (a restarted
#: sender or a glitched number) and never move the stream's position on their own.
REORDER_WINDOW = 1024
#: The largest forward step that counts as frames lost in between (100 000: 100 s at 1 kHz).
MAX_SEQ_GAP = 100_000


@dataclass
class SequenceTracker:
    """Loss and reordering of one stream from its sequence numbers.

    ``gaps`` counts sequence numbers skipped; ``late`` counts messages at most ``window`` older
    than the newest seen (reordered or duplicated); ``lost`` = gaps not later filled by a late
    arrival.  A number that is neither (more than ``max_gap`` ahead, more than ``window`` behind)
    is counted in ``jumps`` and dropped without moving the position, so one glitched number
    cannot shadow the frames after it or add 10^18 to ``lost``; when the next number follows it
    (``jump + 1``), the sender has renumbered (a restarted driver) and the stream goes on from there.
    """

    window: int = REORDER_WINDOW
    max_gap: int = MAX_SEQ_GAP
    last: int | None = None
    received: int = 0
    gaps: int = 0
    late: int = 0
    jumps: int = 0
    _jumped_to: int | None = None

    def observe(self, seq: int) -> bool:
        """Record ``seq``; True when it is the stream's next frame (False: late or implausible)."""
        self.received += 1
        step = None if self.last is None else seq - self.last
        if step is None or 0 < step <= self.max_gap or seq == self._renumbered():
            if step is not None and 0 < step <= self.max_gap:
                self.gaps += step - 1
            self.last, self._jumped_to = seq, None
            return True
        if -self.window <= step <= 0:
            self.late += 1
            return False
        self.jumps += 1
        self._jumped_to = seq
        return False

    def _renumbered(self) -> int | None:
        """The number that confirms the last implausible one as a new numbering."""
        return None if self._jumped_to is None else self._jumped_to + 1

    def reset(self) -> None:
        """Forget the position (a stream ended and may start again from any number)."""
        self.last, self._jumped_to = None, None

    @property
    def lost(self) -> int:
        return max(self.gaps - self.late, 0)


#: Streams a :class:`StreamCounters` tracks; messages of further topics are counted, not tracked.
MAX_STREAMS = 256


@dataclass
class StreamCounters:
    """Per-topic sequence trackers (at most :data:`MAX_STREAMS`) plus a count of undecodable messages.

    ``sessions`` holds each frame stream's driver session (from its hello): a new one means the
    driver restarted and numbers from 0 again, so that stream's tracker starts afresh.
    """

    streams: dict[str, SequenceTracker] = field(default_factory=dict)
    sessions: dict[str, str] = field(default_factory=dict)
    malformed: int = 0
    untracked: int = 0
    last_error: str = ""

    def observe(self, topic: str, seq: int) -> bool:
        tracker = self.streams.get(topic)
        if tracker is None:
            if len(self.streams) >= MAX_STREAMS:
                self.untracked += 1
                return True
            tracker = self.streams[topic] = SequenceTracker()
        return tracker.observe(seq)

    def hello(self, performer_id: str, session: object) -> None:
        """Note a hello's driver session; a changed one restarts ``frame/<performer_id>``'s tracker."""
        topic = f"frame/{performer_id}"
        if not isinstance(session, str) or topic not in self.sessions and len(self.sessions) >= MAX_STREAMS:
            return
        if self.sessions.get(topic, session) != session and topic in self.streams:
            self.streams[topic].reset()
        self.sessions[topic] = session

    def bad(self, message: str) -> None:
        self.malformed += 1
        self.last_error = message

    def summary(self) -> dict:
        return {"malformed": self.malformed, "last_error": self.last_error, "untracked": self.untracked,
                "streams": {t: {"received": s.received, "lost": s.lost, "late": s.late, "jumps": s.jumps}
                            for t, s in self.streams.items()}}
