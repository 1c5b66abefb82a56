"""``coach-live keys generate DIR``: CurveZMQ key pairs for sockets beyond 127.0.0.1.

DIR is made private (0700) and secret keys are written 0600 (:func:`~coach_live.runtime.security.generate_keys`).
"""

from __future__ import annotations

import argparse

from ..errors import CoachLiveError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    gen = sub.add_parser("generate", help="write a server key pair and client key pairs into DIR")
    gen.add_argument("directory", metavar="DIR")
    gen.add_argument("--client", action="append", metavar="NAME",
                     help="client key pair name (repeatable; default: client)")


def run(args: argparse.Namespace) -> int:
    if args.action != "generate":
        raise CoachLiveError("name an action: 'coach-live keys generate DIR'")
    from ..runtime.security import generate_keys

    made = generate_keys(args.directory, tuple(args.client or ("client",)))
    for name, path in made.items():
        print(f"{name}: {path} (secret: {path}_secret)")
    print(f"set [security] keys_dir = \"{args.directory}\" in the session config; copy server.key and a "
          "client's .key/.key_secret to each connecting machine, keeping .key_secret files private "
          "(chmod 600: coach-live refuses a secret key other users can read)")
    return 0
