"""NatNet benchmark: decode rate, added latency UDP receive → ZeroMQ publish, reconnect time.

- ``decode_packets_per_s``: ``protocol.decode`` of one bitstream-3.1 FRAMEOFDATA with 51 labelled
  markers (plus their marker-set block) and a 21-bone skeleton, on one core.
  ``frame_to_joints_per_s`` adds the driver's per-frame joint mapping (``_Mapper.apply``).
- ``added_latency_p50_ms`` / ``_p99_ms``: the real chain — our simulator (its own process)
  replaying OpenCap DJAsym1 (51 markers) over loopback UDP, the NatNet driver, and a
  ``runtime.bus.Publisher`` sending to a bound subscriber, in a process set up the way
  ``coach-live drive`` sets up every driver process (``defer_io_threads``) — timed from
  ``time.monotonic_ns()`` right after ``recvfrom`` to the return of ``send_frame``, each frame
  against its own datagram's receive time.
- ``reconnect_s``: the simulator is stopped, restarted on the same ports, and the time from the
  restart to the next frame the driver delivers is measured.

    python benchmarks/natnet_bench.py [--json PATH] [--quick]

Targets (issue 5): ≥ 20,000 packets/s decode; p99 added latency ≤ 0.5 ms; reconnect ≤ 1 s.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from _natnet_util import free_udp_ports  # noqa: E402
from conftest import SHARED_DATA  # noqa: E402

from coach_live.runtime.bus import Publisher, Subscriber, defer_io_threads  # noqa: E402
from drivers.natnet import protocol as P  # noqa: E402
from drivers.natnet.driver import NatNetDriver, _Mapper  # noqa: E402
from simulators.natnet.recording import load_recording  # noqa: E402
from simulators.natnet.server import NatNetServer  # noqa: E402

RECORDING = SHARED_DATA / "optical" / "opencap-subject4" / "DJAsym1.trc"


def bench_decode(rec, seconds: float) -> dict:
    server = NatNetServer(rec, command_port=0, data_port=0, skeleton=True)
    try:
        frame = server.frame(100, 0, time.monotonic_ns())
        model = server.modeldef
    finally:
        server.close()
    assert len(frame.labeled) == 51 and len(frame.skeletons[0].rigid_bodies) >= 18
    out = {"frame_bytes": len(P.encode_frame(frame, (3, 1)))}
    for v in ((3, 1), (4, 1)):
        pkt = P.encode_frame(frame, v)
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            for _ in range(1000):
                P.decode(pkt, v)
            n += 1000
        out[f"decode_packets_per_s_{v[0]}{v[1]}"] = round(n / (time.perf_counter() - t0))
    mapper = _Mapper(model, None, "markers")
    pkt = P.encode_frame(frame, (3, 1))
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(200):
            mapper.apply(P.decode(pkt, (3, 1)).body)
        n += 200
    out["frame_to_joints_per_s"] = round(n / (time.perf_counter() - t0))
    out["decode_packets_per_s"] = out["decode_packets_per_s_31"]
    return out


def _simulator_process(ports: list[int]) -> subprocess.Popen:
    """``coach-live simulate natnet`` in its own process (no GIL shared with the driver)."""
    code = ("import argparse, sys, simulators.natnet as m; p = argparse.ArgumentParser(); "
            "m.add_arguments(p); sys.exit(m.run(p.parse_args(sys.argv[1:])))")
    return subprocess.Popen([sys.executable, "-c", code, str(RECORDING), "--loop", "--wait",
                             "--command-port", str(ports[0]), "--data-port", str(ports[1])],
                            cwd=REPO, stdout=subprocess.DEVNULL)


def bench_latency(rec, n_frames: int) -> dict:
    defer_io_threads()                 # as `coach-live drive` sets up every driver process
    sub = Subscriber("tcp://127.0.0.1:0", bind=True)
    pub = Publisher(sub.endpoint)
    pub.wait_subscribed("frame/", 5.0)
    ports = free_udp_ports(2)
    server = _simulator_process(ports)
    driver = NatNetDriver("127.0.0.1", command_port=ports[0])
    # The receive time of each delivered frame, in delivery order: the driver computes a
    # frame's capture time exactly once, for the frames it delivers (not for those it drops as
    # late or unmappable), so each frame pairs with its own datagram's receive time.
    recv_times: deque[int] = deque()
    capture_ns = driver._capture_ns

    def spy(rf):
        recv_times.append(rf.recv_ns)
        return capture_ns(rf)

    driver._capture_ns = spy  # type: ignore[method-assign]
    added: list[float] = []
    try:
        deadline = time.monotonic() + n_frames / rec.rate_hz + 10
        while len(added) < n_frames and time.monotonic() < deadline:
            frames = driver.read(0.05)
            assert len(frames) == len(recv_times), "frames and receive times out of step"
            for f in frames:
                pub.send_frame(f)
                added.append((time.monotonic_ns() - recv_times.popleft()) / 1e6)
            while sub.recv(0) is not None:
                pass
        warm = added[20:]                                  # skip connection start-up
        st = driver.status()
    finally:
        driver.close()
        server.terminate()
        server.wait(10)
        pub.close()
        sub.close()
    return {"added_latency_p50_ms": round(float(np.percentile(warm, 50)), 4),
            "added_latency_p99_ms": round(float(np.percentile(warm, 99)), 4),
            "added_latency_max_ms": round(float(np.max(warm)), 4),
            "latency_frames": len(warm), "driver_lost": st["lost"], "driver_late": st["late"]}


def bench_reconnect(rec, tries: int) -> dict:
    times = []
    for _ in range(tries):
        server = NatNetServer(rec, command_port=0, data_port=0, loop=True).start()
        cp, dp = server.command_port, server.data_port
        driver = NatNetDriver("127.0.0.1", command_port=cp)
        try:
            while not driver.read(0.05):
                pass
            server.close()
            t_end = time.monotonic() + 1.5                 # long enough for the driver to notice
            while time.monotonic() < t_end:
                driver.read(0.05)
            server = NatNetServer(rec, command_port=cp, data_port=dp, loop=True).start()
            t0 = time.monotonic()
            while not driver.read(0.01):
                if time.monotonic() - t0 > 10:
                    raise RuntimeError("driver did not reconnect within 10 s")
            times.append(time.monotonic() - t0)
        finally:
            driver.close()
            server.close()
    return {"reconnect_s": round(max(times), 3), "reconnect_s_all": [round(t, 3) for t in times]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    ap.add_argument("--quick", action="store_true", help="short run (checks the benchmark works)")
    args = ap.parse_args(argv)
    if not RECORDING.exists():
        print(f"needs {RECORDING} (set COACH_LIVE_SHARED_DATA)", file=sys.stderr)
        return 2
    rec = load_recording(RECORDING)
    result = {"recording": RECORDING.name, "markers": len(rec.labels)}
    result.update(bench_decode(rec, 0.3 if args.quick else 2.0))
    result.update(bench_latency(rec, 200 if args.quick else 2000))
    result.update(bench_reconnect(rec, 1 if args.quick else 3))
    result["targets_met"] = bool(result["decode_packets_per_s"] >= 20_000
                                 and result["added_latency_p99_ms"] <= 0.5 and result["reconnect_s"] <= 1.0)
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
