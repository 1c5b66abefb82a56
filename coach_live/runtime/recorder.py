"""The recorder process: subscribe to everything, append it to a session file.

Messages are stored undecoded (the exact bytes), each with its receive time; the buffer goes to
disk as one chunk at least every ``flush_s`` (default 50 ms, within the 100 ms promise), so a
crash of the recorder or of any other process loses at most that much.  Undecodable messages are
still recorded (a session is evidence) but counted.

By default the recorder connects to the engine's output, where the engine also republishes
every frame it received; with a broker it connects to the broker's back end.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Sequence

from ..io.session import SessionWriter
from .bus import Subscriber
from .security import CurveKeys
from .stats import RateMeter

FLUSH_S = 0.05


class Recorder:
    """Receives from ``endpoints`` (connect, or ``bind``) and writes ``path``."""

    def __init__(self, path: str | Path, endpoints: str | Sequence[str], *, topics: Sequence[str] = ("",),
                 bind: bool = False, keys: CurveKeys | None = None, flush_s: float = FLUSH_S) -> None:
        self.writer = SessionWriter(path, {"endpoints": [endpoints] if isinstance(endpoints, str)
                                           else list(endpoints), "topics": list(topics)})
        self.sub = Subscriber(endpoints, topics, bind=bind, keys=keys, hwm=100_000)
        self.flush_s = flush_s
        self.rate = RateMeter()

    def stats(self) -> dict:
        return {"process": "recorder", "path": str(self.writer.path), "records": self.writer.records
                + self.writer.pending, "chunks": self.writer.chunks, "rate": round(self.rate.rate, 1),
                **self.sub.counters.summary()}

    def run(self, stop: threading.Event, max_s: float | None = None) -> None:
        """Record until ``stop`` is set (or ``max_s`` seconds pass), then flush and close."""
        end = None if max_s is None else time.monotonic() + max_s
        next_flush = None
        try:
            while not stop.is_set() and (end is None or time.monotonic() < end):
                now = time.monotonic()
                wait = 0.1 if next_flush is None else max(next_flush - now, 0.0)
                data = self.sub.recv_raw(wait)
                now = time.monotonic()
                if data is not None:
                    self.writer.write(time.monotonic_ns(), data)
                    self.rate.tick()
                    self.sub.note(data)
                    if next_flush is None:
                        next_flush = now + self.flush_s
                if next_flush is not None and now >= next_flush:
                    self.writer.flush()
                    next_flush = None
        finally:
            self.close()

    def close(self) -> None:
        self.writer.close()
        self.sub.close()
