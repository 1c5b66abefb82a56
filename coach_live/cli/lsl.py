"""``coach-live lsl``: publish live joint centres and feedback as Lab Streaming Layer streams.

Subscribes to the engine's output (frames it mirrors, feedback, repetition events) or any other
endpoint carrying them, and keeps per performer a ``Mocap`` joints outlet, a ``Feedback`` outlet
and a ``Markers`` events outlet, stamped on LSL's clock at capture time, for LabRecorder to
record beside EMG, force plates or eye trackers (layouts: docs/lsl.md).  Before liblsl loads it
checks liblsl's config and refuses one that lets LSL use the network unless ``--allow-network``.
"""

from __future__ import annotations

import argparse
import time

from ..runtime import stop_on_signals
from ..runtime.lsl_streams import add_network_arguments, confine_lsl
from ..runtime.session_config import load_session_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--connect", action="append", metavar="EP",
                        help="endpoint to subscribe at (repeatable; default: the engine's output, the session "
                             "config's feedback endpoint, or its broker's back end)")
    parser.add_argument("--performer", action="append", metavar="ID",
                        help="only this performer (repeatable; default: every performer seen)")
    parser.add_argument("--max-performers", type=int, default=None, metavar="N",
                        help="open outlets for at most N performers; messages of more are counted 'refused' "
                             "(default: the engine's limit, 64)")
    parser.add_argument("--prefix", default="coach_live",
                        help="first part of the stream names, PREFIX/<performer>/joints (default coach_live)")
    parser.add_argument("--config", metavar="TOML", help="session config (endpoints, keys)")
    add_network_arguments(parser)


def status_line(summary: dict) -> str:
    """The bridge's counters as one readable line."""
    performers = ", ".join(summary["performers"]) or "none"
    return (f"{summary['frames']} frames, {summary['feedback']} feedback, {summary['events']} events pushed to "
            f"{summary['outlets']} outlets (performers: {performers}); skipped {summary['skipped']}, refused "
            f"{summary['refused']}, dropped {summary['dropped']}, malformed {summary['malformed']}, "
            f"lost {summary['lost']}")


def run(args: argparse.Namespace) -> int:
    from ..errors import CoachLiveError

    if not args.prefix or "/" in args.prefix:
        raise CoachLiveError(f"--prefix {args.prefix!r}: give a non-empty name without '/'")
    print(f"lsl: {confine_lsl(args.allow_network, args.lsl_config)}", flush=True)   # before liblsl loads
    from ..runtime.lsl_outlet import LslBridge

    cfg = load_session_config(args.config)
    endpoints = args.connect or [cfg.subscribe_at]
    stop = stop_on_signals()
    bridge = LslBridge(endpoints, keys=cfg.client_keys(), prefix=args.prefix, performers=args.performer,
                       max_performers=args.max_performers)
    print(f"lsl: bridging {', '.join(endpoints)} to LSL streams {args.prefix}/<performer>/joints|feedback|events",
          flush=True)
    next_line = time.monotonic() + 5.0

    def report() -> None:
        nonlocal next_line
        if time.monotonic() >= next_line:
            next_line = time.monotonic() + 5.0
            print(f"lsl: {status_line(bridge.summary())}", flush=True)

    try:
        bridge.run(stop, on_message=report)
    finally:
        print(f"lsl: {status_line(bridge.summary())}", flush=True)
        bridge.close()
    return 0
