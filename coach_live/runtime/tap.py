"""The tap: print live messages and per-topic rates, like ``candump`` for a coaching lab.

One line per message (topic, sequence, kind-specific summary, latency since capture where the
message carries a capture time, size), and once a second a line of message rates per topic.
Undecodable messages are printed as such and counted, never fatal.
"""

from __future__ import annotations

import threading
import time
from typing import Callable, Sequence

from .. import wire
from ..errors import DecodeError
from .bus import Subscriber
from .security import CurveKeys
from .stats import RateMeter


def describe(msg: wire.Message, now_ns: int) -> str:
    """One line about a decoded message."""
    b = msg.body
    if msg.kind == "frame":
        what = f"t={b.time_s:.4f}s joints={len(b.joints)} valid={int(b.valid.sum())} src={msg.source}"
    elif msg.kind == "feedback":
        what = (f"frame={b.frame} expert={b.expert_frame} rep={b.rep_id} "
                f"max_dist={float(b.distance.max()) if len(b.distance) else 0:.3f}m "
                f"arrows={sum(a.visible for a in b.arrows)}" + (f" '{b.directive}'" if b.directive else ""))
    elif msg.kind == "event":
        what = f"rep {b.rep_id} {b.kind} t={b.time_s:.3f}s" + (f" score={b.score:.3f}" if b.score is not None else "")
    elif msg.kind == "status":
        keys = ("fps", "latency_p50_ms", "latency_p99_ms", "lost", "malformed", "last_command")
        what = " ".join(f"{k}={b[k]}" for k in keys if k in b) or ",".join(sorted(b))[:80]
    elif msg.kind == "hello":
        what = f"joints={len(b.get('joints', []))} units={b.get('units')} rate={b.get('rate_hz')}"
    elif msg.kind == "command":
        b = b if isinstance(b, dict) else {}
        segments = b.get("segments")
        what = f"op={str(b.get('op'))[:40]}" + (
            f" segments={','.join(map(str, segments))}" if isinstance(segments, list) and segments else "")
    else:
        what = "end of stream"
    lat = f" lat={(now_ns - msg.capture_ns) / 1e6:.3f}ms" if msg.capture_ns > 0 else ""
    return f"{msg.topic:<20} #{msg.seq:<7} {msg.kind:<8} {what}{lat} {msg.size}B"


class Tap:
    """Subscribes to ``topics`` at ``endpoints`` and writes lines to ``out``."""

    def __init__(self, endpoints: str | Sequence[str], topics: Sequence[str] = ("",), *,
                 keys: CurveKeys | None = None, bind: bool = False) -> None:
        self.sub = Subscriber(endpoints, topics, keys=keys, bind=bind, hwm=100_000)
        self.rates: dict[str, RateMeter] = {}
        self.malformed = 0
        self.seen = 0

    def run(self, out: Callable[[str], None], stop: threading.Event, *, count: int | None = None,
            quiet: bool = False) -> None:
        """Print until ``stop``, or after ``count`` messages; ``quiet`` prints only the rate lines."""
        next_rates = time.monotonic() + 1.0
        try:
            while not stop.is_set() and (count is None or self.seen < count):
                data = self.sub.recv_raw(0.1)
                now = time.monotonic_ns()
                if data is not None:
                    self.seen += 1
                    try:
                        msg = wire.decode(data)
                    except DecodeError as exc:
                        self.malformed += 1
                        if not quiet:
                            out(f"{time.time():.6f} MALFORMED {len(data)}B: {exc}")
                    else:
                        self.rates.setdefault(msg.topic, RateMeter()).tick()
                        if not quiet:
                            out(f"{time.time():.6f} {describe(msg, now)}")
                if time.monotonic() >= next_rates and self.rates:
                    for meter in self.rates.values():
                        meter.tick(0)
                    out("-- rates: " + "  ".join(f"{t} {m.rate:.1f}/s" for t, m in sorted(self.rates.items()))
                        + (f"  malformed {self.malformed}" if self.malformed else ""))
                    next_rates = time.monotonic() + 1.0
        finally:
            self.sub.close()
