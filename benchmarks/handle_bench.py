"""Where the engine process's CPU goes per frame, and what the wire codec costs beside pickle.

    python benchmarks/handle_bench.py [--json PATH] [--quick] [--performers P] [--rate HZ]

``handle``: a real :class:`EngineProcess` (ipc sockets, no subscriber, no frame mirror, no stale
limit) is given the encoded frames of ``--performers`` performers at ``--rate`` (the bundled
CMU 02_05 recording resampled, every performer the same motion, as ``runtime_bench.py`` sends)
through :meth:`EngineProcess.handle`, back to back, after 300 frames per performer of warm-up;
every frame must give its feedback.  ``handle_us``: thread CPU per frame over one pass.  A
second pass over the next frames times the four calls ``handle`` makes (``wire.decode``,
``Comparator.update``, ``wire.encode_feedback``, the publisher's ``send_raw``, which also sends
any repetition events) with the thread's CPU clock: ``timed_us`` is that pass per frame, and
``other_us`` what it spent outside the four (counters, sequence and clock tracking, the capture
buffer, latency bookkeeping, and the timers' own eight clock reads per frame).  Frames back to
back keep the caches warm: ``paced_us`` is ``handle`` per frame over a last pass that sleeps
one frame period before each tick (one frame per performer), as a live engine waits for the
next frames (the sleeps are not counted; ``runtime_bench.py`` measures the live process, with
the ZeroMQ I/O thread).

``codec``: per message, on real feedback (the offline comparison of CMU 02_05 from 2.5 to 5.5 s
with an expert made of its 1.0-2.5 s) and frames, our encoder and decoder against ``pickle``
(protocol 5) of the same objects, what a Python-to-Python message bus would otherwise use; the
median over five repeats.

All figures are thread CPU time (``time.thread_time_ns``), so another process on the machine
slows a run less than it would wall-clock figures.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import platform
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Callable

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from coach_live import wire  # noqa: E402
from coach_live.engine.comparator import Comparator  # noqa: E402
from coach_live.engine.config import EngineConfig  # noqa: E402
from coach_live.engine.expert import Expert  # noqa: E402
from coach_live.engine.offline import compare_motion  # noqa: E402
from coach_live.io import load_motion  # noqa: E402
from coach_live.model import Frame  # noqa: E402
from coach_live.paths import bundled_data_dir  # noqa: E402
from coach_live.runtime import engine_proc  # noqa: E402
from runtime_bench import resampled  # noqa: E402

PARTS = ("decode", "update", "encode", "send")
_WARM_UP = 300  #: frames per performer before timing (calibration, spline, alignment under way)


def _timed(spent: dict[str, int], name: str, fn: Callable) -> Callable:
    """``fn``, adding its thread CPU time to ``spent[name]`` (a plain function: it binds as a method)."""
    def call(*args, **kwargs):
        t0 = time.thread_time_ns()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[name] += time.thread_time_ns() - t0
    return call


def handle_split(performers: int, rate: float, frames: int, tmp: Path) -> dict[str, float]:
    """µs of thread CPU per frame: ``handle`` in all, and its parts (see the module docstring)."""
    motion = load_motion(bundled_data_dir() / "cmu_02_05.c3d")
    learner = resampled(motion, rate, min(motion.duration, 12.0))
    Expert.build(resampled(motion, rate, 4.0), "bench").save(tmp / "bench.npz")
    eng = engine_proc.EngineProcess(str(tmp / "bench.npz"), frames=f"ipc://{tmp}/f", feedback=f"ipc://{tmp}/b",
                                    control=f"ipc://{tmp}/c", mirror_frames=False, stale_after_s=None,
                                    config=EngineConfig(calibration_s=0.1, lag=0))
    valid = np.ones(len(learner.joints), bool)
    msgs = [wire.encode_frame(Frame(f"p{p + 1}", k, k / rate, time.monotonic_ns(), learner.joints,
                                    learner.positions[k % len(learner.positions)], valid, source="synthetic"))
            for k in range(_WARM_UP + 3 * frames) for p in range(performers)]
    warm, block = msgs[:_WARM_UP * performers], frames * performers
    whole, split, paced = (msgs[len(warm) + i * block:len(warm) + (i + 1) * block] for i in range(3))
    spent = dict.fromkeys(PARTS, 0)
    saved = (engine_proc.wire.decode, engine_proc.wire.encode_feedback, Comparator.update)
    send = eng.pub.send_raw
    try:
        for m in warm:
            eng.handle(m)
        handle_ns = _pass(eng, whole)
        engine_proc.wire.decode = _timed(spent, "decode", saved[0])
        engine_proc.wire.encode_feedback = _timed(spent, "encode", saved[1])
        Comparator.update = _timed(spent, "update", saved[2])
        eng.pub.send_raw = _timed(spent, "send", send)
        timed_ns = _pass(eng, split)
        engine_proc.wire.decode, engine_proc.wire.encode_feedback, Comparator.update = saved
        eng.pub.send_raw = send
        paced_ns = _pass(eng, paced, 1.0 / rate)   # last: a slow start after the sleeps costs the others nothing
    finally:
        engine_proc.wire.decode, engine_proc.wire.encode_feedback, Comparator.update = saved
        eng.close()
    per = lambda ns: ns / len(split) / 1e3  # noqa: E731 - µs per frame
    out = {"handle_us": handle_ns / len(whole) / 1e3, "paced_us": paced_ns / len(paced) / 1e3,
           **{f"{k}_us": per(v) for k, v in spent.items()}, "timed_us": per(timed_ns)}
    out["other_us"] = out["timed_us"] - sum(out[f"{k}_us"] for k in PARTS)
    return out


def _pass(eng: engine_proc.EngineProcess, msgs: list[bytes], period_s: float = 0.0) -> int:
    """Thread CPU ns ``eng`` took to handle ``msgs``, back to back or, with ``period_s``, each
    tick's frames (one per performer, as sent) after a sleep of that long (not counted);
    RuntimeError unless each gave its feedback."""
    before = eng.stats()
    tick = len({wire.split(m)[0] for m in msgs}) if period_s else len(msgs)   # frames between sleeps
    spent = 0
    for i in range(0, len(msgs), tick):
        if period_s:
            time.sleep(period_s)
        t0 = time.thread_time_ns()
        for m in msgs[i:i + tick]:
            eng.handle(m)
        spent += time.thread_time_ns() - t0
    after = eng.stats()
    if after["errors"] > before["errors"] or after["feedback"] - before["feedback"] != len(msgs):
        raise RuntimeError(f"the engine did not compare the frames: {after['errors'] - before['errors']} errors "
                           f"({after['last_error'] or 'none'}), {after['feedback'] - before['feedback']} feedback "
                           f"for {len(msgs)} frames")
    return spent


def _per_item(fn: Callable, items: list, repeats: int = 5) -> float:
    """Median over ``repeats`` of the thread CPU µs per item of ``fn`` over ``items``."""
    runs = []
    for _ in range(repeats):
        t0 = time.thread_time_ns()
        for x in items:
            fn(x)
        runs.append((time.thread_time_ns() - t0) / len(items) / 1e3)
    return statistics.median(runs)


def codec(count: int) -> dict[str, float]:
    """Our codec against pickle, µs per message, on real feedback and frames."""
    motion = load_motion(bundled_data_dir() / "cmu_02_05.c3d")
    expert = Expert.build(motion.slice_time(1.0, 2.5), "bench")
    learner = motion.slice_time(2.5, 5.5)
    learner.meta["performer_id"] = "p1"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        feedback = compare_motion(expert, learner)[:count]
    frames = [Frame("p1", k, float(learner.times[k]), 1, learner.joints, learner.positions[k], learner.valid[k],
                    source="optical") for k in range(min(count, len(learner.times)))]
    fb_bytes = [wire.encode_feedback(f) for f in feedback]
    fr_bytes = [wire.encode_frame(f) for f in frames]
    fb_pickles = [pickle.dumps(f, protocol=5) for f in feedback]
    fr_pickles = [pickle.dumps(f, protocol=5) for f in frames]
    return {"messages": len(feedback),
            "feedback_bytes": statistics.median(map(len, fb_bytes)),
            "feedback_pickle_bytes": statistics.median(map(len, fb_pickles)),
            "encode_feedback_us": _per_item(wire.encode_feedback, feedback),
            "pickle_feedback_us": _per_item(lambda f: pickle.dumps(f, protocol=5), feedback),
            "decode_feedback_us": _per_item(wire.decode, fb_bytes),
            "unpickle_feedback_us": _per_item(pickle.loads, fb_pickles),
            "encode_frame_us": _per_item(wire.encode_frame, frames),
            "pickle_frame_us": _per_item(lambda f: pickle.dumps(f, protocol=5), frames),
            "decode_frame_us": _per_item(wire.decode, fr_bytes),
            "unpickle_frame_us": _per_item(pickle.loads, fr_pickles)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="PATH", help="write the results as JSON")
    ap.add_argument("--quick", action="store_true", help="fewer frames and messages (a few seconds)")
    ap.add_argument("--performers", type=int, default=3)
    ap.add_argument("--rate", type=float, default=240.0)
    args = ap.parse_args(argv)
    frames, count = (300, 100) if args.quick else (1500, 300)
    with tempfile.TemporaryDirectory() as d:
        split = handle_split(args.performers, args.rate, frames, Path(d))
        codec_row = codec(count)
    print(f"handle, {args.performers} performers at {args.rate:g} Hz, frames back to back (thread CPU µs/frame):")
    print(f"  handle {split['handle_us']:.1f} (paced at the rate {split['paced_us']:.1f}); with its calls timed "
          f"{split['timed_us']:.1f}: "
          + ", ".join(f"{k} {split[k + '_us']:.1f}" for k in (*PARTS, "other")))
    print(f"codec, µs per message ({codec_row['messages']} real feedback messages; ours against pickle):")
    for what in ("feedback", "frame"):
        print(f"  {what:8s} encode {codec_row[f'encode_{what}_us']:6.1f} (pickle {codec_row[f'pickle_{what}_us']:6.1f})"
              f"   decode {codec_row[f'decode_{what}_us']:6.1f} (unpickle {codec_row[f'unpickle_{what}_us']:6.1f})")
    print(f"  feedback size {codec_row['feedback_bytes']:.0f} bytes (pickle {codec_row['feedback_pickle_bytes']:.0f})")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "machine": {"platform": platform.platform(), "python": platform.python_version(),
                        "cpus": os.cpu_count()},
            "performers": args.performers, "rate_hz": args.rate, "frames": 3 * frames * args.performers,
            "handle": {k: round(v, 2) for k, v in split.items()},
            "codec": {k: round(v, 2) if isinstance(v, float) else v for k, v in codec_row.items()}}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
