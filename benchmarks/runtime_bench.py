"""End-to-end latency of the live chain: driver publish → engine → feedback received.

For each transport (ipc, tcp loopback), rate (120, 240, 1000 Hz) and performer count (1, 3),
a driver process publishes 21-joint frames (the bundled CMU 02_05 recording, resampled to the
rate) stamped with ``capture_ns = time.monotonic_ns()`` at publish; a real engine process
compares them with an expert made from the same recording at that rate; this process receives
the feedback, stamps ``now`` as soon as the bytes arrive (before any decoding: the header alone
gives the capture time, so the viewer-side decode is not charged to the engine) and takes
``now - capture_ns``.  The first ``warmup`` seconds of each run (the engine's calibration
window and the resulting burst) are left out of the percentiles.

What the number means depends on the comparator's fixed lag (``EngineConfig.lag``, ``--lag``):
a feedback message carries the capture time of the learner frame it describes, and with lag
L > 0 the engine can only describe frame k once frame k + L has arrived, so the latency is the
runtime's own cost plus L / rate_hz of waiting, by design.  The default ``--lag 0`` measures
what the runtime adds (the issue's targets); ``--lag 3`` (the engine's default) shows what a
viewer sees with the smoothed alignment.  The driver sleeps between frames instead of spinning,
so the benchmark does not take CPU from the engine it measures.

``sent`` = frames published, ``received`` = feedback messages received, ``dropped`` = frames the
engine never got (sequence gaps) + frames it dropped + feedback lost on the way (sequence gaps);
``unprocessed`` = frames still queued when the run ended (the engine fell behind: it is then
restarted so the next run starts clean); ``engine_cpu_us_per_frame`` = CPU time of the whole
engine process (all threads, from ``/proc``) per frame it took in, which on a busy machine is a
steadier before/after measure than the latency percentiles.

``floor_cpu_us_per_frame``: the same per-frame CPU of the same engine process class, loop and
sockets (``EngineProcess.run``: the poll, the receive, the publish, the ZeroMQ I/O thread, status
once a second) whose ``handle`` only reads each frame's header and publishes a message of a
feedback message's size: what the messaging costs before any decode, comparison or encode, with
its own driver process at the same rate and performers, measured before the engine in the same
run.  ``engine_cpu_us_per_frame`` minus it is the engine's own work.

Usage: ``python benchmarks/runtime_bench.py [--json PATH] [--quick] [--seconds S] [--lag N]
[--transport T] [--rate R] [--performers P]`` (``--quick``: about 10 s in all).
Numbers depend on the machine; report them with its description.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: no BLAS threads spinning on the cores
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from coach_live import wire  # noqa: E402
from coach_live.model import Motion  # noqa: E402
from coach_live.runtime.supervisor import free_ports  # noqa: E402

RATES = (120, 240, 1000)
PERFORMERS = (1, 3)
TRANSPORTS = ("ipc", "tcp")

_ENGINE = """
import sys, warnings
warnings.simplefilter("ignore")
from coach_live.runtime import stop_on_signals
from coach_live.engine.config import EngineConfig
from coach_live.runtime.bus import defer_io_threads
from coach_live.runtime.engine_proc import EngineProcess
defer_io_threads()  # as `coach-live engine` runs it
frames, feedback, control, expert = sys.argv[1:5]
# the benchmark's experts live in its temporary folder: allow load_expert to read them there
eng = EngineProcess(expert, frames=frames, feedback=feedback, control=control, mirror_frames=False,
                    config=EngineConfig(calibration_s=0.1, lag=int(sys.argv[5])),
                    expert_dirs=[sys.argv[6]])
eng.run(stop_on_signals())
"""

_FLOOR = """
import sys, warnings
warnings.simplefilter("ignore")
from coach_live import wire
from coach_live.runtime import stop_on_signals
from coach_live.runtime.bus import defer_io_threads
from coach_live.runtime.engine_proc import EngineProcess
defer_io_threads()  # as `coach-live engine` runs it
frames, feedback, control, expert, size = sys.argv[1:6]
eng = EngineProcess(expert, frames=frames, feedback=feedback, control=control, mirror_frames=False)
body, replies = bytes(int(size)), {}
def echo(data):
    topic, kind, _seq, _flags = wire.peek(data)
    if kind == "frame":
        reply = replies.get(topic)
        if reply is None:
            reply = replies[topic] = ("feedback/" + topic.partition("/")[2]).encode() + bytes(1) + body
        eng.pub.send_raw(reply)
eng.handle = echo
eng.run(stop_on_signals())
"""
FEEDBACK_BYTES = 3800  #: about a 21-joint feedback message (``handle_bench.py``: 3.8 kB)


def resampled(motion: Motion, rate: float, seconds: float) -> Motion:
    """``motion``'s first ``seconds`` at ``rate`` (linear interpolation per coordinate)."""
    t = np.arange(0.0, seconds, 1.0 / rate)
    src = motion.times - motion.times[0]
    flat = motion.positions.reshape(len(src), -1)
    pos = np.stack([np.interp(t, src, flat[:, c]) for c in range(flat.shape[1])], axis=1)
    return Motion(t, pos.reshape(len(t), -1, 3), np.ones((len(t), len(motion.joints)), bool),
                  motion.joints, rate, {"performer_id": "p1"})


def _driver(endpoint: str, tasks, results) -> None:
    """Driver process: for each task (rate, performers, seconds, positions, joints) publish
    ``performers`` streams at ``rate`` for ``seconds``, end them, and report frames sent."""
    from coach_live import wire
    from coach_live.model import Frame
    from coach_live.runtime.bus import Publisher

    pub = Publisher(endpoint, hwm=100_000)
    pub.wait_subscribed("frame/", 10)
    while (task := tasks.get()) is not None:
        rate, performers, seconds, positions, joints = task
        n = int(seconds * rate)
        valid = np.ones(len(joints), bool)
        start = time.perf_counter_ns()
        period = 1e9 / rate
        for k in range(n):
            left = start + k * period - time.perf_counter_ns()
            if left > 0:
                time.sleep(left / 1e9)
            now = time.monotonic_ns()
            for p in range(performers):
                f = Frame(f"p{p + 1}", k, k / rate, now, joints, positions[k % len(positions)], valid,
                          source="synthetic")
                pub.send_raw(wire.encode_frame(f, send_ns=now))
        for p in range(performers):
            pub.send_end(f"p{p + 1}")
        results.put(n * performers)
    pub.close(2000)


def _control(endpoint: str, request: dict) -> dict:
    import zmq

    sock = zmq.Context.instance().socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    sock.send_json(request)
    if not sock.poll(30_000):
        raise RuntimeError(f"engine did not answer {request}")
    reply = sock.recv_json()
    sock.close(0)
    if not reply.get("ok"):
        raise RuntimeError(f"engine refused {request}: {reply.get('error')}")
    return reply


def run_one(eps: dict, sub, driver: tuple, motion: Motion, expert_path: Path, rate: int, performers: int,
            seconds: float, warmup: float, drain: float, lag: int, engine_pid: int) -> dict:
    """One configuration; ``unfinished`` lists performers whose feedback had not ended ``drain``
    seconds after the driver stopped (the engine fell behind; the caller restarts it)."""
    _control(eps["control"], {"cmd": "load_expert", "expert": str(expert_path)})
    before = _control(eps["control"], {"cmd": "stats"})["stats"]
    cpu_before = cpu_seconds(engine_pid)
    lost_before = sum(t.lost for t in sub.counters.streams.values())
    learner = resampled(motion, rate, min(motion.duration, 12.0))
    tasks, results = driver
    tasks.put((rate, performers, seconds + warmup, learner.positions, learner.joints))
    lat, received, open_ = [], 0, {f"p{p + 1}" for p in range(performers)}
    deadline = time.monotonic() + seconds + warmup + 2 + drain
    measure_from = None
    while open_ and time.monotonic() < deadline:
        data = sub.recv_raw(1.0)
        if data is None:
            continue
        now = time.monotonic_ns()
        topic, kind, seq, _flags = wire.peek(data)
        name = topic.partition("/")[2]
        if kind == "end":
            open_.discard(name)
            if topic in sub.counters.streams:
                sub.counters.streams[topic].reset()  # the next run numbers from 0 again
        elif kind == "feedback" and name in open_:
            sub.counters.observe(topic, seq)
            received += 1
            capture_ns = wire.timestamps(data)[0]
            if measure_from is None:
                measure_from = now + int(warmup * 1e9)
            if capture_ns >= measure_from:
                lat.append(now - capture_ns)
    sent = results.get(timeout=120)
    after = _control(eps["control"], {"cmd": "stats"})["stats"]
    cpu = cpu_seconds(engine_pid) - cpu_before
    published = after["feedback"] - before["feedback"]
    engine_drops = (after["lost"] - before["lost"]) + (after["dropped"] - before["dropped"])
    arr = np.array(lat, dtype=np.float64) / 1e6
    return {"transport": None, "rate_hz": rate, "performers": performers, "seconds": seconds, "lag_frames": lag,
            "p50_ms": round(float(np.percentile(arr, 50)), 4) if len(arr) else None,
            "p99_ms": round(float(np.percentile(arr, 99)), 4) if len(arr) else None,
            "max_ms": round(float(arr.max()), 4) if len(arr) else None, "samples": int(len(arr)),
            "sent": int(sent), "received": int(received), "published": int(published),
            "dropped": int(engine_drops + sum(t.lost for t in sub.counters.streams.values()) - lost_before),
            "unprocessed": int(sent - (after["frames"] - before["frames"]) - engine_drops),
            "engine_fps": after["fps"], "unfinished": sorted(open_),
            # CPU the engine process spent per frame it took in (all of it: sockets, decode, compare,
            # encode, status); unlike the latencies it hardly depends on what else the machine runs
            "engine_cpu_us_per_frame": round(cpu * 1e6 / max(after["frames"] - before["frames"], 1), 1)}


def cpu_seconds(pid: int) -> float:
    """CPU seconds process ``pid`` has run so far, all its threads (ZeroMQ's I/O thread too).

    Linux's scheduler statistics count nanoseconds; ``psutil`` (clock ticks, 10 ms) elsewhere.
    """
    tasks = Path(f"/proc/{pid}/task")
    if tasks.is_dir():
        return sum(int((t / "schedstat").read_text().split()[0]) for t in tasks.iterdir()) / 1e9
    import psutil

    t = psutil.Process(pid).cpu_times()
    return t.user + t.system


def floor(transport: str, tmp: Path, env: dict, expert: Path, motion: Motion, configs: list[tuple[int, int]],
          seconds: float) -> dict[tuple[int, int], float]:
    """``floor_cpu_us_per_frame`` per (rate, performers) (see the module docstring): an
    echoing engine process and a driver process of their own, on fresh endpoints."""
    from coach_live.runtime.bus import Subscriber

    eps = _endpoints(transport, tmp, "floor-")
    proc = subprocess.Popen([sys.executable, "-c", _FLOOR, eps["frames"], eps["feedback"], eps["control"],
                             str(expert), str(FEEDBACK_BYTES)], env=env)
    sub = Subscriber(eps["feedback"], ("feedback/",), hwm=1_000_000)
    ctx = mp.get_context("spawn")
    tasks, results = ctx.Queue(), ctx.Queue()
    driver = ctx.Process(target=_driver, args=(eps["frames"], tasks, results))
    out = {}
    try:
        _control(eps["control"], {"cmd": "stats"})
        driver.start()
        for rate, performers in configs:
            learner = resampled(motion, rate, min(motion.duration, 12.0))
            cpu0 = cpu_seconds(proc.pid)
            tasks.put((rate, performers, seconds, learner.positions, learner.joints))
            sent = results.get(timeout=seconds + 120)
            received = 0
            while received < sent and sub.recv_raw(2.0) is not None:   # (a lost reply: 2 s, then on)
                received += 1
            out[(rate, performers)] = round((cpu_seconds(proc.pid) - cpu0) * 1e6 / max(received, 1), 1)
    finally:
        tasks.put(None)
        driver.join(30)
        sub.close()
        proc.terminate()
        proc.wait(10)
    return out


def _endpoints(transport: str, tmp: Path, prefix: str = "") -> dict[str, str]:
    if transport == "ipc":
        return {k: f"ipc://{tmp}/{prefix}{k}" for k in ("frames", "feedback", "control")}
    return {k: f"tcp://127.0.0.1:{port}" for k, port in zip(("frames", "feedback", "control"), free_ports(3))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="PATH", help="write the rows as JSON")
    ap.add_argument("--quick", action="store_true", help="about 10 seconds in all")
    ap.add_argument("--transport", action="append", choices=TRANSPORTS)
    ap.add_argument("--seconds", type=float, help="measured seconds per configuration (default 5, 60 at 1000 Hz x1; "
                    "0.5 with --quick)")
    ap.add_argument("--lag", type=int, default=0,
                    help="the comparator's fixed lag in frames (default 0: the runtime's own latency)")
    ap.add_argument("--rate", type=int, action="append", choices=RATES, help="only these rates")
    ap.add_argument("--performers", type=int, action="append", choices=PERFORMERS, help="only these counts")
    args = ap.parse_args(argv)
    import warnings

    warnings.simplefilter("ignore")
    from coach_live.engine.expert import Expert
    from coach_live.io import load_motion
    from coach_live.paths import bundled_data_dir
    from coach_live.runtime.bus import Subscriber

    motion = load_motion(bundled_data_dir() / "cmu_02_05.c3d")
    tmp = Path(tempfile.mkdtemp(prefix="coach_live_bench_"))
    experts = {}
    for rate in RATES:
        experts[rate] = Expert.build(resampled(motion, rate, 4.0), f"cmu{rate}").save(tmp / f"cmu{rate}.npz")
    rows = []
    configs = [(rate, performers) for rate in args.rate or RATES for performers in args.performers or PERFORMERS]
    for transport in args.transport or TRANSPORTS:
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        floors = floor(transport, tmp, env, experts[RATES[0]], motion, configs, 0.5 if args.quick else 5.0)
        eps = _endpoints(transport, tmp)
        def start_engine() -> subprocess.Popen:
            proc = subprocess.Popen([sys.executable, "-c", _ENGINE, eps["frames"], eps["feedback"],
                                     eps["control"], str(experts[RATES[0]]), str(args.lag), str(tmp)],
                                    env=env)
            _control(eps["control"], {"cmd": "stats"})
            return proc

        engine = start_engine()
        sub = Subscriber(eps["feedback"], ("feedback/",), hwm=1_000_000)
        ctx = mp.get_context("spawn")
        driver = (ctx.Queue(), ctx.Queue())
        driver_proc = ctx.Process(target=_driver, args=(eps["frames"], *driver))
        driver_proc.start()
        try:
            time.sleep(0.3)
            for rate, performers in configs:
                if args.quick:
                    seconds, warmup, drain = 0.5, 0.2, 0.5
                else:
                    seconds, warmup, drain = (60.0 if (rate, performers) == (1000, 1) else 5.0), 1.0, 30.0
                seconds = args.seconds or seconds
                row = run_one(eps, sub, driver, motion, experts[rate], rate, performers, seconds, warmup,
                              drain, args.lag, engine.pid)
                row["transport"] = transport
                row["floor_cpu_us_per_frame"] = floors[(rate, performers)]
                rows.append(row)
                print(f"{transport:4} {rate:5d} Hz x{performers}: p50 {row['p50_ms']} ms  p99 "
                      f"{row['p99_ms']} ms  sent {row['sent']}  received {row['received']}  "
                      f"dropped {row['dropped']}  engine {row['engine_cpu_us_per_frame']} us CPU/frame "
                      f"(floor {row['floor_cpu_us_per_frame']}: the loop and sockets alone)"
                      + ("  (engine fell behind)" if row["unfinished"] else ""),
                      flush=True)
                if row["unfinished"]:  # a backlog would spoil the next run: start afresh
                    engine.terminate()
                    engine.wait(10)
                    engine = start_engine()
                    while sub.recv(0.2) is not None:
                        pass
        finally:
            driver[0].put(None)
            driver_proc.join(30)
            sub.close()
            engine.terminate()
            engine.wait(10)
    if args.json:
        machine = {"machine": platform.platform(), "cpus": os.cpu_count(), "python": platform.python_version()}
        Path(args.json).write_text(json.dumps([{**r, **machine} for r in rows], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
