"""``coach-live demo``: the whole live chain on bundled real data (CMU 02_05, right-hand strikes).

The first strike of the trial is cut out and stored as the expert ``cmu_02_05_first_strike``
(found from the right hand's speed; ``coach-live expert`` and ``compare`` can use it after); the
whole trial is replayed on loop as the learner: NatNet simulator → NatNet driver → engine →
viewer, each a child process of the supervisor (:mod:`coach_live.runtime.supervisor`, as in
``coach-live session``; the demo restarts nothing: it is a show, any exit stops it).  The trial
holds nine strikes without a rest between them, three at each of three heights; the engine
counts the three at the expert's height as repetitions (per loop, with scores) and aligns the
others too.  A recorder child writes the run to ``session-<time>.session`` and the demo leaves
``report.html`` (``coach-live report`` of that session) when it ends.  With no display (or
``--headless``) the demo itself subscribes to the feedback for ``--seconds`` and also leaves
``snapshot.png`` and ``summary.json``.
All children are stopped on Ctrl-C, window close, the end of the run, or a child's failure.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import time
from pathlib import Path

import numpy as np

from ..errors import CoachLiveError
from ..paths import bundled_data_dir
from ..runtime.supervisor import (ENGINE_READY_S, READY_S, ProcessSpec, Supervisor, fixed, interrupts_held,
                                  raise_on_signals)
from ..runtime.supervisor import free_ports
from .session import ERROR_TEXT, coach_live_argv
from .view import _size

TRIAL = "cmu_02_05.c3d"
EXPERT_NAME = "cmu_02_05_first_strike"
REST_MPS = 0.12      # right-hand speed below this is "at rest" between strikes
STRIKE_MPS = 2.5     # a strike's peak speed is above this


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--headless", action="store_true",
                        help="no window: run --seconds, then write snapshot.png, summary.json and report.html to --out")
    parser.add_argument("--seconds", type=float, default=None,
                        help="how long to run (headless default 20 s; with a window: until it is closed)")
    parser.add_argument("--out", default="coach-live-demo", metavar="DIR",
                        help="folder for the logs, the session, report.html, snapshot.png and summary.json "
                             "(default ./coach-live-demo)")
    parser.add_argument("--size", type=_size_text, default="1280x720", metavar="WxH", help="window / snapshot size")
    parser.add_argument("--sensitivity", type=float, default=0.08, metavar="M",
                        help="smallest difference shown as an arrow, metres (default 0.08: the big errors only)")


def _size_text(text: str) -> str:
    """``--size`` checked like the viewer's (a usage error, not a traceback), kept as text for the viewer child."""
    _size(text)
    return text


def first_strike(times: np.ndarray, hand: np.ndarray, rate_hz: float) -> tuple[float, float]:
    """(start, stop) seconds of the first strike: from the rest before the first speed peak above
    STRIKE_MPS to the next rest after it (rests are local speed minima below REST_MPS)."""
    from scipy.signal import find_peaks

    speed = np.linalg.norm(np.gradient(hand, axis=0), axis=1) * rate_hz
    speed = np.nan_to_num(speed, nan=0.0)
    peaks, _ = find_peaks(speed, height=STRIKE_MPS, distance=max(1, int(0.3 * rate_hz)))
    if len(peaks) == 0:
        raise CoachLiveError(f"no strike found: the right hand never moves faster than {STRIKE_MPS} m/s")
    rests, _ = find_peaks(-speed, height=-REST_MPS, distance=max(1, int(0.2 * rate_hz)))
    before = rests[rests < peaks[0]]
    after = rests[rests > peaks[0] + int(0.3 * rate_hz)]
    start = int(before[-1]) if len(before) else 0
    stop = int(after[0]) if len(after) else len(times) - 1
    return float(times[start]), float(times[stop])


def build_expert() -> tuple[str, dict]:
    """Cut the first strike of the bundled trial and store it as the expert EXPERT_NAME (replacing
    an earlier demo's); returns (name, facts for the summary)."""
    from ..engine.expert import Expert, store
    from ..io import load_motion

    motion = load_motion(bundled_data_dir() / TRIAL)
    start, stop = first_strike(motion.times, motion.joint("r_hand"), motion.rate_hz)
    path = store(Expert.build(motion, EXPERT_NAME, start=start, stop=stop), overwrite=True)
    return EXPERT_NAME, {"name": EXPERT_NAME, "start_s": start, "stop_s": stop, "file": str(path)}


def _spec(name: str, argv: list[str], *, ready: bool = True, ready_s: float = READY_S) -> ProcessSpec:
    """A demo child: ``coach-live ARGV``, not restarted (the demo is a show: any exit stops it,
    exit code 0 too, which is what a child stopped by SIGTERM returns); with ``ready`` it counts
    as started once it prints its first line (the engine, recorder, drivers and simulators print
    one once their sockets are open), else it is the viewer, whose exit with code 0 (its window
    closed) ends the demo."""
    return ProcessSpec(name, fixed(coach_live_argv(argv)), ready_text="" if ready else None, error_text=ERROR_TEXT,
                       ready_s=ready_s, ends_session=not ready)


def _check(sup: Supervisor) -> None:
    """Raise with the child's own last words when one has exited."""
    reason = sup.poll()
    if reason is not None:
        raise CoachLiveError(reason)


def _collect(feedback_ep: str, seconds: float, sup: Supervisor) -> dict:
    """Subscribe like a viewer for ``seconds``: count feedback, latency, repetitions."""
    from ..runtime.bus import Subscriber

    sub = Subscriber(feedback_ep, ("feedback/", "event/", "status/"))
    frames, lat, reps, status, last, starts = 0, [], [], {}, None, 0
    deadline = time.monotonic() + seconds
    next_check = 0.0
    try:
        while time.monotonic() < deadline:
            msg = sub.recv(0.1)
            now = time.monotonic()
            if now > next_check:
                _check(sup)
                next_check = now + 0.5
            if msg is None:
                continue
            if msg.kind == "feedback":
                frames += 1
                last = msg.body
                if msg.body.capture_ns > 0:
                    lat.append((time.monotonic_ns() - msg.body.capture_ns) / 1e6)
            elif msg.kind == "event" and msg.body.kind == "start":
                starts += 1
            elif msg.kind == "event" and msg.body.kind == "end":
                ev = msg.body
                reps.append({"rep_id": ev.rep_id, "start_s": ev.start_s, "end_s": ev.end_s,
                             "score": ev.score, "distance": ev.distance})
            elif msg.kind == "status":
                status = msg.body
    finally:
        sub.close()
    pct = (lambda q: float(np.percentile(lat, q))) if lat else (lambda q: None)
    return {"frames_received": frames, "latency_ms": {"p50": pct(50), "p99": pct(99), "samples": len(lat)},
            "repetitions": reps, "repetition_starts": starts, "engine_status": status, "_last": last}


def _snapshot(fb, path: Path, size: tuple[int, int], summary: dict, sensitivity: float) -> None:
    from ..viewer.headless import OffscreenViewer, save_png, save_scene
    from ..viewer.hud import HudInfo

    viewer = OffscreenViewer(size, samples=4)
    viewer.state.sensitivity = sensitivity
    try:
        lat = summary["latency_ms"]["p50"]
        info = HudInfo(latency_ms=lat if lat is not None else float("nan"), fps=float("nan"),
                       connection="" if fb is not None else "no feedback arrived")
        # the HUD's score line: the finished repetitions' scores, oldest first (it shows the last five)
        info.rep_scores = [(r["rep_id"], r["score"]) for r in summary["repetitions"]]
        info.last_rep = info.rep_scores[-1] if info.rep_scores else None
        if fb is not None:
            info.directive, info.rep_id, info.score = fb.directive, fb.rep_id, fb.score
            info.progress = fb.progress
        save_png(viewer.draw(fb, info), path)
        save_scene(viewer.describe(), path.with_suffix(".json"))   # what the snapshot shows, for scripts
    finally:
        viewer.release()


def run(args: argparse.Namespace) -> int:
    with raise_on_signals():  # a SIGTERM or SIGHUP to the demo stops its children too
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    size = _size(args.size)
    out = Path(args.out)
    headless = args.headless or not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if headless and not args.headless:
        print("no display found: running headless (snapshot and summary go to", out, ")", flush=True)
    seconds = args.seconds if args.seconds is not None else (20.0 if headless else None)
    if seconds is not None and seconds <= 0:
        raise CoachLiveError(f"--seconds {seconds} must be positive")
    if args.sensitivity < 0:
        raise CoachLiveError(f"--sensitivity {args.sensitivity} is negative; give metres >= 0, e.g. 0.08")
    expert_name, expert_facts = build_expert()
    print(f"expert: first strike {expert_facts['start_s']:.2f}-{expert_facts['stop_s']:.2f} s stored as "
          f"'{expert_name}' ({expert_facts['file']})", flush=True)
    frames_ep, feedback_ep, control_ep = (f"tcp://127.0.0.1:{port}" for port in free_ports(3, socket.SOCK_STREAM))
    cmd_port, data_port = free_ports(2, socket.SOCK_DGRAM)
    trial = str(bundled_data_dir() / TRIAL)
    sup = Supervisor(out / "logs")
    # a new file each run: sessions are never overwritten, and an earlier run's stays readable
    session = out / f"session-{time.strftime('%Y%m%d-%H%M%S')}.session"
    summary: dict = {"expert": expert_facts, "seconds": seconds, "session": str(session)}
    t_start = time.monotonic()
    interrupted = False
    try:
        sup.start(_spec("engine", ["engine", "--expert", expert_name, "--frames", frames_ep,
                                   "--feedback", feedback_ep, "--control", control_ep], ready_s=ENGINE_READY_S))
        sup.start(_spec("recorder", ["record", "-o", str(session), "--connect", feedback_ep]))
        # --wait: the replay begins when the driver connects, so the engine's calibration window
        # (placement, bone lengths: the first 0.5 s) is the trial's opening pose, not a random
        # moment mid-strike that would offset the whole stream
        sup.start(_spec("simulator", ["simulate", "natnet", trial, "--loop", "--wait", "--host", "127.0.0.1",
                                      "--command-port", str(cmd_port), "--data-port", str(data_port)]))
        sup.start(_spec("driver", ["drive", "natnet", "--server", "127.0.0.1", "--command-port", str(cmd_port),
                                   "--data-port", str(data_port), "--frames", frames_ep, "--commands", feedback_ep,
                                   "--performer", "p1"]))
        if headless:
            from ..viewer.sources import ControlClient

            control = None
            try:
                with interrupts_held():  # a Ctrl-C mid-construction would leave its thread and socket behind
                    control = ControlClient(control_ep, timeout_s=2.0)
                control.send({"cmd": "set_sensitivity", "value": args.sensitivity})
                collected = _collect(feedback_ep, seconds, sup)
            finally:
                if control is not None:
                    control.close()
            last = collected.pop("_last")
            summary.update(collected)
            _snapshot(last, out / "snapshot.png", size, summary, args.sensitivity)
        else:
            sup.start(_spec("viewer", ["view", "--feedback", feedback_ep, "--control", control_ep,
                                       "--size", args.size, "--sensitivity", str(args.sensitivity)], ready=False))
            print("demo running: close the window or press Ctrl-C to stop", flush=True)
            reason = None
            while reason is None and (seconds is None or time.monotonic() - t_start < seconds):
                reason = sup.poll()
                time.sleep(0.2)
            if reason is not None and reason != "viewer ended":
                raise CoachLiveError(reason)
    except KeyboardInterrupt:
        interrupted = True
        print("stopping (interrupted)", flush=True)
    finally:
        summary["children"] = [{key: c[key] for key in ("name", "pid", "returncode")} for c in sup.stop()]
        summary["wall_s"] = time.monotonic() - t_start
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
        print("stopped:", ", ".join(f"{c['name']} ({c['returncode']})" for c in summary["children"]), flush=True)
    _report(session, out / "report.html")   # the session file is complete: its recorder has stopped
    if interrupted:
        return 130
    if headless:
        if not summary.get("frames_received"):
            raise CoachLiveError(f"no feedback arrived in {seconds:g} s; see the logs in {out / 'logs'}")
        lat = summary["latency_ms"]
        print(f"frames received {summary['frames_received']}, repetitions {len(summary['repetitions'])}, "
              f"latency p50 {lat['p50']:.1f} ms p99 {lat['p99']:.1f} ms; wrote {out / 'snapshot.png'} "
              f"and {out / 'summary.json'}", flush=True)
    return 0


def _report(session: Path, out_html: Path) -> Path | None:
    """``coach-live report`` of the run's session; a run too short for a report says why and
    still succeeds (the snapshot and summary are there)."""
    from ..report import write_report

    try:
        path = write_report(session, out_html)
    except CoachLiveError as exc:
        print(f"no report: {exc}", flush=True)
        return None
    print(f"report: {path}", flush=True)
    return path
