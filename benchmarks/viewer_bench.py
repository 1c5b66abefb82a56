"""Viewer benchmark: frames per second and feedback-arrival → frame-shown latency.

Scene: two mannequins side by side, the expert ghost, 21 per-joint arrows, the expert's limb
path, the legend and the HUD at 1280x720, each frame fitted to its panels, rendered offscreen (Mesa llvmpipe through EGL on a machine without a GPU).  Latency: a publisher
*process* (as the engine is; a thread would share the viewer's GIL) sends Feedback over a real
ZeroMQ socket (loopback TCP) stamped with ``time.monotonic_ns()`` at 120 Hz (more than the
frame rate) and at 30 Hz (less); the viewer's own paced loop (``OffscreenViewer.run``, the
window's loop minus the window) receives it (CONFLATE) and the time runs until the GPU has
finished the frame that drew it (``ctx.finish()``).  ``frames_added_max`` counts frames that
started after a message arrived without showing it (target 0).

    python benchmarks/viewer_bench.py [--json PATH] [--quick]
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _viewer_util import feedback, real_pose  # noqa: E402
from coach_live.viewer.recent import KEEP_S  # noqa: E402


def _scene_feedback(seq: int = 0):
    joints, expert = real_pose()
    rng = np.random.default_rng(seq)
    learner = expert + rng.normal(0.0, 0.08, expert.shape)
    return feedback(joints, expert, learner, velocity=rng.normal(0.0, 1.0, expert.shape), seq=seq)


def bench_fps(viewer, seconds: float) -> dict:
    """Back-to-back frames of the whole per-frame work at joint level with every arrow (the most
    drawing): a new Feedback each frame through the frame composition (history, expert path,
    stillness, angle readout) and the renderer (view choice, fit to panel, legend, length label,
    HUD), after :data:`KEEP_S` of frames have filled the viewer's memory.  No freeze-frame strip
    and no club: they need a recorded source (an expert clip, implement markers) that this
    synthetic live stream does not have; the strip is drawn into its texture only when its
    moments change and copied into the window each frame."""
    from dataclasses import replace

    from coach_live.viewer.hud import HudInfo

    template = _scene_feedback()
    viewer.state.sensitivity, viewer.state.level, viewer.state.top_arrows = 0.0, "joint", 0
    info = HudInfo(fps=60.0, latency_ms=1.0, directive="move your right hand up 12 cm")
    wobble = np.random.default_rng(1).normal(0.0, 0.01, (64,) + template.learner.shape)

    def frame(n: int):
        fb = replace(template, seq=n, frame=n, time_s=n / 120.0, learner=template.learner + wobble[n % 64])
        scene = viewer.expert_time.scene(fb, viewer.state, info, None, viewer.recent)
        viewer.renderer.render(viewer.size, scene, viewer.state, viewer.camera, info)
        return scene

    viewer.fbo.use()
    fill = int(KEEP_S * 120.0) + 1    # the memory full (steady state): the frames' history is timed too
    for n in range(fill):
        fb = replace(template, seq=n, frame=n, time_s=n / 120.0, learner=template.learner + wobble[n % 64])
        viewer.expert_time.scene(fb, viewer.state, info, None, viewer.recent)
    for n in range(fill, fill + 5):
        scene = frame(n)
    assert len(scene.learner_arrows) == 21 and scene.expert_path is not None, len(scene.learner_arrows)
    assert viewer.recent.frames[-1].time_s - viewer.recent.frames[0].time_s >= KEEP_S - 0.01
    viewer.ctx.finish()
    n0 = n = fill + 5
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        frame(n)
        viewer.ctx.finish()
        n += 1
    dt = time.perf_counter() - t0
    return {"fps": (n - n0) / dt, "frames": n - n0, "frame_ms_mean": 1000 * dt / (n - n0)}


def publish(endpoint: str, rate_hz: float, seconds: float) -> int:
    """The engine's side, run in its own process (``--publish``) as a real engine is: bind a
    PUB socket and send the scene's Feedback at ``rate_hz`` on an absolute schedule, each
    stamped with ``time.monotonic_ns()`` just before it is encoded and sent.  That stamp is
    the message's *arrival* (loopback transit is tens of microseconds, and counting it makes
    the latency an upper bound); CLOCK_MONOTONIC is the same clock in every process."""
    from coach_live.runtime.bus import Publisher

    pub = Publisher(endpoint, bind=True)
    template = _scene_feedback()
    period, seq = 1.0 / rate_hz, 0
    t_next = time.monotonic()
    end = t_next + seconds
    while (now := time.monotonic()) < end:
        if now < t_next:
            time.sleep(t_next - now)
        template.seq, template.capture_ns = seq, time.monotonic_ns()
        pub.send_feedback(template)
        seq += 1
        t_next += period
    pub.close(0)
    return 0


def latency_stats(frames: list[tuple[int, int, int, int]], warmup_ns: int) -> dict:
    """From (start_ns, done_ns, seq, capture_ns) per frame, for each message a frame showed for
    the first time: arrival → that frame finished (``feedback_to_frame``), arrival → its start
    (``arrival_to_start``), its own render time, and ``frames_added``: how many frames started
    after the arrival without showing it (0 = shown by the next frame started after it came)."""
    starts = np.array([f[0] for f in frames], dtype=np.int64)
    lat, wait, render, added, last_seq = [], [], [], [], None
    t0 = starts[0] + warmup_ns if len(starts) else 0
    for k, (start, done, seq, cap) in enumerate(frames):
        if seq != last_seq and seq >= 0 and start >= t0:
            lat.append((done - cap) / 1e6)
            wait.append((start - cap) / 1e6)
            render.append((done - start) / 1e6)
            added.append(int(np.count_nonzero((starts[:k] > cap))))
        last_seq = seq

    def pct(x: list, q: float) -> float:
        return float(np.percentile(x, q)) if x else float("nan")

    return {"feedback_to_frame_ms_p50": pct(lat, 50), "feedback_to_frame_ms_p99": pct(lat, 99),
            "arrival_to_start_ms_p50": pct(wait, 50), "arrival_to_start_ms_p99": pct(wait, 99),
            "render_ms_p50": pct(render, 50), "render_ms_p99": pct(render, 99),
            "frames_added_max": max(added) if added else -1,
            "shown_by_next_frame": float(np.mean(np.array(added) == 0)) if added else float("nan"),
            "latency_samples": len(lat), "latency_frames": len(frames)}


def bench_latency(viewer, seconds: float, rate_hz: float) -> dict:
    """The viewer's own loop (:meth:`OffscreenViewer.run`: frame pacing, live source, render,
    ``ctx.finish()``) against a publisher process at ``rate_hz``."""
    from coach_live.viewer.sources import LiveSource

    with socket.socket() as probe:  # a free loopback TCP port, as a real deployment uses TCP
        probe.bind(("127.0.0.1", 0))
        endpoint = f"tcp://127.0.0.1:{probe.getsockname()[1]}"
    warmup = 0.5
    proc = subprocess.Popen([sys.executable, __file__, "--publish", endpoint, "--rate", str(rate_hz),
                             "--seconds", str(seconds + warmup + 1.0)])
    source = LiveSource(endpoint)
    frames: list[tuple[int, int, int, int]] = []

    def on_frame(start_ns: int, fb) -> None:
        done = time.monotonic_ns()
        frames.append((start_ns, done, -1 if fb is None else fb.seq, 0 if fb is None else fb.capture_ns))

    try:
        deadline = time.monotonic() + 10.0  # the publisher's start-up (imports) before timing
        while source.poll() is None and time.monotonic() < deadline:
            source.wait(0.1)
        cpu0, wall0 = time.process_time(), time.monotonic()
        viewer.run(source, seconds + warmup, on_frame)
        cpu_cores = (time.process_time() - cpu0) / (time.monotonic() - wall0)
    finally:
        source.close()
        proc.wait(timeout=30)
    out = latency_stats(frames, int(warmup * 1e9))
    out["publish_rate_hz"] = rate_hz
    out["skipped_by_conflate"] = source.skipped
    out["viewer_cpu_cores"] = cpu_cores  # CPU seconds per second, all threads (llvmpipe's too)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON here")
    parser.add_argument("--quick", action="store_true", help="short runs (checks that the benchmark works)")
    parser.add_argument("--size", default="1280x720")
    parser.add_argument("--publish", metavar="ENDPOINT", help=argparse.SUPPRESS)  # the publisher process
    parser.add_argument("--rate", type=float, default=120.0, help=argparse.SUPPRESS)
    parser.add_argument("--seconds", type=float, default=0.0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.publish:
        return publish(args.publish, args.rate, args.seconds)
    from coach_live.viewer.headless import OffscreenViewer

    size = tuple(int(v) for v in args.size.split("x"))
    viewer = OffscreenViewer(size)
    secs = 1.0 if args.quick else 5.0
    out = {"size": list(size), "renderer": viewer.ctx.info["GL_RENDERER"]}
    out.update(bench_fps(viewer, secs))
    out.update(bench_latency(viewer, secs, 120.0))   # faster than the frames: render-bound
    out["at_30hz"] = bench_latency(viewer, secs, 30.0)  # slower than the frames: the viewer waits
    out["frame_ms_at_fps"] = 1000.0 / out["fps"]
    viewer.release()
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
