"""``coach-live control reset-heading|recalibrate``: ask a performer's driver, through the running
engine, to re-zero the heading or to restart its calibration.

The request goes to the engine's control socket (``--control``, default the session config's;
its CurveZMQ client keys), which forwards it to the driver (docs/protocol.md, *Commands to
drivers*).  One line says what became of it; exit code 2 when the engine refused it, does not
answer within ``--timeout``, or no driver of the performer listens for commands.
"""

from __future__ import annotations

import argparse

from ..errors import CoachLiveError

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


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ..runtime.bus import CONTROL_ENDPOINT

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
        p.add_argument("--config", metavar="SESSION.toml", help="session config: control endpoint and CurveZMQ keys")
        p.add_argument("--control", metavar="EP",
                       help=f"the engine's control endpoint (default: the session config's, else {CONTROL_ENDPOINT})")
        p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                       help="seconds to wait for the engine's answer (default 5)")


def run(args: argparse.Namespace) -> int:
    from ..runtime.control import ControlClient, driver_command_outcome
    from ..runtime.session_config import load_session_config

    if not getattr(args, "action", None):
        raise CoachLiveError("name an action: reset-heading or recalibrate "
                             "(e.g. 'coach-live control reset-heading --performer p1')")
    if not 0 < args.timeout <= MAX_TIMEOUT_S:
        raise CoachLiveError(f"--timeout {args.timeout:g} is invalid; give a positive number of seconds "
                             f"(at most {MAX_TIMEOUT_S:g})")
    cfg = load_session_config(args.config)
    request: dict = {"cmd": args.cmd}
    if args.performer is not None:
        request["performer"] = args.performer
    if getattr(args, "segments", None):
        request["segments"] = args.segments
    with ControlClient(args.control or cfg.endpoints["control"], keys=cfg.client_keys()) as client:
        reply = client.request(request, args.timeout)
    delivered, text = driver_command_outcome(args.cmd, reply)
    if not delivered and reply.get("ok"):
        raise CoachLiveError(f"{text}: is the driver running, with --commands naming this engine's output "
                             "endpoint (its session config's feedback endpoint by default)?")
    if not delivered:
        raise CoachLiveError(text)
    print(f"{text}; the driver reports the outcome as last_command in its status "
          "(status/drive-<name> on the engine's output)")
    return 0
