"""``coach-live engine``: the comparison engine process (frames in, feedback out, over ZeroMQ)."""

from __future__ import annotations

import argparse

from ..runtime import stop_on_signals
from ..runtime.session_config import load_session_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--expert", metavar="NAME|FILE",
                        help="default expert (a stored expert's name or an expert file)")
    parser.add_argument("--config", metavar="TOML", help="session config (endpoints, keys, experts per performer)")
    parser.add_argument("--frames", metavar="EP", help="frame input endpoint (bound unless --connect-frames)")
    parser.add_argument("--feedback", metavar="EP", help="feedback output endpoint (bound unless --connect-feedback)")
    parser.add_argument("--control", metavar="EP", help="control (REQ/REP, JSON) endpoint, bound")
    parser.add_argument("--connect-frames", action="store_true",
                        help="connect the frame input instead of binding it (e.g. to a broker's back end)")
    parser.add_argument("--connect-feedback", action="store_true",
                        help="connect the output instead of binding it (e.g. to a broker's front end)")
    parser.add_argument("--no-mirror", action="store_true",
                        help="do not republish received frames on the output socket (implied by --connect-frames)")


def run(args: argparse.Namespace) -> int:
    cfg = load_session_config(args.config)
    from ..runtime.engine_proc import EngineProcess

    stop = stop_on_signals()
    engine = EngineProcess(
        args.expert or cfg.expert, performers=cfg.performers, placements=cfg.placements,
        config=cfg.engine_config(), limits=cfg.engine_limits,
        frames=args.frames or cfg.endpoints["frames"], feedback=args.feedback or cfg.endpoints["feedback"],
        control=args.control or cfg.endpoints["control"], frames_bind=not args.connect_frames,
        feedback_bind=not args.connect_feedback, server_keys=cfg.server_keys(),
        client_keys=cfg.client_keys(),
        # behind a broker the frames are already where every subscriber is; mirroring would loop
        mirror_frames=not (args.no_mirror or args.connect_frames))
    eps = engine.endpoints()
    print(f"coach-live engine: frames {eps['frames']}, feedback {eps['feedback']}, "
          f"control {eps['control']}", flush=True)
    engine.run(stop)
    return 0
