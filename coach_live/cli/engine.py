"""``coach-live engine``: the comparison engine process (frames in, feedback out, over ZeroMQ)."""

from __future__ import annotations

import argparse
import dataclasses
from typing import TYPE_CHECKING

from ..errors import ConfigError
from ..runtime import stop_on_signals
from ..runtime.session_config import MAX_LAG, SessionConfig, check_lag, load_session_config

if TYPE_CHECKING:
    from ..engine.config import EngineConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--expert", metavar="NAME|FILE",
                        help="default expert (a stored expert's name or an expert file)")
    parser.add_argument("--config", metavar="TOML", help="session config (endpoints, keys, experts per performer)")
    parser.add_argument("--engine", metavar="NAME",
                        help="which of the session config's [[engines]] this process is (its performers "
                             "and control endpoint); needed when the config has several")
    parser.add_argument("--frames", metavar="EP", help="frame input endpoint (bound unless --connect-frames; "
                        "default: the config's frames endpoint, or with [broker] enabled the broker's back end, connected)")
    parser.add_argument("--feedback", metavar="EP", help="feedback output endpoint (bound unless --connect-feedback; "
                        "default: the config's feedback endpoint, or with [broker] enabled the broker's front end, connected)")
    parser.add_argument("--control", metavar="EP", help="control (REQ/REP, JSON) endpoint, bound")
    parser.add_argument("--connect-frames", action="store_true",
                        help="connect the frame input instead of binding it (e.g. to a broker's back end)")
    parser.add_argument("--connect-feedback", action="store_true",
                        help="connect the output instead of binding it (e.g. to a broker's front end)")
    parser.add_argument("--expert-dir", action="append", default=[], metavar="FOLDER",
                        help="a folder whose files the control command load_expert may read (repeatable; "
                             "stored experts are always allowed)")
    parser.add_argument("--stale-after", type=float, metavar="S",
                        help="drop (and count) feedback whose frame is older than S seconds when it would "
                             "be published (default 0.25; 0: publish every output)")
    parser.add_argument("--capture-s", type=float, default=None, metavar="S",
                        help="seconds of each performer's raw frames kept for capture_expert "
                             "(default 120, at most 600; at most 64 MB per performer)")
    parser.add_argument("--lag", type=int, default=None, metavar="N",
                        help=f"fixed-lag smoothing: each match is decided N output frames later, from a "
                             f"backtrack over them; adds N / the expert's rate of latency (0..{MAX_LAG}, "
                             "default 3; docs/latency.md)")
    parser.add_argument("--no-mirror", action="store_true",
                        help="do not republish received frames on the output socket (implied by --connect-frames)")


def run(args: argparse.Namespace) -> int:
    cfg = load_session_config(args.config)
    spec = cfg.engine_named(args.engine)
    config = _engine_config(cfg, args.lag)
    from ..runtime.bus import defer_io_threads
    from ..runtime.engine_proc import EngineProcess

    defer_io_threads()  # before the engine's sockets: its sends stop handing its core to ZeroMQ
    frames, feedback, connect_frames, connect_feedback = _meeting_points(cfg, args)
    stop = stop_on_signals()
    engine = EngineProcess(
        args.expert or cfg.expert, name=spec.name, serves=spec.performers,
        # the experts of this engine's performers only: each engine of a team loads its own
        performers={pid: e for pid, e in cfg.performers.items() if spec.performers is None or pid in spec.performers},
        placements=cfg.placements,
        config=config, limits=cfg.engine_limits,
        frames=frames, feedback=feedback, control=args.control or cfg.control_endpoint(spec),
        frames_bind=not connect_frames, feedback_bind=not connect_feedback, server_keys=cfg.server_keys(),
        client_keys=cfg.client_keys(), expert_dirs=[*cfg.expert_dirs, *args.expert_dir],
        stale_after_s=_stale_limit(args.stale_after if args.stale_after is not None else cfg.stale_after_s),
        capture_s=_capture_seconds(args.capture_s if args.capture_s is not None else cfg.capture_s),
        # behind a broker the frames are already where every subscriber is; mirroring would loop
        mirror_frames=not (args.no_mirror or connect_frames))
    eps = engine.endpoints()
    serves = "" if spec.performers is None else f", serving {', '.join(spec.performers)}"
    print(f"coach-live engine: frames {eps['frames']}, feedback {eps['feedback']}, "
          f"control {eps['control']}, lag {engine.config.lag} frames{serves}", flush=True)
    engine.run(stop)
    return 0


def _meeting_points(cfg: SessionConfig, args: argparse.Namespace) -> tuple[str, str, bool, bool]:
    """Frame input and output endpoints, and whether each connects: the flags, else the config's
    own (bound), or with ``[broker]`` enabled the broker's back and front ends (connected), where
    a session's drivers and subscribers meet every engine, one on another host too."""
    if cfg.broker:
        frames, feedback, connect = cfg.endpoints["broker_backend"], cfg.endpoints["broker_frontend"], True
    else:
        frames, feedback, connect = cfg.endpoints["frames"], cfg.endpoints["feedback"], False
    return (args.frames or frames, args.feedback or feedback,
            args.connect_frames or (connect and not args.frames), args.connect_feedback or (connect and not args.feedback))


def _engine_config(cfg: SessionConfig, lag: int | None) -> EngineConfig:
    """The session config's engine settings with ``--lag`` (when given) over its ``[engine] lag``."""
    from ..engine.config import EngineConfig

    config = cfg.engine_config() or EngineConfig()
    return config if lag is None else dataclasses.replace(config, lag=check_lag(lag, "--lag"))


def _capture_seconds(value: float | None) -> float:
    """``--capture-s`` / ``[engine] capture_s``: None is the engine's default; one out of
    (0, 600] s is a one-line error."""
    from ..engine.capture import CAPTURE_S, check_capture_seconds

    return CAPTURE_S if value is None else check_capture_seconds(value, "--capture-s")


def _stale_limit(value: float | None) -> float | None:
    """``--stale-after`` (else ``[engine] stale_after_s``): None (neither given) is the engine's
    default, 0 turns the check off."""
    from ..runtime.engine_proc import STALE_AFTER_S

    if value is None:
        return STALE_AFTER_S
    if value == 0:
        return None
    if not 0 < value < float("inf"):
        raise ConfigError(f"--stale-after {value!r} is invalid; use a positive number of seconds, or 0 for no limit")
    return value
