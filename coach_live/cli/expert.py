"""``coach-live expert add|list|show|remove``: manage stored experts (user data folder).

``expert add --from-session SESSION --rep N`` cuts repetition N of a recorded session the way the
engine's live ``capture_expert`` cuts it (:func:`coach_live.engine.capture.cut_session`), with the
engine settings the session recorded (``--config SESSION.toml``: that config's instead): the same
frames give the same expert.
"""

from __future__ import annotations

import argparse
import json

from ..errors import CoachLiveError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    p = sub.add_parser("add", help="cut and preprocess a recording into a stored expert")
    p.add_argument("file", nargs="?", help="any recording coach-live reads (C3D, TRC, BVH, CSV, npz, session)")
    p.add_argument("--name", required=True, help="name to store it under (letters, digits, _ . -)")
    p.add_argument("--from-session", dest="session", metavar="SESSION",
                   help="instead of FILE: cut a repetition of a recorded live session (with --rep)")
    p.add_argument("--rep", type=int, default=None, metavar="N",
                   help="with --from-session: repetition N as the engine numbered it (-1: the last completed)")
    p.add_argument("--performer", metavar="ID",
                   help="with --from-session: whose repetition (default: the first performer)")
    p.add_argument("--segment", type=int, default=None, metavar="K",
                   help="with --from-session: stream segment K (0, 1, ...; as the report numbers them), "
                        "needed when several segments have repetition N")
    p.add_argument("--config", metavar="SESSION.toml",
                   help="with --from-session: build with this config's [engine.settings] "
                        "(default: the settings the session recorded)")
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
    if action == "add" and any(getattr(args, k) is not None for k in ("session", "rep", "performer", "segment",
                                                                         "config")):
        _add_from_session(args)
    elif action == "add":
        from ..io import load_motion

        if args.file is None:
            raise CoachLiveError("name the recording to cut (coach-live expert add FILE --name NAME), "
                                 "or a session with --from-session SESSION --rep N")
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


def _add_from_session(args: argparse.Namespace) -> None:
    """``expert add --from-session SESSION --rep N [--performer ID] [--segment K] [--config C]``:
    the live capture's cut."""
    from ..engine import expert as ex
    from ..engine.capture import cut_session
    from ..engine.config import EngineConfig
    from ..runtime.session_config import load_session_config

    if args.session is None:
        raise CoachLiveError("--rep, --performer, --segment and --config go with --from-session SESSION "
                             "(a recorded live session)")
    if args.rep is None:
        raise CoachLiveError("--from-session needs --rep N: the repetition to cut (-1: the last completed)")
    if args.file is not None or args.start is not None or args.stop is not None or args.markerset is not None:
        raise CoachLiveError("--from-session cuts a repetition: leave out FILE, --from, --to and --markerset")
    if args.rep < -1:
        raise CoachLiveError(f"--rep {args.rep} is invalid; give a repetition id (0, 1, ...) or -1 for the last")
    if args.segment is not None and args.segment < 0:
        raise CoachLiveError(f"--segment {args.segment} is invalid; give a stream segment (0, 1, ...)")
    ex.check_name(args.name)
    config = None
    if args.config is not None:      # a config without [engine.settings]: the engine ran on the defaults
        config = load_session_config(args.config).engine_config() or EngineConfig()
    res = cut_session(args.session, args.name, args.rep, performer=args.performer, segment=args.segment,
                      config=config)
    cut = res.capture
    path = ex.store(cut.expert, overwrite=args.force)
    settings = {"given": f"the settings of {args.config}", "recorded": "the engine settings the session recorded",
                "defaults": "the default settings (the session recorded none)"}[res.settings]
    print(f"stored expert '{args.name}': repetition {cut.rep_id} of '{res.performer}' (stream segment "
          f"{res.segment}, {cut.start_s:.3f}-{cut.end_s:.3f} s), {cut.expert.source.n_frames} frames at "
          f"{cut.expert.rate_hz:g} Hz, built with {settings} -> {path}")
