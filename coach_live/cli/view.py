"""``coach-live view``: show live feedback, a recorded session, or an offline comparison.

Live, ``--config SESSION.toml`` gives the default feedback and control endpoints and the CurveZMQ
client keys used for both (an engine with keys admits only viewers that have them).

The expert in its own time needs the expert's motion, which the viewer does not load itself:
this command resolves it (``--expert``, the ``--compare`` expert, or the name the engine reports
in its status, live or recorded) and hands it to the viewer as an ``ExpertClip``.
"""

from __future__ import annotations

import argparse
import time
from typing import TYPE_CHECKING

from ..errors import CoachLiveError

if TYPE_CHECKING:
    from ..engine.expert import Expert
    from ..viewer.owntime import ExpertClip, ExpertTime

LEVELS = ("joint", "segment", "limb")
EXPERT_TIMES = ("aligned", "own")


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size '{text}' is not WIDTHxHEIGHT, e.g. 1280x720") from None
    if not (64 <= w <= 8192 and 64 <= h <= 8192):
        raise argparse.ArgumentTypeError(f"size '{text}' is out of range; use 64..8192 pixels per side")
    return w, h


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ..runtime.bus import CONTROL_ENDPOINT, FEEDBACK_ENDPOINT

    parser.add_argument("--feedback", default=None, metavar="EP",
                        help="engine feedback endpoint to subscribe to (default: the session config's, "
                             f"else {FEEDBACK_ENDPOINT})")
    parser.add_argument("--control", default=None, metavar="EP",
                        help="engine control endpoint for sensitivity/level/joint changes (default: the "
                             f"session config's, else {CONTROL_ENDPOINT})")
    parser.add_argument("--config", metavar="SESSION.toml",
                        help="session config: endpoints and CurveZMQ keys ([security] keys_dir)")
    parser.add_argument("--performer", metavar="ID", help="show this performer only (default: any)")
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--session", metavar="FILE", help="play a recorded session file instead of live data")
    src.add_argument("--compare", nargs=2, metavar=("EXPERT", "LEARNER"),
                     help="compare LEARNER (a recording) with EXPERT (stored name or file) and play the result")
    parser.add_argument("--headless", action="store_true", help="render offscreen (no window); needs --snapshot")
    parser.add_argument("--snapshot", metavar="PNG", help="write one frame to this PNG file")
    parser.add_argument("--at", type=float, default=None, metavar="SECONDS",
                        help="time of the snapshot in a recording (default: the middle); live: wait this long")
    parser.add_argument("--size", type=_size, default=(1280, 720), metavar="WxH", help="window/image size")
    parser.add_argument("--level", choices=LEVELS, default="joint", help="arrow aggregation level")
    parser.add_argument("--sensitivity", type=float, default=0.03, metavar="M",
                        help="smallest difference drawn as an arrow, metres (default 0.03)")
    parser.add_argument("--layout", choices=("stacked", "side"), default="stacked",
                        help="expert above learner, or side by side")
    parser.add_argument("--expert-time", choices=EXPERT_TIMES, default="aligned",
                        help="the expert view follows the learner through the alignment (aligned, the "
                             "default) or plays the expert at its own tempo from each repetition's start "
                             "(own); key E or the panel button switches")
    parser.add_argument("--expert", metavar="NAME|FILE",
                        help="the expert's motion for --expert-time own (default: the --compare expert, "
                             "else the expert the engine reports, looked up in this machine's store)")


def expert_clip(expert: Expert) -> ExpertClip:
    """The viewer's view of an :class:`~coach_live.engine.expert.Expert`: its canonical motion."""
    from ..viewer.owntime import ExpertClip

    return ExpertClip(expert.joints, expert.positions, expert.velocity, expert.rate_hz)


def _resolve_clip(spec: str) -> ExpertClip:
    from ..engine.expert import resolve_expert

    return expert_clip(resolve_expert(spec))


def _source(args: argparse.Namespace) -> tuple[object, ExpertTime]:
    """(source, expert time) for the arguments: the feedback to play and the own-time helper."""
    from ..viewer.owntime import ExpertTime
    from ..viewer.sources import LiveSource, Timeline, read_session

    clip = _resolve_clip(args.expert) if args.expert else None
    resolve = None if clip is not None else _resolve_clip  # else: the expert the engine names
    if args.session:
        feedbacks, expert = read_session(args.session, args.performer)
        return Timeline(feedbacks, "recorded", expert), ExpertTime(clip, resolve)
    if args.compare:
        from ..engine.config import EngineConfig
        from ..engine.expert import resolve_expert
        from ..engine.offline import compare_motion
        from ..io import load_motion

        # the comparison runs with the view's level and sensitivity, so the directive it says
        # names only what the view draws
        cfg = EngineConfig(level=args.level, sensitivity_m=max(float(args.sensitivity), 0.0))
        expert = resolve_expert(args.compare[0], cfg)
        source = Timeline(compare_motion(expert, load_motion(args.compare[1]), cfg), "compare")
        return source, ExpertTime(clip or expert_clip(expert))
    from ..runtime.session_config import load_session_config

    cfg = load_session_config(args.config)
    source = LiveSource(args.feedback or cfg.endpoints["feedback"], args.performer,
                        control=args.control or cfg.endpoints["control"], keys=cfg.client_keys())
    return source, ExpertTime(clip, resolve)


def _apply_view_options(state, args: argparse.Namespace) -> None:
    if args.sensitivity < 0:
        raise CoachLiveError(f"--sensitivity {args.sensitivity} is negative; give metres >= 0, e.g. 0.05")
    state.level, state.sensitivity, state.layout = args.level, args.sensitivity, args.layout
    state.expert_time = args.expert_time


def headless_snapshot(source, expert_time: ExpertTime, args: argparse.Namespace) -> str:
    """Render one frame offscreen from ``source`` and write it to ``args.snapshot``."""
    from ..viewer.headless import OffscreenViewer, save_png
    from ..viewer.hud import HudInfo
    from ..viewer.sources import Timeline

    viewer = OffscreenViewer(args.size, samples=4)
    _apply_view_options(viewer.state, args)
    viewer.expert_time = expert_time
    info = HudInfo()
    try:
        if isinstance(source, Timeline):
            source.paused = True
            source.scrub(source.duration / 2 if args.at is None else args.at)
            fb = source.poll(time.monotonic())
        else:
            deadline = time.monotonic() + (5.0 if args.at is None else args.at)
            fb = None
            while time.monotonic() < deadline:
                fb = source.poll() or fb
                time.sleep(0.01)
        source.fill(info)
        if fb is not None:
            info.directive, info.rep_id, info.score = fb.directive, fb.rep_id, fb.score
        save_png(viewer.draw(fb, info, source), args.snapshot)
    finally:
        viewer.release()
    return args.snapshot


def run(args: argparse.Namespace) -> int:
    if args.headless and not args.snapshot:
        raise CoachLiveError("--headless needs --snapshot FILE.png (there is no window to show)")
    source, expert_time = _source(args)
    try:
        if args.headless:
            print(f"wrote {headless_snapshot(source, expert_time, args)}")
            return 0
        from ..viewer.app import ViewerApp

        app = ViewerApp(source, args.size)
        _apply_view_options(app.state, args)
        app.expert_time = expert_time
        send = getattr(source, "send_control", None)
        if send is not None:  # the engine filters and words its directive with the same settings
            send({"cmd": "set_level", "value": app.state.level})
            send({"cmd": "set_sensitivity", "value": app.state.sensitivity})
        if args.snapshot:  # a window run that also leaves one picture: first frames, then save
            for _ in range(3):
                app.glfw.poll_events()
                app.draw_frame()
            from PIL import Image
            import numpy as np

            w, h = app.size()
            img = np.frombuffer(app.ctx.screen.read(components=3, alignment=1), np.uint8).reshape(h, w, 3)[::-1]
            Image.fromarray(img).save(args.snapshot)
        return app.run()
    finally:
        close = getattr(source, "close", None)
        if close is not None:
            close()
