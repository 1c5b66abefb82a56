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


@dataclass
class SequenceTracker:
    """Loss and reordering of one stream from its sequence numbers.

    ``gaps`` counts sequence numbers skipped; ``late`` counts messages older than the newest seen
    (reordered or duplicated); ``lost`` = gaps not later filled by a late arrival.
    """

    last: int | None = None
    received: int = 0
    gaps: int = 0
    late: int = 0

    def observe(self, seq: int) -> bool:
        """Record ``seq``; False when it is late (older than or equal to the newest seen)."""
        self.received += 1
        if self.last is None or seq > self.last:
            if self.last is not None:
                self.gaps += seq - self.last - 1
            self.last = seq
            return True
        self.late += 1
        return False

    def reset(self) -> None:
        """Forget the position (a stream ended and may start again from any number)."""
        self.last = None

    @property
    def lost(self) -> int:
        return max(self.gaps - self.late, 0)


@dataclass
class StreamCounters:
    """Per-topic sequence trackers plus a count of undecodable messages."""

    streams: dict[str, SequenceTracker] = field(default_factory=dict)
    malformed: int = 0
    last_error: str = ""

    def observe(self, topic: str, seq: int) -> bool:
        return self.streams.setdefault(topic, SequenceTracker()).observe(seq)

    def bad(self, message: str) -> None:
        self.malformed += 1
        self.last_error = message

    def summary(self) -> dict:
        return {"malformed": self.malformed, "last_error": self.last_error,
                "streams": {t: {"received": s.received, "lost": s.lost, "late": s.late}
                            for t, s in self.streams.items()}}
