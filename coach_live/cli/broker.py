"""``coach-live broker``: an XSUB/XPUB proxy where drivers, the engine and viewers meet."""

from __future__ import annotations

import argparse
import sys

from ..runtime import stop_on_signals
from ..runtime.session_config import load_session_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frontend", metavar="EP", help="where publishers connect (default tcp://127.0.0.1:5570)")
    parser.add_argument("--backend", metavar="EP", help="where subscribers connect (default tcp://127.0.0.1:5571)")
    parser.add_argument("--config", metavar="TOML", help="session config (endpoints, keys)")


def run(args: argparse.Namespace) -> int:
    cfg = load_session_config(args.config)
    from ..runtime.broker import Broker
    from ..runtime.bus import defer_io_threads

    defer_io_threads()  # before the broker's sockets (as every process that forwards or publishes)
    stop = stop_on_signals()
    frontend = args.frontend or cfg.endpoints["broker_frontend"]
    backend = args.backend or cfg.endpoints["broker_backend"]
    broker = Broker(frontend, backend, keys=cfg.server_keys())
    print(f"coach-live broker: publishers -> {frontend}, subscribers -> {backend}", file=sys.stderr, flush=True)
    broker.run(stop)
    print(f"coach-live broker: forwarded {broker.forwarded} messages", file=sys.stderr)
    return 0
