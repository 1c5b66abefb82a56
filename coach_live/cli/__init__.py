"""The ``coach-live`` command: one entry point, one small module per subcommand.

Each subcommand module defines ``add_arguments(parser)`` and ``run(args) -> int``.  Modules are
imported lazily so that a missing optional library (say, hidapi) only affects the commands
that need it.  User mistakes (:class:`~coach_live.errors.CoachLiveError`) print one line and
exit with code 2; Ctrl-C exits with 130.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from typing import Sequence

from ..errors import CoachLiveError

#: name → (module, one-line help).
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "inspect": ("coach_live.cli.inspect", "describe a recording: rate, frames, joints, marker set, gaps"),
    "convert": ("coach_live.cli.convert", "write a recording's joint centres as CSV, npz, TRC or C3D"),
    "expert": ("coach_live.cli.expert", "add, list, show or remove stored experts"),
    "compare": ("coach_live.cli.compare", "compare a learner recording with an expert, offline"),
    "engine": ("coach_live.cli.engine", "run the comparison engine process (ZeroMQ)"),
    "record": ("coach_live.cli.record", "record every live message into a session file"),
    "replay": ("coach_live.cli.replay", "republish a recorded session with its timing"),
    "broker": ("coach_live.cli.broker", "run an XSUB/XPUB proxy where drivers and viewers meet"),
    "tap": ("coach_live.cli.tap", "print live messages and their rates"),
    "control": ("coach_live.cli.control", "ask a performer's driver, through the engine, to reset heading or recalibrate"),
    "keys": ("coach_live.cli.keys", "generate CurveZMQ key pairs"),
    "drive": ("coach_live.cli.drive", "run a device driver (natnet, qtm, mvn, lsl, xbus, joycon, dualsense)"),
    "simulate": ("coach_live.cli.simulate", "run a device simulator (natnet, qtm, mvn, lsl, xbus, joycon, dualsense)"),
    "view": ("coach_live.cli.view", "show live or recorded feedback"),
    "lsl": ("coach_live.cli.lsl", "publish live joint centres and feedback as Lab Streaming Layer streams"),
    "osc": ("coach_live.cli.osc", "send live directives, scores and timing as OSC messages"),
    "session": ("coach_live.cli.session", "start and supervise a whole set-up from one session config"),
    "report": ("coach_live.cli.report", "write an HTML report of a recorded session for the athlete and coach"),
    "demo": ("coach_live.cli.demo", "run the whole live chain on bundled real data"),
}


def _available() -> dict[str, tuple[str, str]]:
    """Subcommands whose module exists in this installation."""
    out = {}
    for name, (module, helptext) in SUBCOMMANDS.items():
        if importlib.util.find_spec(module) is not None:
            out[name] = (module, helptext)
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="coach-live",
        description="Live motion coaching: where and when a learner's motion departs from an expert's.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, helptext) in _available().items():
        p = sub.add_parser(name, help=helptext, description=helptext)
        p.set_defaults(_module=module, _broken=None)
        try:
            importlib.import_module(module).add_arguments(p)
        except Exception as exc:  # one broken or half-installed command must not take down the others
            p.set_defaults(_broken=f"{type(exc).__name__}: {exc}")
    return parser


def _version() -> str:
    from .. import __version__

    return __version__


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_module", None):
        parser.print_help()
        return 2
    if args._broken:
        print(f"coach-live {args.command}: error: this command is unavailable ({args._broken}); "
              "reinstall with 'python3 -m pip install -e .'", file=sys.stderr)
        return 2
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except CoachLiveError as exc:
        print(f"coach-live {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
