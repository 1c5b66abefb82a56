"""Helpers for the runtime tests: endpoints, real subprocesses, control requests."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np
import zmq

if TYPE_CHECKING:
    from coach_live.engine.config import EngineConfig
    from coach_live.model import Feedback, Motion

REPO = Path(__file__).resolve().parents[1]

#: Runs one coach-live subcommand module exactly as ``coach-live NAME`` does, but builds a parser
#: with only that module, so these tests do not depend on other parts' subcommands importing.
_RUNNER = """
import argparse, sys
from importlib import import_module
from coach_live.errors import CoachLiveError
name = sys.argv[1]
mod = import_module("coach_live.cli." + name)
p = argparse.ArgumentParser(prog="coach-live " + name)
mod.add_arguments(p)
args = p.parse_args(sys.argv[2:])
try:
    sys.exit(int(mod.run(args) or 0))
except CoachLiveError as exc:
    print(f"coach-live {name}: error: {exc}", file=sys.stderr)
    sys.exit(2)
"""


def free_tcp() -> str:
    """A loopback TCP endpoint on a port that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{s.getsockname()[1]}"


def ipc(tmp: Path, name: str) -> str:
    return f"ipc://{tmp}/{name}"


def start(name: str, *args: str, env: dict | None = None) -> subprocess.Popen:
    """Start ``coach-live NAME ARGS`` as a real process (stdout/stderr captured)."""
    full_env = {**os.environ, "PYTHONPATH": str(REPO), **(env or {})}
    return subprocess.Popen([sys.executable, "-c", _RUNNER, name, *args], cwd=REPO, env=full_env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> tuple[str, str]:
    """SIGTERM the process (if still running) and return its output."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return out, err


def finish(proc: subprocess.Popen, timeout: float = 60.0) -> tuple[str, str]:
    """Wait for a process that ends by itself; its output."""
    return proc.communicate(timeout=timeout)


def control(endpoint: str, request: dict, timeout_s: float = 20.0) -> dict:
    """One JSON request to an engine's control socket."""
    sock = zmq.Context.instance().socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    try:
        sock.send(json.dumps(request).encode())
        if not sock.poll(int(timeout_s * 1000)):
            raise TimeoutError(f"no control reply from {endpoint} within {timeout_s} s")
        return json.loads(sock.recv())
    finally:
        sock.close(0)


def join(pub, sub, topic: str = "", timeout_s: float = 10.0) -> None:
    """Wait until ``pub`` sees ``sub``'s subscription.  Both live in this thread, so the subscriber
    must be polled too: ZeroMQ attaches a new peer (and sends it the subscriptions) only when the
    owning thread calls into the socket."""
    deadline = time.monotonic() + timeout_s
    while not pub.wait_subscribed(topic, 0.02):
        sub.socket.poll(1)
        if time.monotonic() > deadline:
            raise AssertionError(f"no subscription to '{topic}' reached {pub.endpoint}")


def wait_for(pred: Callable[[], object], timeout_s: float = 20.0, every_s: float = 0.05) -> object:
    """Poll ``pred`` until it returns something truthy (returned) or fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(every_s)
    raise AssertionError(f"condition not met within {timeout_s} s")


def drain_probes(pub, subs, probe_pid: str = "probe", kind: str = "hello", timeout_s: float = 10.0) -> None:
    """Wait until every subscriber in ``subs`` receives from ``pub`` (ZeroMQ's slow joiner: a
    subscription reaches a publisher, or a broker, some time after ``connect``), then drop
    whatever they received meanwhile.

    ``pub`` sends probes (a ``kind`` message, ``hello`` or ``frame``, of the performer
    ``probe_pid``, which the test must not otherwise use) until each subscriber has received one;
    the subscribers must subscribe to the probe's topic."""
    from coach_live.model import JOINTS, Frame

    pending = list(subs)
    deadline = time.monotonic() + timeout_s
    seq = 0
    while pending:
        if time.monotonic() > deadline:
            raise AssertionError(f"{len(pending)} subscriber(s) never received from {pub.endpoint}")
        if kind == "hello":
            pub.send_hello(probe_pid, JOINTS)
        else:
            pub.send_frame(Frame(probe_pid, seq, seq / 100, time.monotonic_ns(), JOINTS,
                                 np.zeros((len(JOINTS), 3)), np.ones(len(JOINTS), bool)))
            seq += 1
        for sub in list(pending):
            while (m := sub.recv(0.01)) is not None:
                if m.kind == kind and m.name == probe_pid:
                    pending.remove(sub)
                    break
    for sub in subs:                   # the probes sent after a subscriber's first one
        while sub.recv(0.05) is not None:
            pass


def wait_status(sub, timeout_s: float = 20.0):
    """Wait until ``sub`` receives a ``status/`` message (an engine publishes one every status
    period) and return it.  A socket sends its subscriptions in the order of its topics, so
    when ``status/`` is its last topic, the status proves the publisher has all of them."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = sub.recv(0.2)
        if m is not None and m.kind == "status":
            return m
    raise AssertionError(f"no status message within {timeout_s} s")


# --- live == offline, bit for bit ---------------------------------------------------------------

FIELDS = ("learner", "expert", "expert_velocity", "diff", "distance", "tempo", "timing", "enabled")
SCALARS = ("performer_id", "seq", "frame", "time_s", "expert_frame", "joints", "rep_id", "progress",
           "level", "sensitivity", "directive")


def offline_feedback(expert_path: Path, motion: Motion, pid: str = "p1",
                     config: EngineConfig | None = None) -> list[Feedback]:
    """The offline comparison of ``motion`` (as performer ``pid``) with the expert file: what the
    live engine must publish, row for row."""
    from coach_live.engine.expert import Expert
    from coach_live.engine.offline import compare_motion

    motion.meta["performer_id"] = pid
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return compare_motion(Expert.load(expert_path), motion, config)


def same_rows(live: list[Feedback], offline: list[Feedback], tmp: Path, skip: tuple[str, ...] = ()) -> None:
    """Same feedback, bit for bit (all but the capture timestamp, which is this host's clock)."""
    from coach_live.engine.offline import write_diff

    assert len(live) == len(offline) > 100
    for a, b in zip(live, offline):
        for f in FIELDS:
            x, y = np.asarray(getattr(a, f)), np.asarray(getattr(b, f))
            assert x.tobytes() == y.astype(x.dtype).tobytes(), f
        for f in SCALARS:
            if f not in skip:
                assert getattr(a, f) == getattr(b, f), f
        assert np.asarray(a.score).tobytes() == np.asarray(b.score).tobytes()
        assert [(r.name, r.visible, r.origin.tobytes(), r.vector.tobytes()) for r in a.arrows] == \
            [(r.name, r.visible, np.asarray(r.origin, float).tobytes(), np.asarray(r.vector, float).tobytes())
             for r in b.arrows]
        assert a.events == b.events
    write_diff(live, tmp / "live.csv")
    write_diff(offline, tmp / "offline.csv")
    assert (tmp / "live.csv").read_bytes() == (tmp / "offline.csv").read_bytes()


def collect_feedback(sub, pids: set[str], timeout_s: float = 60.0) -> dict[str, list[Feedback]]:
    """Feedback per performer until each performer's feedback stream ends."""
    out: dict[str, list[Feedback]] = {p: [] for p in pids}
    open_ = set(pids)
    while open_:
        m = sub.recv(timeout_s)
        assert m is not None, f"no feedback for {sorted(open_)} within {timeout_s} s"
        if m.kind == "feedback":
            out[m.name].append(m.body)
        elif m.kind == "end":
            open_.discard(m.name)
    return out


# --- bundled real data: CMU 02_05 (package data), so that these tests run on a fresh clone ----
#
# CMU subject 02 trial 05 (41-marker CMU set, 120 Hz, 1854 frames): the subject stands in place
# and repeats one right-arm movement, a cycle about every 1.5 s (README of the shared corpus: 5
# fast right-hand movements).  Experts are three successive 1.5 s cycles from the start (the
# first one starts where the demo's first strike does); learners are 2.5 s windows (300 frames)
# from later in the trial, so each learner repeats the expert's movement.
EXPERT_WINDOWS_S = ((0.75, 2.25), (2.25, 3.75), (3.75, 5.25))
LEARNER_FRAMES = ((1080, 1380), (1380, 1680), (780, 1080))


def cmu_path() -> Path:
    from coach_live.paths import bundled_data_dir

    return bundled_data_dir() / "cmu_02_05.c3d"


def cmu_expert(k: int, path: Path):
    """Expert ``cmu{k}`` (k = 1, 2, 3) built from CMU 02_05 and saved at ``path``; its path."""
    from _bundled import cmu_02_05
    from coach_live.engine.expert import Expert

    start_s, stop_s = EXPERT_WINDOWS_S[k - 1]
    return Expert.build(cmu_02_05(), f"cmu{k}", start=start_s, stop=stop_s).save(path)


def cmu_learner(k: int):
    """Learner ``k`` (k = 1, 2, 3): a 300-frame window of CMU 02_05, as a clip of its own (times
    from 0, as a recording of just that window would have)."""
    from dataclasses import replace

    from _bundled import cmu_02_05

    a, b = LEARNER_FRAMES[k - 1]
    m = cmu_02_05()
    return replace(m, times=m.times[a:b] - m.times[a], positions=m.positions[a:b], valid=m.valid[a:b])


def cmu_recording(k: int):
    """The NatNet simulator's recording of learner ``k``'s window: CMU 02_05's 41 labelled
    markers (and its joint centres, for ``--skeleton``)."""
    from dataclasses import replace

    from simulators.natnet.recording import load_recording

    a, b = LEARNER_FRAMES[k - 1]
    rec = load_recording(cmu_path())
    return replace(rec, times=rec.times[a:b] - rec.times[a], points=rec.points[a:b], valid=rec.valid[a:b],
                   joints_pos=rec.joints_pos[a:b], joints_valid=rec.joints_valid[a:b])
