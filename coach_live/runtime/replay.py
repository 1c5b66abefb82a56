"""Replay: republish a recorded session (or any motion file) with its recorded timing.

Like a driver, the replay connects a publisher to the engine's frame endpoint and sends the
recorded bytes, restamped with this host's clock (capture and send time = now, so latency
statistics stay meaningful).  Timing follows the recorded receive times divided by ``speed``
(``speed <= 0``: as fast as possible).  At the end of every pass each performer's stream is
closed with an end-of-stream message, which makes the engine flush its comparator: a replay of
a whole recording gives exactly the offline comparison.  With ``loop`` the passes repeat.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Iterator, Sequence

from .. import wire
from ..errors import DecodeError
from ..io.session import SUFFIX, SessionReader
from .bus import Publisher

#: What a replay republishes by default: the input side of a session.
DEFAULT_TOPICS = ("frame/", "hello/")


def session_records(path: str | Path, topics: Sequence[str] = DEFAULT_TOPICS) -> list[tuple[int, bytes]]:
    """(recorded time ns, bytes) of the session's messages whose topic starts with one of ``topics``;
    driver commands (``command/``) never, whatever ``topics`` says."""
    out = []
    for t_ns, data in SessionReader.open(path).records():
        try:
            topic, kind, _seq, _flags = wire.peek(data)
        except DecodeError:  # recorded as evidence, but never republished
            continue
        if kind == "command":  # an operator's past command must never reach a live driver again
            continue
        if topic.startswith(tuple(topics)):
            out.append((t_ns, data))
    return out


def motion_records(path: str | Path, performer: str | None = None) -> list[tuple[int, bytes]]:
    """A motion file (any format ``load_motion`` reads) as the frames a driver would have sent."""
    from ..io import load_motion

    motion = load_motion(path)
    pid = performer or motion.performer_id
    out = [(0, wire.encode_hello(pid, motion.joints, rate_hz=motion.rate_hz, source="replay"))]
    for frame in motion.frames(pid):
        frame.source = "replay"
        out.append((round(frame.time_s * 1e9), wire.encode_frame(frame)))
    return out


def load_records(path: str | Path, topics: Sequence[str] = DEFAULT_TOPICS,
                 performer: str | None = None) -> list[tuple[int, bytes]]:
    """Records of a session file, or of any other motion file played as if live."""
    if Path(path).suffix == SUFFIX:
        return session_records(path, topics)
    return motion_records(path, performer)


def _paced(records: list[tuple[int, bytes]], speed: float, stop: threading.Event) -> Iterator[bytes]:
    """The records' bytes, each released at its recorded time (scaled by ``speed``)."""
    if not records:
        return
    t0 = records[0][0]
    start = time.perf_counter_ns()
    for t_ns, data in records:
        if stop.is_set():
            return
        if speed > 0:
            due = start + (t_ns - t0) / speed
            while (left := due - time.perf_counter_ns()) > 0:
                if left > 2_000_000:
                    time.sleep((left - 1_000_000) / 1e9)
                elif stop.is_set():
                    return
        yield data


def replay(records: list[tuple[int, bytes]], pub: Publisher, *, speed: float = 1.0, loop: bool = False,
           stop: threading.Event | None = None) -> int:
    """Publish ``records`` on ``pub`` (once, or until ``stop`` with ``loop``); returns messages sent."""
    stop = stop or threading.Event()
    sent = 0
    while not stop.is_set():
        open_streams: set[str] = set()
        for data in _paced(records, speed, stop):
            topic, kind, _seq, _flags = wire.peek(data)
            now = time.monotonic_ns()
            pub.send_raw(wire.restamp(data, capture_ns=now if kind == "frame" else None, send_ns=now))
            sent += 1
            pid = topic.partition("/")[2]
            if kind == "frame":
                open_streams.add(pid)
            elif kind == "end":
                open_streams.discard(pid)
        for pid in sorted(open_streams):
            pub.send_end(pid)
            sent += 1
        if not loop:
            break
    return sent
