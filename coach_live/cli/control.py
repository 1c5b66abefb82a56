"""``coach-live control reset-heading|recalibrate|capture-expert``: ask a performer's driver,
through the running engine, to re-zero the heading or to restart its calibration; or have the
engine store a performer's last repetition (or a marked span) as a named expert.

The request goes to the engine's control socket (``--control``, default the session config's,
or with ``[[engines]]`` that of the engine serving ``--performer``; its CurveZMQ client keys); the driver commands are forwarded to the driver (docs/protocol.md,
*Commands to drivers*).  One line says what became of it; exit code 2 when the engine refused it,
does not answer within ``--timeout``, or no driver of the performer listens for commands.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from ..errors import CoachLiveError

if TYPE_CHECKING:
    from ..runtime.session_config import SessionConfig

#: The longest wait for the engine's answer (a larger number overflows the socket's timer).
MAX_TIMEOUT_S = 3600.0
#: Action name → (engine command, one-line help).
ACTIONS: dict[str, tuple[str, str]] = {
    "reset-heading": ("reset_heading", "re-zero the heading: the performer faces the calibration direction"),
    "recalibrate": ("recalibrate", "restart the calibration: the performer holds the calibration pose again"),
}


def _segments(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",")]
    if not all(names):
        raise argparse.ArgumentTypeError(f"segments '{text}' has an empty name; write SEG,SEG,... e.g. r_thigh,l_thigh")
    return names


#: The capture action: name, one-line help.
CAPTURE = ("capture-expert", "store a performer's last repetition (or a marked span) as a named expert")


def _endpoint_arguments(p: argparse.ArgumentParser) -> None:
    from ..runtime.bus import CONTROL_ENDPOINT

    p.add_argument("--config", metavar="SESSION.toml", help="session config: control endpoint and CurveZMQ keys")
    p.add_argument("--control", metavar="EP",
                   help=f"the engine's control endpoint (default: the session config's, else {CONTROL_ENDPOINT})")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="seconds to wait for the engine's answer (default 5)")


def _capture_arguments(p: argparse.ArgumentParser) -> None:
    p.set_defaults(cmd="capture_expert")
    p.add_argument("--performer", required=True, metavar="ID", help="the performer whose take is stored")
    p.add_argument("--name", required=True, help="name to store it under (letters, digits, _ . -)")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--rep", type=int, default=None, metavar="N",
                       help="repetition N of the performer's current stream (default: the last completed)")
    which.add_argument("--from", dest="start", type=float, default=None, metavar="S",
                       help="start of a marked span instead, s on the feedback's clock: the time_s of the "
                            "engine's repetition events and feedback (coach-live record, or the report)")
    p.add_argument("--to", dest="stop", type=float, default=None, metavar="S", help="end of the marked span")
    p.add_argument("--load", nargs="+", metavar="ID",
                   help="load the new expert for these performers ('all': every one) for their next repetition")
    p.add_argument("--force", action="store_true", help="replace an expert of the same name")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    for name, (cmd, helptext) in ACTIONS.items():
        p = sub.add_parser(name, help=helptext, description=helptext)
        p.set_defaults(cmd=cmd)
        p.add_argument("--performer", metavar="ID",
                       help="the performer whose driver is asked (default: every performer streaming to the engine)")
        if cmd == "reset_heading":
            p.add_argument("--segments", type=_segments, metavar="SEG,SEG,...",
                           help="align only these sensor segments with the pelvis, e.g. r_thigh,l_thigh "
                                "(default: turn the whole body)")
        _endpoint_arguments(p)
    p = sub.add_parser(CAPTURE[0], help=CAPTURE[1], description=CAPTURE[1])
    _capture_arguments(p)
    _endpoint_arguments(p)


def _capture_request(args: argparse.Namespace) -> dict:
    """The ``capture_expert`` request of the command line (a span needs both ends)."""
    request: dict = {"cmd": "capture_expert", "performer": args.performer, "name": args.name,
                     "overwrite": args.force}
    if (args.start is None) != (args.stop is None):
        raise CoachLiveError("a marked span needs both --from and --to (s, on the feedback's clock)")
    if args.start is not None:
        request.update(start_s=args.start, end_s=args.stop)
    elif args.rep is not None:
        request["rep"] = args.rep
    if args.load:
        request["load"] = "all" if args.load == ["all"] else args.load
    return request


def _captured(reply: dict) -> str:
    """One line for the engine's reply to ``capture_expert`` (CoachLiveError when refused)."""
    if not reply.get("ok"):
        raise CoachLiveError(f"capture refused: {reply.get('error', 'no reason given')}")
    what = "span" if reply.get("rep") is None else f"repetition {reply['rep']}"
    loaded = f"; loaded for {', '.join(map(str, reply['loaded']))}" if reply.get("loaded") else ""
    return (f"stored expert '{reply['expert']}': {what}, {reply['start_s']:.3f}-{reply['end_s']:.3f} s, "
            f"{reply['frames']} frames at {reply['rate_hz']:g} Hz -> {reply['path']}{loaded}")


def _control_endpoint(cfg: SessionConfig, performer: str | None) -> str:
    """The control endpoint of the engine serving ``performer`` (the session config's
    ``[[engines]]`` shard the performers; without them there is one engine)."""
    if not cfg.sharded:
        return cfg.control_endpoint(cfg.engines[0])
    if performer is None:
        raise CoachLiveError(f"{cfg.path} shards the performers across engines "
                             f"{', '.join(e.name for e in cfg.engines)}; name the performer: --performer ID")
    engine = cfg.engine_for(performer)
    if engine is None:
        raise CoachLiveError(f"no engine of {cfg.path} serves performer {performer!r}; "
                             f"its [[engines]] serve {', '.join(p for e in cfg.engines for p in e.performers or ())}")
    return cfg.control_endpoint(engine)


def run(args: argparse.Namespace) -> int:
    from ..runtime.control import ControlClient, driver_command_outcome
    from ..runtime.session_config import load_session_config

    if not getattr(args, "action", None):
        raise CoachLiveError("name an action: reset-heading or recalibrate (driver commands), or capture-expert "
                             "(e.g. 'coach-live control reset-heading --performer p1')")
    if not 0 < args.timeout <= MAX_TIMEOUT_S:
        raise CoachLiveError(f"--timeout {args.timeout:g} is invalid; give a positive number of seconds "
                             f"(at most {MAX_TIMEOUT_S:g})")
    cfg = load_session_config(args.config)
    if args.cmd == "capture_expert":
        request = _capture_request(args)
    else:
        request = {"cmd": args.cmd}
        if args.performer is not None:
            request["performer"] = args.performer
        if getattr(args, "segments", None):
            request["segments"] = args.segments
    with ControlClient(args.control or _control_endpoint(cfg, args.performer), keys=cfg.client_keys()) as client:
        reply = client.request(request, args.timeout)
    if args.cmd == "capture_expert":
        print(_captured(reply))
        return 0
    delivered, text = driver_command_outcome(args.cmd, reply)
    if not delivered and reply.get("ok"):
        raise CoachLiveError(f"{text}: is the driver running, with --commands naming this engine's output "
                             "endpoint (its session config's feedback endpoint by default)?")
    if not delivered:
        raise CoachLiveError(text)
    print(f"{text}; the driver reports the outcome as last_command in its status "
          "(status/drive-<name> on the engine's output)")
    return 0
