"""A team live: N athletes at one rate through the broker to K engine processes, on this machine.

The set-up is the one ``coach-live session`` runs for a team (docs/session.md, *Several engines
and hosts*): a ``coach-live broker`` process; K ``coach-live engine --config TEAM.toml --engine
eK`` processes, each serving its share of the athletes (``[[engines]]``, contiguous blocks); one
driver stand-in process holding one publisher socket per athlete (N connections to the broker,
as N drivers would make) that publishes each athlete's frames at ``--rate`` stamped with
``capture_ns = time.monotonic_ns()`` at publish; and, in this process, one subscriber socket per
athlete on the broker's back end, subscribed to that athlete's feedback only, as each athlete's
viewer would be.

Each athlete streams a real recording of its own: the redistributable ones in the repo (CMU
02_05, CMU basketball, kineticstoolkit running and sprint) and, when ``../shared/data`` is there,
the OpenCap drop jumps and squats, Hamner's runs and the golf swings; with more athletes than
recordings a recording is reused from a later start.  Each athlete's expert is built from the
first seconds of its own recording (its ``[performers.<id>]`` expert), and its learner stream is
a later window of it, resampled to the rate (joints that are missing in a sample stay invalid).

Latency is ``now - capture_ns`` of each feedback message, stamped as soon as its bytes arrive (the
header alone gives the capture time); the first ``--warmup`` seconds are left out.  ``--lag 0``
(the default) measures what the runtime adds; the engine's own default (3) adds 3 / rate.

Printed and written (``--json``): ``athletes``, ``rate_hz``, ``engines``, ``sent`` (frames
published), ``received`` (feedback messages received), ``published`` (feedback the engines sent),
``lost`` (frames no engine processed + frames the engines dropped + feedback published but not
received), ``p50_ms``, ``p99_ms``, ``max_ms``, ``engine_cpu_us_per_frame`` (CPU time of the engine
processes, all threads, divided by the frames they processed), ``cpu_cores_used`` (CPU seconds of
the engines and the broker, the server side of a team session, per second of the run) and
``cpu_cores_by_process`` (those, and the driver stand-in and subscribers, which in a lab run on
other machines).

Usage: ``python benchmarks/team_bench.py [--athletes N] [--rate HZ] [--engines K] [--seconds S]
[--lag L] [--curve] [--transport tcp|ipc] [--quick] [--json PATH]`` (``--quick``: 4 athletes, 2
engines, 2 s; ``--transport ipc``: Unix domain sockets, as a team session with every process on one
host would be configured, instead of tcp on 127.0.0.1).
Numbers depend on the machine; report them with its description and with what else ran.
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
sys.path.insert(0, str(REPO / "benchmarks"))

from runtime_bench import cpu_seconds  # noqa: E402

from coach_live import wire  # noqa: E402
from coach_live.model import Motion  # noqa: E402
from coach_live.runtime.supervisor import free_ports  # noqa: E402

#: Recordings in the repo (redistributable), then ones from the shared corpus when present.
BUNDLED = ("coach_live/data/cmu_02_05.c3d", "tests/data/optical/cmu/cmu_dribble_shoot_basketball.c3d",
           "tests/data/optical/kineticstoolkit/racing_full.c3d", "tests/data/optical/kineticstoolkit/sprintbasket.c3d")
SHARED = ("optical/opencap-subject4/DJ1.trc", "optical/opencap-subject4/DJAsym1.trc",
          "optical/opencap-subject4/squats1.trc", "optical/opencap-subject4/squatsAsym1.trc",
          "optical/opencap-subject4/DJ2.trc", "optical/opencap-subject4/DJAsym2.trc",
          "optical/hamner-subject04/run200.trc", "optical/hamner-subject04/run300.trc",
          "optical/hamner-subject04/run400.trc", "optical/hamner-subject04/run500.trc",
          "optical/golf-gears/C3D_TA_Driver.c3d", "optical/golf-gears/C3D_TA_Iron.c3d")
EXPERT_S = 3.0  #: seconds of each recording's start that make the athlete's expert


def recordings() -> list[Path]:
    """The recordings athletes stream, bundled ones first."""
    shared = REPO.parent / "shared" / "data"
    found = [REPO / p for p in BUNDLED if (REPO / p).is_file()]
    return found + [shared / p for p in SHARED if (shared / p).is_file()]


def resampled(motion: Motion, rate: float, start_s: float, seconds: float) -> Motion:
    """``seconds`` of ``motion`` from ``start_s`` at ``rate`` (looping at its end): each joint
    interpolated between its valid samples, invalid where its nearest sample is."""
    t = start_s + np.arange(0.0, seconds, 1.0 / rate)
    src = motion.times - motion.times[0]
    t = np.mod(t, src[-1])
    pos = np.zeros((len(t), len(motion.joints), 3))
    nearest = np.clip(np.searchsorted(src, t), 0, len(src) - 1)
    valid = motion.valid[nearest].copy()
    for j in range(len(motion.joints)):
        ok = motion.valid[:, j]
        if ok.sum() < 2:
            valid[:, j] = False
            continue
        for c in range(3):
            pos[:, j, c] = np.interp(t, src[ok], motion.positions[ok, j, c])
    return Motion(np.arange(len(t)) / rate, pos, valid, motion.joints, rate, {})


def _driver(endpoint: str, keys_dir: str | None, tasks, results) -> None:
    """The driver stand-in: one publisher socket per athlete; publish every athlete's frame at
    each tick of the rate, then end every stream; report the frames sent."""
    from coach_live.model import Frame
    from coach_live.runtime.bus import Publisher
    from coach_live.runtime.security import load_keys

    keys = load_keys(keys_dir, "client") if keys_dir else None
    rate, streams = tasks.get()
    pubs = {pid: Publisher(endpoint, keys=keys, hwm=100_000) for pid in streams}
    for pid, pub in pubs.items():   # the engine serving the athlete subscribed (through the broker)
        if not pub.wait_subscribed(f"frame/{pid}\x00", 60):
            results.put(f"no engine subscribed to {pid}'s frames")
            return
    results.put("ready")
    tasks.get()   # go
    n = min(len(p) for p, _v, _j in streams.values())
    period = 1e9 / rate
    start = time.perf_counter_ns()
    for k in range(n):
        left = start + k * period - time.perf_counter_ns()
        if left > 0:
            time.sleep(left / 1e9)
        now = time.monotonic_ns()
        for pid, (positions, valid, joints) in streams.items():
            frame = Frame(pid, k, k / rate, now, joints, positions[k], valid[k], source="synthetic")
            pubs[pid].send_raw(wire.encode_frame(frame, send_ns=now))
    for pid, pub in pubs.items():
        pub.send_end(pid)
    results.put(n * len(streams))
    for pub in pubs.values():
        pub.close(2000)


def _config(folder: Path, athletes: dict[str, Path], engines: int, eps: dict, lag: int, curve: bool) -> Path:
    """The team's session config: broker endpoints, one [[engines]] entry per engine, each athlete's expert."""
    pids = list(athletes)
    share = -(-len(pids) // engines)
    lines = ["[engine]", "stale_after_s = 0", f"lag = {lag}", "[engine.settings]", "calibration_s = 0.1",
             "[engine.limits]", f"max_performers = {max(64, len(pids))}",
             "[broker]", "enabled = true", "[endpoints]",
             f'broker_frontend = "{eps["front"]}"', f'broker_backend = "{eps["back"]}"']
    if curve:
        lines += ["[security]", 'keys_dir = "keys"']
    for pid, expert in athletes.items():
        lines += [f"[performers.{pid}]", f'expert = "{expert}"']
    for e in range(engines):
        mine = pids[e * share:(e + 1) * share]
        if mine:
            lines += ["[[engines]]", f'name = "e{e + 1}"', f"performers = {json.dumps(mine)}",
                      f'control = "{eps["controls"][e]}"']
    path = folder / "team.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _ask(endpoint: str, keys, request: dict, timeout_s: float = 60.0) -> dict:
    from coach_live.runtime.control import ControlClient

    with ControlClient(endpoint, keys=keys) as client:
        reply = client.request(request, timeout_s)
    if not reply.get("ok"):
        raise RuntimeError(f"engine refused {request}: {reply.get('error')}")
    return reply


def run(n_athletes: int, rate: int, n_engines: int, seconds: float, warmup: float, lag: int, curve: bool,
        transport: str = "tcp") -> dict:
    import warnings

    warnings.simplefilter("ignore")

    from coach_live.engine.expert import Expert
    from coach_live.io import load_motion
    from coach_live.runtime.bus import Subscriber
    from coach_live.runtime.security import generate_keys, load_keys

    tmp = Path(tempfile.mkdtemp(prefix="coach_live_team_"))
    sources = recordings()
    motions = {p: load_motion(p) for p in sources}
    athletes, streams, names = {}, {}, {}
    for a in range(n_athletes):
        pid = f"a{a + 1:02d}"
        path = sources[a % len(sources)]
        motion, turn = motions[path], a // len(sources)
        expert = Expert.build(resampled(motion, rate, 0.0, min(EXPERT_S, motion.duration)), pid)
        athletes[pid] = expert.save(tmp / f"{pid}.npz")
        learner = resampled(motion, rate, min(EXPERT_S, motion.duration / 2) + 0.7 * turn, seconds + warmup)
        streams[pid] = (learner.positions, learner.valid, learner.joints)
        names[pid] = path.stem
    if transport == "ipc":   # every process on this host: Unix domain sockets, no TCP stack
        eps = {"front": f"ipc://{tmp}/frontend", "back": f"ipc://{tmp}/backend",
               "controls": [f"ipc://{tmp}/control-e{e + 1}" for e in range(n_engines)]}
    else:
        ports = free_ports(2 + n_engines)
        eps = {"front": f"tcp://127.0.0.1:{ports[0]}", "back": f"tcp://127.0.0.1:{ports[1]}",
               "controls": [f"tcp://127.0.0.1:{p}" for p in ports[2:]]}
    if curve:
        generate_keys(tmp / "keys")
    keys = load_keys(tmp / "keys", "client") if curve else None
    config = _config(tmp, athletes, n_engines, eps, lag, curve)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cli = [sys.executable, "-m", "coach_live"]
    procs = {"broker": subprocess.Popen([*cli, "broker", "--frontend", eps["front"], "--backend", eps["back"],
                                         "--config", str(config)], env=env, stdout=subprocess.DEVNULL)}
    engines = {}
    for e in range(min(n_engines, n_athletes)):
        engines[f"e{e + 1}"] = subprocess.Popen([*cli, "engine", "--config", str(config), "--engine", f"e{e + 1}"],
                                                env=env, stdout=subprocess.DEVNULL)
    procs.update({f"engine-{k}": p for k, p in engines.items()})
    subs = {pid: Subscriber(eps["back"], (f"feedback/{pid}\x00", "status/"), keys=keys, hwm=100_000)
            for pid in athletes}
    ctx = mp.get_context("spawn")
    tasks, results = ctx.Queue(), ctx.Queue()
    driver = ctx.Process(target=_driver, args=(eps["front"], str(tmp / "keys") if curve else None, tasks, results))
    owner = {sub.socket: pid for pid, sub in subs.items()}
    arrivals = Arrivals(list(owner))
    try:
        controls = dict(zip(engines, eps["controls"]))
        for name, ep in controls.items():
            _ask(ep, keys, {"cmd": "stats"}, 120)   # up, experts loaded and warmed
        _statuses_reached(subs, arrivals, owner, {f"engine-{k}" for k in engines})
        driver.start()
        tasks.put((rate, streams))
        ready = results.get(timeout=120)
        if ready != "ready":
            raise RuntimeError(ready)
        before = {name: _ask(ep, keys, {"cmd": "stats"})["stats"] for name, ep in controls.items()}
        pids_cpu = {name: p.pid for name, p in procs.items()}
        cpu0 = {name: cpu_seconds(pid) for name, pid in pids_cpu.items()}
        own0 = time.process_time()
        t0 = time.monotonic()
        tasks.put("go")
        pids_cpu["driver"] = driver.pid
        cpu0["driver"] = cpu_seconds(driver.pid)
        lat, received, open_ = [], 0, set(athletes)
        measure_from = time.monotonic_ns() + int(warmup * 1e9)
        deadline = time.monotonic() + seconds + warmup + 60
        counters = {pid: sub.counters for pid, sub in subs.items()}
        while open_ and time.monotonic() < deadline:
            for sock, data in arrivals(1000):
                now = time.monotonic_ns()
                pid = owner[sock]
                topic, kind, seq, _flags = wire.peek(data)
                if kind == "end" and topic.startswith("feedback/"):
                    open_.discard(pid)
                elif kind == "feedback":
                    counters[pid].observe(topic, seq)
                    received += 1
                    capture_ns = wire.timestamps(data)[0]
                    if capture_ns >= measure_from:
                        lat.append(now - capture_ns)
        wall = time.monotonic() - t0
        sent = results.get(timeout=120)
        cpu = {name: cpu_seconds(pid) - cpu0[name] for name, pid in pids_cpu.items()}
        cpu["subscribers"] = time.process_time() - own0
        after = {name: _ask(ep, keys, {"cmd": "stats"})["stats"] for name, ep in controls.items()}
    finally:
        if driver.is_alive() or driver.exitcode is None:
            driver.join(10)
        arrivals.close()
        for sub in subs.values():
            sub.close()
        for p in procs.values():
            p.terminate()
        for p in procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
    frames = sum(after[n]["frames"] - before[n]["frames"] for n in after)
    published = sum(after[n]["feedback"] - before[n]["feedback"] for n in after)
    dropped = sum((after[n]["dropped"] - before[n]["dropped"]) + (after[n]["lost"] - before[n]["lost"]) for n in after)
    feedback_gaps = sum(t.lost for c in counters.values() for t in c.streams.values())
    arr = np.array(lat, dtype=np.float64) / 1e6
    engine_cpu = sum(v for k, v in cpu.items() if k.startswith("engine-"))
    return {"athletes": n_athletes, "rate_hz": rate, "engines": len(engines), "seconds": seconds,
            "lag_frames": lag, "curve": curve, "transport": transport, "recordings": sorted(set(names.values())),
            "sent": int(sent), "received": int(received), "published": int(published),
            "lost": int((sent - frames) + dropped + (published - received) + feedback_gaps),
            "unfinished": sorted(open_),
            "p50_ms": round(float(np.percentile(arr, 50)), 3) if len(arr) else None,
            "p99_ms": round(float(np.percentile(arr, 99)), 3) if len(arr) else None,
            "max_ms": round(float(arr.max()), 3) if len(arr) else None, "samples": int(len(arr)),
            "engine_cpu_us_per_frame": round(engine_cpu * 1e6 / max(frames, 1), 1),
            "cpu_cores_used": round((engine_cpu + cpu["broker"]) / wall, 3),
            "cpu_cores_by_process": {k: round(v / wall, 3) for k, v in sorted(cpu.items())}}


class Arrivals:
    """(socket, message) for everything queued on the sockets that signalled, after one wait.

    The subscribers stand for N viewers, each with one socket; a viewer waits on its own socket
    only.  ``zmq.Poller`` over all N sockets asks each for its state at every wake-up (about
    2.5 µs a socket on the 2-core VM, 50 µs for 20), so with 20 athletes the stand-in took 0.29
    of the 2 cores the team session runs on.  Instead an epoll set (Linux) waits on each
    socket's ``ZMQ_FD`` and only the sockets it names are read, each until ``zmq.Again``: that
    is what re-arms a ZeroMQ socket's descriptor, so nothing queued is missed (0.21 cores).
    """

    def __init__(self, sockets: list) -> None:
        import select

        import zmq

        self._again = zmq.Again
        self._noblock = zmq.NOBLOCK
        self._epoll = select.epoll()
        self._by_fd = {}
        for sock in sockets:
            fd = sock.getsockopt(zmq.FD)
            self._epoll.register(fd, select.EPOLLIN)
            self._by_fd[fd] = sock
        self._unread = list(sockets)   # anything queued before the descriptors were registered

    def __call__(self, timeout_ms: int):
        ready, self._unread = self._unread, []
        if not ready:
            ready = [self._by_fd[fd] for fd, _ev in self._epoll.poll(timeout_ms / 1000)]
        for sock in ready:
            while True:
                try:
                    yield sock, sock.recv(self._noblock)
                except self._again:
                    break

    def close(self) -> None:
        self._epoll.close()


def _statuses_reached(subs: dict, arrivals: Arrivals, owner: dict, engines: set[str], timeout_s: float = 30.0) -> None:
    """Wait until every subscriber has had a status from every engine: then its feedback
    subscription (sent before ``status/``) has reached them all through the broker."""
    seen = {pid: set() for pid in subs}
    deadline = time.monotonic() + timeout_s
    while any(s != engines for s in seen.values()):
        if time.monotonic() > deadline:
            raise RuntimeError(f"subscribers without every engine's status: "
                               f"{sorted(p for p, s in seen.items() if s != engines)}")
        for sock, data in arrivals(200):
            topic, kind, _seq, _flags = wire.peek(data)
            if kind == "status":
                seen[owner[sock]].add(topic.partition("/")[2])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--athletes", type=int, default=20)
    ap.add_argument("--rate", type=int, default=240, help="frames per second per athlete")
    ap.add_argument("--engines", type=int, default=1, help="engine processes (athletes split in blocks)")
    ap.add_argument("--seconds", type=float, default=10.0, help="measured seconds (after --warmup)")
    ap.add_argument("--warmup", type=float, default=1.0, help="seconds left out of the percentiles")
    ap.add_argument("--lag", type=int, default=0, help="the comparator's fixed lag in frames (default 0)")
    ap.add_argument("--curve", action="store_true", help="CurveZMQ on every socket, as between hosts")
    ap.add_argument("--transport", choices=("tcp", "ipc"), default="tcp",
                    help="tcp on 127.0.0.1 (as between hosts), or ipc (every process on one host)")
    ap.add_argument("--quick", action="store_true", help="4 athletes, 2 engines, 2 s")
    ap.add_argument("--json", metavar="PATH", help="write the result as JSON")
    args = ap.parse_args(argv)
    if args.quick:
        args.athletes, args.engines, args.seconds, args.warmup = 4, 2, 2.0, 0.5
    if min(args.athletes, args.rate, args.engines) < 1 or args.seconds <= 0:
        ap.error("--athletes, --rate, --engines and --seconds must be positive")
    row = run(args.athletes, args.rate, args.engines, args.seconds, args.warmup, args.lag, args.curve, args.transport)
    row.update(machine=platform.platform(), cpus=os.cpu_count(), python=platform.python_version())
    print(f"{row['athletes']} athletes x {row['rate_hz']} Hz on {row['engines']} engine(s) over {row['transport']}"
          f"{' (CurveZMQ)' if row['curve'] else ''}: p50 {row['p50_ms']} ms  p99 {row['p99_ms']} ms  "
          f"max {row['max_ms']} ms  sent {row['sent']}  received {row['received']}  lost {row['lost']}  "
          f"engine {row['engine_cpu_us_per_frame']} us CPU/frame  {row['cpu_cores_used']} cores "
          f"(engines + broker)" + ("  (engines fell behind)" if row["unfinished"] else ""), flush=True)
    print("  cores by process: " + ", ".join(f"{k} {v}" for k, v in row["cpu_cores_by_process"].items()))
    if args.json:
        Path(args.json).write_text(json.dumps(row, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
