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
VIEWS = ("auto", "front", "side", "top")
#: --layout auto puts the views side by side from this width / height up.
WIDE_ASPECT = 1.2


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
                        help="engine feedback endpoint to subscribe to (default: the session config's, or "
                             f"its broker's back end with [broker] enabled, else {FEEDBACK_ENDPOINT})")
    parser.add_argument("--control", default=None, metavar="EP",
                        help="engine control endpoint for sensitivity/level/joint changes (default: the "
                             f"session config's, that of the engine serving --performer, else {CONTROL_ENDPOINT})")
    parser.add_argument("--config", metavar="SESSION.toml",
                        help="session config: endpoints and CurveZMQ keys ([security] keys_dir)")
    parser.add_argument("--performer", metavar="ID", help="show this performer only (default: any)")
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--session", metavar="FILE", help="play a recorded session file instead of live data")
    src.add_argument("--compare", nargs=2, metavar=("EXPERT", "LEARNER"),
                     help="compare LEARNER (a recording) with EXPERT (stored name or file) and play the result")
    parser.add_argument("--headless", action="store_true", help="render offscreen (no window); needs --snapshot")
    parser.add_argument("--snapshot", metavar="PNG", help="write one frame to this PNG file")
    parser.add_argument("--scene", metavar="JSON",
                        help="with --snapshot: also write what that frame drew (panels, body boxes, arrows "
                             "in pixels from the top left and metres, the HUD's lines, the camera) as JSON")
    parser.add_argument("--at", type=float, default=None, metavar="SECONDS",
                        help="time of the snapshot in a recording (default: the middle); live: wait this long")
    parser.add_argument("--size", type=_size, default=(1280, 720), metavar="WxH", help="window/image size")
    parser.add_argument("--level", choices=LEVELS, default="limb", help="arrow aggregation level (default limb)")
    parser.add_argument("--arrows", type=int, default=3, metavar="N",
                        help="draw only the N longest difference arrows (default 3; 0: every arrow above the "
                             "sensitivity)")
    parser.add_argument("--view", choices=VIEWS, default="auto",
                        help="camera direction: auto (perpendicular to the expert's plane of motion, the "
                             "default), front, side or top; keys 0-3 switch")
    parser.add_argument("--sensitivity", type=float, default=0.03, metavar="M",
                        help="smallest difference drawn as an arrow, metres (default 0.03)")
    parser.add_argument("--layout", choices=("auto", "side", "stacked"), default="auto",
                        help="expert beside the learner (side) or above it (stacked); auto (the default): "
                             "side by side on a wide window (at least 1.2 times as wide as high); key V switches")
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

    return ExpertClip(expert.joints, expert.positions, expert.velocity, expert.rate_hz, expert.profile)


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
        from ..viewer.implement import Implements, ImplementTrack

        expert = resolve_expert(args.compare[0], cfg)
        learner = load_motion(args.compare[1])
        implements = Implements(ImplementTrack.from_motion(learner), ImplementTrack.from_motion(expert.source),
                                expert.rate_hz)
        source = Timeline(compare_motion(expert, learner, cfg), "compare", implements=implements)
        return source, ExpertTime(clip or expert_clip(expert))
    from ..runtime.session_config import load_session_config

    cfg = load_session_config(args.config)
    source = LiveSource(args.feedback or cfg.subscribe_at, args.performer,
                        control=args.control or cfg.control_for(args.performer), keys=cfg.client_keys())
    return source, ExpertTime(clip, resolve)


def _apply_view_options(state, camera, args: argparse.Namespace) -> None:
    if args.sensitivity < 0:
        raise CoachLiveError(f"--sensitivity {args.sensitivity} is negative; give metres >= 0, e.g. 0.05")
    if args.arrows < 0:
        raise CoachLiveError(f"--arrows {args.arrows} is negative; give a count >= 0 (0: every arrow)")
    layout = args.layout
    if layout == "auto":
        layout = "side" if args.size[0] >= WIDE_ASPECT * args.size[1] else "stacked"
    state.level, state.sensitivity, state.layout = args.level, args.sensitivity, layout
    state.expert_time, state.top_arrows = args.expert_time, args.arrows
    camera.view = args.view


def headless_snapshot(source, expert_time: ExpertTime, args: argparse.Namespace) -> str:
    """Render one frame offscreen from ``source`` and write it to ``args.snapshot``."""
    from ..viewer.headless import OffscreenViewer, save_png, save_scene
    from ..viewer.hud import HudInfo
    from ..viewer.recent import KEEP_S
    from ..viewer.sources import Timeline

    viewer = OffscreenViewer(args.size, samples=4)
    _apply_view_options(viewer.state, viewer.camera, args)
    viewer.expert_time = expert_time
    info = HudInfo()
    try:
        if isinstance(source, Timeline):
            source.paused = True
            source.scrub(source.duration / 2 if args.at is None else args.at)
            fb = source.poll(time.monotonic())
            for earlier in source.feedbacks[:source.index()]:  # what a playing view would remember
                if fb.time_s - earlier.time_s <= KEEP_S:
                    viewer.recent.observe(earlier)
        else:
            deadline = time.monotonic() + (5.0 if args.at is None else args.at)
            fb = None
            while time.monotonic() < deadline:
                fb = source.poll() or fb
                time.sleep(0.01)
        source.fill(info)
        if fb is not None:
            info.directive, info.rep_id, info.score, info.progress = fb.directive, fb.rep_id, fb.score, fb.progress
        save_png(viewer.draw(fb, info, source), args.snapshot)
        if args.scene:
            save_scene(viewer.describe(), args.scene)
    finally:
        viewer.release()
    return args.snapshot


def run(args: argparse.Namespace) -> int:
    if args.headless and not args.snapshot:
        raise CoachLiveError("--headless needs --snapshot FILE.png (there is no window to show)")
    if args.scene and not args.snapshot:
        raise CoachLiveError("--scene describes the --snapshot frame; give --snapshot FILE.png too")
    if args.snapshot:
        from ..viewer.headless import writable

        writable(args.snapshot, "--snapshot")
        if args.scene:
            writable(args.scene, "--scene")
    source, expert_time = _source(args)
    try:
        if args.headless:
            print(f"wrote {headless_snapshot(source, expert_time, args)}")
            return 0
        from ..viewer.app import ViewerApp

        app = ViewerApp(source, args.size)
        _apply_view_options(app.state, app.camera, args)
        app.expert_time = expert_time
        send = getattr(source, "send_control", None)
        if send is not None:  # the engine filters and words its directive with the same settings
            send({"cmd": "set_level", "value": app.state.level})
            send({"cmd": "set_sensitivity", "value": app.state.sensitivity})
        if args.snapshot:  # a window run that also leaves one picture: first frames, then save
            for _ in range(3):
                app.glfw.poll_events()
                app.draw_frame()
            import numpy as np

            from ..viewer.headless import save_png, save_scene

            w, h = app.size()
            img = np.frombuffer(app.ctx.screen.read(components=3, alignment=1), np.uint8).reshape(h, w, 3)[::-1]
            save_png(np.ascontiguousarray(img), args.snapshot)
            if args.scene:
                save_scene(app.renderer.describe(), args.scene)
        return app.run()
    finally:
        close = getattr(source, "close", None)
        if close is not None:
            close()
