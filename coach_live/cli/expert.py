"""``coach-live expert add|list|show|remove``: manage stored experts (user data folder)."""

from __future__ import annotations

import argparse
import json

from ..errors import CoachLiveError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    p = sub.add_parser("add", help="cut and preprocess a recording into a stored expert")
    p.add_argument("file", help="any recording coach-live reads (C3D, TRC, BVH, CSV, npz, session)")
    p.add_argument("--name", required=True, help="name to store it under (letters, digits, _ . -)")
    p.add_argument("--from", dest="start", type=float, default=None, metavar="S",
                   help="start of the cut, seconds from the first frame")
    p.add_argument("--to", dest="stop", type=float, default=None, metavar="S",
                   help="end of the cut, seconds from the first frame")
    p.add_argument("--markerset", default=None, help="marker set name or TOML file (default: detected)")
    p.add_argument("--force", action="store_true", help="replace an expert of the same name")
    sub.add_parser("list", help="list the stored experts")
    p = sub.add_parser("show", help="describe a stored expert (JSON)")
    p.add_argument("name", help="stored name or expert file")
    p = sub.add_parser("remove", help="delete a stored expert")
    p.add_argument("name")


def run(args: argparse.Namespace) -> int:
    from ..engine import expert as ex

    action = getattr(args, "action", None)
    if action is None:
        raise CoachLiveError("name an action: add, list, show or remove (e.g. 'coach-live expert list')")
    if action == "add":
        from ..io import load_motion

        ex.check_name(args.name)
        if args.start is not None and args.stop is not None and args.stop <= args.start:
            raise CoachLiveError(f"--to {args.stop} is not after --from {args.start}; give an interval that ends later")
        motion = load_motion(args.file, markerset=args.markerset)
        motion.meta.setdefault("source", str(args.file))
        built = ex.Expert.build(motion, args.name, start=args.start, stop=args.stop)
        path = ex.store(built, overwrite=args.force)
        print(f"stored expert '{built.name}': {built.n_frames} frames at {built.rate_hz:g} Hz, "
              f"{len(built.joints)} joints -> {path}")
    elif action == "list":
        for name in ex.list_experts():
            print(name)
    elif action == "show":
        print(json.dumps(ex.resolve_expert(args.name).describe(), indent=2))
    elif action == "remove":
        ex.remove(args.name)
        print(f"removed expert '{args.name}'")
    return 0
