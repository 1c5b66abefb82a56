"""Viewer benchmark: frames per second and feedback-arrival → frame-shown latency.

Scene: two mannequins, the expert ghost and 21 per-joint arrows at 1280x720, rendered
offscreen (Mesa llvmpipe through EGL on a machine without a GPU).  Latency: a publisher
thread sends Feedback over a real ZeroMQ socket (loopback TCP) stamped with
``time.monotonic_ns()``; the viewer's live source receives it (CONFLATE) and the time runs
until the GPU has finished the frame that drew it (``ctx.finish()``).

    python benchmarks/viewer_bench.py [--json PATH] [--quick]
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _viewer_util import feedback, real_pose  # noqa: E402


def _scene_feedback(seq: int = 0):
    joints, expert = real_pose()
    rng = np.random.default_rng(seq)
    learner = expert + rng.normal(0.0, 0.08, expert.shape)
    return feedback(joints, expert, learner, velocity=rng.normal(0.0, 1.0, expert.shape), seq=seq)


def bench_fps(viewer, seconds: float) -> dict:
    from coach_live.viewer.hud import HudInfo
    from coach_live.viewer.scene import build_scene

    fb = _scene_feedback()
    viewer.state.sensitivity = 0.0
    scene = build_scene(fb, viewer.state)
    assert len(scene.learner_arrows) == 21, len(scene.learner_arrows)
    info = HudInfo(fps=60.0, latency_ms=1.0, directive="move your right hand up 12 cm")
    viewer.fbo.use()
    for _ in range(5):
        viewer.renderer.render(viewer.size, build_scene(fb, viewer.state), viewer.state, viewer.camera, info)
    viewer.ctx.finish()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        viewer.renderer.render(viewer.size, build_scene(fb, viewer.state), viewer.state, viewer.camera, info)
        viewer.ctx.finish()
        n += 1
    dt = time.perf_counter() - t0
    return {"fps": n / dt, "frames": n, "frame_ms_mean": 1000 * dt / n}


def bench_latency(viewer, seconds: float, rate_hz: float = 120.0) -> dict:
    from coach_live.runtime.bus import Publisher
    from coach_live.viewer.hud import HudInfo
    from coach_live.viewer.scene import build_scene
    from coach_live.viewer.sources import LiveSource

    with socket.socket() as probe:  # a free loopback TCP port, as a real deployment uses TCP
        probe.bind(("127.0.0.1", 0))
        endpoint = f"tcp://127.0.0.1:{probe.getsockname()[1]}"
    pub = Publisher(endpoint, bind=True)
    source = LiveSource(endpoint)
    template = _scene_feedback()
    stop = threading.Event()

    def publish() -> None:
        seq = 0
        while not stop.is_set():
            template.seq, template.capture_ns = seq, time.monotonic_ns()
            pub.send_feedback(template)
            seq += 1
            time.sleep(1.0 / rate_hz)

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    lat, pickup, last_seq, info = [], [], -1, HudInfo()
    viewer.fbo.use()
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        fb = source.poll()
        source.fill(info)
        scene = build_scene(fb, viewer.state) if fb is not None else None
        viewer.renderer.render(viewer.size, scene, viewer.state, viewer.camera, info)
        viewer.ctx.finish()
        if fb is not None and fb.seq != last_seq and time.monotonic() - t0 > 0.5:
            done = time.monotonic_ns()
            lat.append((done - fb.capture_ns) / 1e6)
            pickup.append((done - source.arrival_ns) / 1e6)
        last_seq = fb.seq if fb is not None else last_seq
    stop.set()
    thread.join()
    source.close()
    pub.close(0)
    a = np.array(lat) if lat else np.array([np.nan])
    return {"feedback_to_frame_ms_p50": float(np.percentile(a, 50)), "feedback_to_frame_ms_p99": float(np.percentile(a, 99)),
            "pickup_to_frame_ms_p50": float(np.percentile(pickup, 50)) if pickup else float("nan"),
            "pickup_to_frame_ms_p99": float(np.percentile(pickup, 99)) if pickup else float("nan"),
            "latency_samples": len(lat), "publish_rate_hz": rate_hz}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON here")
    parser.add_argument("--quick", action="store_true", help="short runs (checks that the benchmark works)")
    parser.add_argument("--size", default="1280x720")
    args = parser.parse_args(argv)
    from coach_live.viewer.headless import OffscreenViewer

    size = tuple(int(v) for v in args.size.split("x"))
    viewer = OffscreenViewer(size)
    secs = 1.0 if args.quick else 5.0
    out = {"size": list(size), "renderer": viewer.ctx.info["GL_RENDERER"]}
    out.update(bench_fps(viewer, secs))
    out.update(bench_latency(viewer, secs))
    out["frame_ms_at_fps"] = 1000.0 / out["fps"]
    viewer.release()
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
