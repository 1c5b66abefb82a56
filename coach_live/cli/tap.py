"""``coach-live tap``: print live messages and their rates (like candump)."""

from __future__ import annotations

import argparse

from ..runtime import stop_on_signals
from ..runtime.session_config import load_session_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--connect", action="append", metavar="EP",
                        help="endpoint to subscribe at (repeatable; default: the engine's output)")
    parser.add_argument("--topic", action="append", metavar="PREFIX",
                        help="only topics starting with PREFIX, e.g. feedback/p1 (repeatable)")
    parser.add_argument("--count", type=int, metavar="N", help="stop after N messages")
    parser.add_argument("--quiet", action="store_true", help="print only the once-a-second rate lines")
    parser.add_argument("--config", metavar="TOML", help="session config (endpoints, keys)")


def run(args: argparse.Namespace) -> int:
    cfg = load_session_config(args.config)
    from ..runtime.tap import Tap

    stop = stop_on_signals()
    tap = Tap(args.connect or [cfg.subscribe_at], args.topic or ("",), keys=cfg.client_keys())
    tap.run(lambda line: print(line, flush=True), stop, count=args.count, quiet=args.quiet)
    return 0
