"""``coach-live replay SESSION``: republish a recording with its timing, as a driver would."""

from __future__ import annotations

import argparse
import sys

from ..runtime import stop_on_signals
from ..runtime.session_config import load_session_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", metavar="SESSION",
                        help="a session file, or any motion file load_motion reads (played as if live)")
    parser.add_argument("--speed", type=float, default=1.0,
                        help="time scale (2 = twice as fast; 0 = as fast as possible)")
    parser.add_argument("--loop", action="store_true", help="start again at the end, until stopped")
    parser.add_argument("--frames", metavar="EP", help="endpoint to publish at (default: the engine's frame input)")
    parser.add_argument("--bind", action="store_true", help="bind the endpoint instead of connecting")
    parser.add_argument("--topic", action="append", metavar="PREFIX",
                        help="republish topics starting with PREFIX (default: frame/ and hello/)")
    parser.add_argument("--performer", metavar="ID", help="performer id for a motion file (default: p1)")
    parser.add_argument("--wait", type=float, default=10.0, metavar="S",
                        help="wait up to S seconds for a subscriber before starting (default 10)")
    parser.add_argument("--config", metavar="TOML", help="session config (endpoints, keys)")


def run(args: argparse.Namespace) -> int:
    cfg = load_session_config(args.config)
    from ..runtime.bus import Publisher, defer_io_threads
    from ..runtime.replay import DEFAULT_TOPICS, load_records, replay

    defer_io_threads()  # it publishes as a driver does
    records = load_records(args.session, args.topic or DEFAULT_TOPICS, args.performer)
    stop = stop_on_signals()
    pub = Publisher(args.frames or (cfg.endpoints["frames"] if args.bind else cfg.publish_at), bind=args.bind,
                    keys=cfg.server_keys() if args.bind else cfg.client_keys(), hwm=100_000)
    try:
        if not pub.wait_subscribed("frame/", args.wait):
            print(f"coach-live replay: nobody subscribed within {args.wait:g} s; publishing anyway",
                  file=sys.stderr)
        sent = replay(records, pub, speed=args.speed, loop=args.loop, stop=stop)
    finally:
        pub.close(2000)
    print(f"coach-live replay: sent {sent} messages", file=sys.stderr)
    return 0
