"""``coach-live record -o SESSION``: append every live message to a session file."""

from __future__ import annotations

import argparse
import sys

from ..runtime import stop_on_signals
from ..runtime.session_config import load_session_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", required=True, metavar="SESSION",
                        help="new session file to write (e.g. take1.session); never overwritten")
    parser.add_argument("--connect", action="append", metavar="EP",
                        help="endpoint to subscribe at (repeatable; default: the engine's output, "
                             "which carries frames too)")
    parser.add_argument("--topic", action="append", metavar="PREFIX",
                        help="record only topics starting with PREFIX (repeatable; default: all)")
    parser.add_argument("--config", metavar="TOML", help="session config (endpoints, keys)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")


def run(args: argparse.Namespace) -> int:
    cfg = load_session_config(args.config)
    from ..runtime.recorder import Recorder

    stop = stop_on_signals()
    rec = Recorder(args.output, args.connect or [cfg.subscribe_at], topics=args.topic or ("",),
                   keys=cfg.client_keys())
    print(f"coach-live record: writing {args.output}", file=sys.stderr, flush=True)
    rec.run(stop, max_s=args.duration)
    s = rec.stats()
    print(f"coach-live record: {s['records']} messages in {s['chunks']} chunks, "
          f"{s['malformed']} malformed", file=sys.stderr)
    return 0
