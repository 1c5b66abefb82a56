"""``coach-live osc --to HOST:PORT``: send live directives, scores and timing as OSC messages.

Subscribes to the engine's output (or ``--connect`` endpoints) and sends each performer's
feedback to one UDP target, rate-limited per address (:mod:`coach_live.runtime.osc_out`;
address space in ``docs/osc.md``).  The target must be on this machine unless
``--allow-remote`` is given: OSC is unauthenticated UDP.
"""

from __future__ import annotations

import argparse
import sys

from ..runtime import stop_on_signals
from ..runtime.session_config import load_session_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ..runtime.osc_out import DEFAULT_MAX_RATE_HZ, DEFAULT_PORT, DEFAULT_REFRESH_S

    parser.add_argument("--to", default=f"127.0.0.1:{DEFAULT_PORT}", metavar="HOST:PORT",
                        help=f"where to send (default 127.0.0.1:{DEFAULT_PORT})")
    parser.add_argument("--performer", action="append", metavar="ID",
                        help="only this performer (repeatable; default: every performer)")
    parser.add_argument("--connect", action="append", metavar="EP",
                        help="endpoint to subscribe at (repeatable; default: the engine's output)")
    parser.add_argument("--max-rate", type=float, default=DEFAULT_MAX_RATE_HZ, metavar="HZ",
                        help=f"most messages per second per address (default {DEFAULT_MAX_RATE_HZ:g})")
    parser.add_argument("--refresh", type=float, default=DEFAULT_REFRESH_S, metavar="S",
                        help=f"resend unchanged values every S seconds, 0 never (default {DEFAULT_REFRESH_S:g})")
    parser.add_argument("--no-bundles", action="store_true", help="send single messages, not OSC bundles")
    parser.add_argument("--allow-remote", action="store_true",
                        help="allow a target on another machine (OSC is unauthenticated UDP)")
    parser.add_argument("--count", type=int, metavar="N", help="stop after N feedback and event messages")
    parser.add_argument("--config", metavar="TOML", help="session config (endpoints, keys)")


def run(args: argparse.Namespace) -> int:
    from ..runtime.osc_out import OscBridge, parse_target

    target = parse_target(args.to, allow_remote=args.allow_remote)
    if not target.loopback:
        print(f"coach-live osc: warning: sending unauthenticated OSC over UDP to {args.to}; anyone on "
              "that network can read these messages or send forged ones to the receiver", file=sys.stderr)
    cfg = load_session_config(args.config)
    stop = stop_on_signals()
    bridge = OscBridge(args.connect or [cfg.subscribe_at], target, args.performer or (),
                       keys=cfg.client_keys(), max_rate_hz=args.max_rate, refresh_s=args.refresh,
                       bundles=not args.no_bundles)
    print(f"osc: {', '.join(args.connect or [cfg.subscribe_at])} -> {args.to}", flush=True)
    bridge.run(stop, count=args.count)
    s = bridge.stats
    print(f"osc: {s.feedback} feedback and {s.events} event messages in, {s.messages} OSC messages out in "
          f"{s.datagrams} datagrams ({s.held} values merged by the rate limit); malformed {s.malformed}, "
          f"send errors {s.send_errors}", flush=True)
    return 0
