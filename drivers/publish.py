"""Connect a driver to the bus: the one publishing loop every ``coach-live drive`` command uses.

A driver process announces its joint names (``hello/<performer>``) at the start and whenever
they change, publishes every frame on ``frame/<performer>``, its health on ``status/<name>``
once a second, and ``end`` when it stops, so the engine can flush that performer's stream.
"""

from __future__ import annotations

import argparse
import signal
import threading
from typing import TYPE_CHECKING, Callable, TypeVar

from .base import Driver

if TYPE_CHECKING:
    from coach_live.runtime.bus import Publisher

T = TypeVar("T")


def add_publisher_arguments(parser: argparse.ArgumentParser, *, bind: bool = True) -> None:
    """The options every driver shares for where its frames go: ``--frames``, ``--config``
    (session config: endpoint and CurveZMQ keys) and, where the driver offers it, ``--bind``."""
    parser.add_argument("--frames", default=None, metavar="EP",
                        help="ZeroMQ endpoint to publish frame/<performer> on (default: the session config's, "
                             "else tcp://127.0.0.1:5560)")
    parser.add_argument("--config", metavar="SESSION.toml",
                        help="session config: frames endpoint and CurveZMQ keys ([security] keys_dir)")
    if bind:
        parser.add_argument("--bind", action="store_true", help="bind the frames endpoint instead of connecting")


def open_frames_publisher(args: argparse.Namespace) -> "Publisher":
    """The publisher for ``--frames`` (default: the ``--config`` session's frames endpoint), with that
    session's CurveZMQ keys (server keys with ``--bind``); refuses a non-loopback endpoint without
    keys.  Opened before the device is touched, so a bad endpoint or missing keys stop the driver first."""
    from coach_live.runtime.bus import Publisher
    from coach_live.runtime.session_config import load_session_config

    cfg = load_session_config(getattr(args, "config", None))
    bind = bool(getattr(args, "bind", False))
    return Publisher(args.frames or cfg.endpoints["frames"], bind=bind,
                     keys=cfg.server_keys() if bind else cfg.client_keys())


def open_with_publisher(args: argparse.Namespace, open_device: Callable[[], T]) -> "tuple[Publisher, T]":
    """:func:`open_frames_publisher`, then ``open_device()``: a bad endpoint, config or missing
    keys stop the driver before the device is touched, and the publisher is closed again when
    opening the device fails."""
    pub = open_frames_publisher(args)
    try:
        return pub, open_device()
    except BaseException:
        pub.close()
        raise


def publish_frames(driver: Driver, pub: "Publisher", performer_id: str,
                   stop: threading.Event | None = None) -> None:
    """Run ``driver`` until ``stop`` (or Ctrl-C, or SIGTERM when run in the main thread), publishing
    hello, frames, status and end on ``pub``.

    ``pub`` is closed at the end.  SIGTERM ends the loop like ``stop`` so that ``end`` still goes
    out and the engine flushes this performer's stream.
    """
    stop = stop or threading.Event()
    announced: list[tuple[str, ...]] = []
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set()) if in_main else None

    def sink(frame) -> None:
        if not announced or announced[-1] != frame.joints:
            announced.append(frame.joints)
            pub.send_hello(performer_id, frame.joints, source=driver.source_kind)
        pub.send_frame(frame)

    try:
        driver.run(sink, lambda status: pub.send_status(f"drive-{driver.name}", status), stop)
    except KeyboardInterrupt:
        stop.set()
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, previous)
        if announced:
            pub.send_end(performer_id)
        pub.close()
