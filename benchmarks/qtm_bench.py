"""QTM benchmark: added latency TCP receive → ZeroMQ publish, our driver beside qtm-rt's client.

Both clients read the same stream: our QTM simulator, in its own process, looping QTM's gait
sample ``formats/Qualisys.c3d`` (55 markers, 200 Hz; the bundled CMU dribble-and-shoot, 41
markers at 120 Hz, when the shared corpus is absent) over loopback TCP.  Each frame is timed
from ``time.monotonic_ns()`` right after the socket read that completed its packet to the return
of ``Publisher.send_frame`` (to a bound subscriber, in a process set up the way ``coach-live
drive`` sets up every driver process):

- ``driver_*``: the QTM driver (``QtmDriver.read``: framing, decoding, Z-up mm → Y-up m,
  marker set → joint centres, then the publish);
- ``qtm_rt_*``: what a user would otherwise write with Qualisys' ``qtm-rt`` 3.1.0: its asyncio
  client's ``on_packet`` callback calls ``get_3d_markers()``, turns the markers into an array and
  runs the same joint mapping (``drivers.qtm.driver.LabelMapper``) and publish; the receive time
  is taken when asyncio hands the bytes to its protocol (``data_received``).

Each figure is the median over ``--runs`` runs of that run's p50 / p99 (the first 20 frames of a
run skipped: connection start-up).

    python benchmarks/qtm_bench.py [--seconds S] [--runs N] [--quick] [--json PATH]
"""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import json
import subprocess
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from conftest import BUNDLED, SHARED_DATA  # noqa: E402

from coach_live.runtime.bus import Publisher, Subscriber, defer_io_threads  # noqa: E402
from coach_live.runtime.supervisor import free_port  # noqa: E402
from drivers.qtm.driver import LabelMapper, QtmDriver  # noqa: E402
from drivers.qtm.params import parse_parameters  # noqa: E402

RECORDINGS = (SHARED_DATA / "optical" / "formats" / "Qualisys.c3d",
              SHARED_DATA / "optical" / "cmu" / "cmu_dribble_shoot_basketball.c3d",
              BUNDLED / "optical" / "cmu" / "cmu_dribble_shoot_basketball.c3d")
SKIP = 20


def _simulator(recording: Path, port: int) -> subprocess.Popen:
    """``coach-live simulate qtm RECORDING --loop`` in its own process (no GIL shared with the client)."""
    code = ("import argparse, sys, simulators.qtm as m; p = argparse.ArgumentParser(); "
            "m.add_arguments(p); sys.exit(m.run(p.parse_args(sys.argv[1:])))")
    proc = subprocess.Popen([sys.executable, "-c", code, str(recording), "--loop", "--port", str(port)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    banner = proc.stdout.readline()            # it prints its banner once it listens
    if not banner.startswith("qtm simulator:"):
        proc.kill()
        _, err = proc.communicate(timeout=10)
        why = (err.strip().splitlines() or [banner.strip() or "no output"])[-1]
        raise SystemExit(f"qtm_bench: the QTM simulator did not start (exit {proc.returncode}): {why}")
    return proc


def _percentiles(added: list[float]) -> tuple[float, float, int]:
    warm = added[SKIP:]
    if not warm:
        raise SystemExit(f"qtm_bench: no frames measured (only {len(added)} received, {SKIP} skipped); "
                         "is the simulator streaming?")
    return float(np.percentile(warm, 50)), float(np.percentile(warm, 99)), len(warm)


def run_driver(port: int, n_frames: int, pub: Publisher, sub: Subscriber) -> tuple[float, float, int]:
    driver = QtmDriver("127.0.0.1", port)
    recv_times: deque[int] = deque()
    capture_ns = driver._capture_ns

    def spy(rf):                              # called once for every frame the driver delivers
        recv_times.append(rf.recv_ns)
        return capture_ns(rf)

    driver._capture_ns = spy  # type: ignore[method-assign]
    added: list[float] = []
    deadline = time.monotonic() + 30 + n_frames / 50
    try:
        while len(added) < n_frames + SKIP and time.monotonic() < deadline:
            for f in driver.read(0.05):
                pub.send_frame(f)
                added.append((time.monotonic_ns() - recv_times.popleft()) / 1e6)
            while sub.recv(0) is not None:
                pass
    finally:
        driver.close()
    return _percentiles(added)


def run_qtm_rt(port: int, n_frames: int, pub: Publisher, sub: Subscriber) -> tuple[float, float, int]:
    import qtm_rt

    from coach_live.model import Frame

    async def session() -> list[float]:
        conn = await qtm_rt.connect("127.0.0.1", port=port, version="1.25")
        if conn is None:
            raise RuntimeError("qtm_rt could not connect to the simulator")
        mapper = LabelMapper(parse_parameters(await conn.get_parameters(["3d"])), None)
        proto = conn._protocol
        rx = [0]
        received = proto.data_received

        def stamped(data: bytes) -> None:
            rx[0] = time.monotonic_ns()
            received(data)

        proto.data_received = stamped
        added: list[float] = []
        done = asyncio.get_running_loop().create_future()

        def on_packet(packet) -> None:
            _, markers = packet.get_3d_markers()
            pos, valid = mapper.apply(np.array(markers, np.float64))
            pub.send_frame(Frame("p1", len(added), packet.timestamp / 1e6, rx[0], mapper.joints, pos, valid,
                                 "optical"))
            added.append((time.monotonic_ns() - rx[0]) / 1e6)
            while sub.recv(0) is not None:
                pass
            if len(added) >= n_frames + SKIP and not done.done():
                done.set_result(None)

        await conn.stream_frames(components=["3d"], on_packet=on_packet)
        await asyncio.wait_for(done, 30 + n_frames / 50)
        await conn.stream_frames_stop()
        conn.disconnect()
        return added

    return _percentiles(asyncio.run(session()))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="stream time per run and client (default 10)")
    ap.add_argument("--runs", type=int, default=5, help="runs per client (default 5)")
    ap.add_argument("--quick", action="store_true", help="short run (checks the benchmark works)")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args(argv)
    seconds, runs = (1.0, 3) if args.quick else (args.seconds, args.runs)
    if importlib.util.find_spec("qtm_rt") is None:     # the peer compared against (the bench extra)
        print("needs qtm-rt 3.1.0: pip install -e '.[bench]'", file=sys.stderr)
        return 2
    recording = next((p for p in RECORDINGS if p.exists()), None)
    if recording is None:
        print("needs formats/Qualisys.c3d or the bundled CMU recording", file=sys.stderr)
        return 2
    defer_io_threads()                        # as `coach-live drive` sets up every driver process
    sub = Subscriber("tcp://127.0.0.1:0", bind=True)
    pub = Publisher(sub.endpoint)
    pub.wait_subscribed("frame/", 5.0)
    port = free_port()
    rate = 200.0 if recording.name == "Qualisys.c3d" else 120.0
    n = int(seconds * rate)
    per_run: dict[str, list[tuple[float, float, int]]] = {"driver": [], "qtm_rt": []}
    server: subprocess.Popen | None = None
    try:
        server = _simulator(recording, port)
        for _ in range(runs):                  # alternate, so that both see the same machine state
            per_run["driver"].append(run_driver(port, n, pub, sub))
            per_run["qtm_rt"].append(run_qtm_rt(port, n, pub, sub))
    finally:
        if server is not None:
            server.terminate()
            server.wait(10)
        pub.close()
        sub.close()
    result: dict = {"recording": recording.name, "runs": runs, "seconds_per_run": seconds}
    for name, rows in per_run.items():
        result[f"{name}_added_latency_p50_ms"] = round(float(np.median([r[0] for r in rows])), 4)
        result[f"{name}_added_latency_p99_ms"] = round(float(np.median([r[1] for r in rows])), 4)
        result[f"{name}_p50_ms_per_run"] = [round(r[0], 4) for r in rows]
        result[f"{name}_p99_ms_per_run"] = [round(r[1], 4) for r in rows]
        result[f"{name}_frames_per_run"] = [r[2] for r in rows]
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
