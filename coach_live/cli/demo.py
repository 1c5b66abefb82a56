"""``coach-live demo``: the whole live chain on bundled real data (CMU 02_05, right-hand strikes).

The first strike of the trial is cut out and stored as the expert ``cmu_02_05_first_strike``
(found from the right hand's speed; ``coach-live expert`` and ``compare`` can use it after); the
whole trial is replayed on loop as the learner: NatNet simulator → NatNet driver → engine →
viewer, each a child process.  The trial holds nine strikes without a rest between them, three
at each of three heights; the engine counts the three at the expert's height as repetitions
(per loop, with scores) and aligns the others too.  With no display (or ``--headless``) the
demo itself subscribes to the feedback for ``--seconds`` and leaves ``snapshot.png`` and
``summary.json``.
All children are stopped on Ctrl-C, window close, the end of the run, or a child's failure.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import CoachLiveError
from ..paths import bundled_data_dir
from .view import _size

TRIAL = "cmu_02_05.c3d"
EXPERT_NAME = "cmu_02_05_first_strike"
REST_MPS = 0.12      # right-hand speed below this is "at rest" between strikes
STRIKE_MPS = 2.5     # a strike's peak speed is above this


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--headless", action="store_true",
                        help="no window: run --seconds, then write snapshot.png and summary.json to --out")
    parser.add_argument("--seconds", type=float, default=None,
                        help="how long to run (headless default 20 s; with a window: until it is closed)")
    parser.add_argument("--out", default="coach-live-demo", metavar="DIR",
                        help="folder for the logs, snapshot.png and summary.json (default ./coach-live-demo)")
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


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log: Path

    def tail(self, n: int = 3) -> str:
        try:
            lines = [ln for ln in self.log.read_text(errors="replace").splitlines() if ln.strip()]
        except OSError:
            return ""
        return " | ".join(lines[-n:])


class Chain:
    """Starts the child processes in order and stops them all (process groups), whatever happens."""

    def __init__(self, logs: Path):
        self.logs = logs
        self.children: list[Child] = []

    def start(self, name: str, argv: list[str], *, ready_s: float = 15.0, banner: bool = True) -> Child:
        """Start ``coach-live ARGV``; with ``banner`` wait (up to ``ready_s``) for its first line
        of output, which the engine, drivers and simulators print once their sockets are open."""
        self.logs.mkdir(parents=True, exist_ok=True)
        log = self.logs / f"{name}.log"
        print(f"starting {name:<9} coach-live {' '.join(argv)}", flush=True)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with log.open("wb") as fh:
            proc = subprocess.Popen([sys.executable, "-m", "coach_live", *argv], stdout=fh, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, env=env, start_new_session=True)
        child = Child(name, proc, log)
        self.children.append(child)
        deadline = time.monotonic() + (ready_s if banner else 0.5)
        while time.monotonic() < deadline and proc.poll() is None and not (banner and log.stat().st_size):
            time.sleep(0.05)
        time.sleep(0.2)
        self.check()
        print(f"  {name} running (pid {proc.pid}, log {log})", flush=True)
        return child

    def check(self, ignore: tuple[str, ...] = ()) -> None:
        """Raise with the child's own last words when one has exited."""
        for c in self.children:
            rc = c.proc.poll()
            if rc is not None and c.name not in ignore:
                raise CoachLiveError(f"{c.name} exited with code {rc}: {c.tail() or 'no output'} (log: {c.log})")

    def stop(self) -> list[dict]:
        """SIGINT, then SIGTERM, then SIGKILL to each child's process group; newest first."""
        for sig, wait in ((signal.SIGINT, 3.0), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            alive = [c for c in reversed(self.children) if c.proc.poll() is None]
            for c in alive:
                try:
                    os.killpg(c.proc.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            for c in alive:
                try:
                    c.proc.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        return [{"name": c.name, "pid": c.proc.pid, "returncode": c.proc.poll()} for c in self.children]


def _collect(feedback_ep: str, seconds: float, chain: Chain) -> dict:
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
                chain.check()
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
    from ..viewer.headless import OffscreenViewer, save_png
    from ..viewer.hud import HudInfo

    viewer = OffscreenViewer(size, samples=4)
    viewer.state.sensitivity = sensitivity
    try:
        lat = summary["latency_ms"]["p50"]
        info = HudInfo(latency_ms=lat if lat is not None else float("nan"), fps=float("nan"),
                       connection="" if fb is not None else "no feedback arrived")
        if fb is not None:
            info.directive, info.rep_id, info.score = fb.directive, fb.rep_id, fb.score
        save_png(viewer.draw(fb, info), path)
    finally:
        viewer.release()


def _interrupt(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def run(args: argparse.Namespace) -> int:
    # the children live in their own process groups (so a terminal's Ctrl-C reaches only us and
    # we stop them in order): a SIGTERM or SIGHUP to the demo must stop them too
    previous = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        return _run(args)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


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
    frames_ep = f"tcp://127.0.0.1:{_free_port(socket.SOCK_STREAM)}"
    feedback_ep = f"tcp://127.0.0.1:{_free_port(socket.SOCK_STREAM)}"
    control_ep = f"tcp://127.0.0.1:{_free_port(socket.SOCK_STREAM)}"
    cmd_port, data_port = _free_port(socket.SOCK_DGRAM), _free_port(socket.SOCK_DGRAM)
    trial = str(bundled_data_dir() / TRIAL)
    chain = Chain(out / "logs")
    summary: dict = {"expert": expert_facts, "seconds": seconds}
    t_start = time.monotonic()
    interrupted = False
    try:
        chain.start("engine", ["engine", "--expert", expert_name, "--frames", frames_ep,
                               "--feedback", feedback_ep, "--control", control_ep])
        # --wait: the replay begins when the driver connects, so the engine's calibration window
        # (placement, bone lengths: the first 0.5 s) is the trial's opening pose, not a random
        # moment mid-strike that would offset the whole stream
        chain.start("simulator", ["simulate", "natnet", trial, "--loop", "--wait", "--host", "127.0.0.1",
                                  "--command-port", str(cmd_port), "--data-port", str(data_port)])
        chain.start("driver", ["drive", "natnet", "--server", "127.0.0.1", "--command-port", str(cmd_port),
                               "--data-port", str(data_port), "--frames", frames_ep, "--commands", feedback_ep,
                               "--performer", "p1"])
        if headless:
            from ..viewer.sources import ControlClient

            control = ControlClient(control_ep, timeout_s=2.0)
            try:
                control.send({"cmd": "set_sensitivity", "value": args.sensitivity})
                collected = _collect(feedback_ep, seconds, chain)
            finally:
                control.close()
            last = collected.pop("_last")
            summary.update(collected)
            _snapshot(last, out / "snapshot.png", size, summary, args.sensitivity)
        else:
            viewer = chain.start("viewer", ["view", "--feedback", feedback_ep, "--control", control_ep,
                                            "--size", args.size, "--sensitivity", str(args.sensitivity)],
                                 banner=False)
            print("demo running: close the window or press Ctrl-C to stop", flush=True)
            while viewer.proc.poll() is None and (seconds is None or time.monotonic() - t_start < seconds):
                chain.check(ignore=("viewer",))
                time.sleep(0.2)
            if viewer.proc.returncode not in (None, 0):
                raise CoachLiveError(f"viewer exited with code {viewer.proc.returncode}: {viewer.tail()}")
    except KeyboardInterrupt:
        interrupted = True
        print("stopping (interrupted)", flush=True)
    finally:
        summary["children"] = chain.stop()
        summary["wall_s"] = time.monotonic() - t_start
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
        print("stopped:", ", ".join(f"{c['name']} ({c['returncode']})" for c in summary["children"]), flush=True)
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
