"""Helpers for the runtime tests: endpoints, real subprocesses, control requests."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import zmq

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
