"""``coach-live simulate xbus`` and ``coach-live drive xbus`` as processes, frames over ZeroMQ.

The simulated sensors follow the bundled CMU dribble-and-shoot (494 frames, short to
synthesise); the bundled wheelchair racing (upper body only) is the recording that lacks segments."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import shared_file
from coach_live.runtime.bus import Subscriber

DRIBBLE = "optical/cmu/cmu_dribble_shoot_basketball.c3d"

REPO = Path(__file__).resolve().parents[1]


def _cli(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "coach_live", *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


#: Hang guards, not timing claims: a simulator synthesises its sensors before it opens its ports,
#: which on a loaded 2-core machine took more than 20 s in one of twenty suite runs.
START_S = 120.0
FRAMES_S = 60.0


def _wait_for_paths(sim: subprocess.Popen, paths: list[Path]) -> None:
    """Wait until the simulator has opened every link in ``paths`` (or has exited, or START_S)."""
    deadline = time.monotonic() + START_S
    while not all(p.exists() for p in paths) and sim.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert all(p.exists() for p in paths), sim.stderr.read() if sim.poll() is not None else "no links"


def test_simulator_and_driver_processes_publish_frames(tmp_path):
    trc = shared_file(DRIBBLE)
    link = tmp_path / "mti"
    segs = ("pelvis", "trunk", "r_thigh", "l_thigh")
    sim = _cli("simulate", "xbus", str(trc), "--link", str(link), "--segments", ",".join(segs),
               "--speed", "2", "--loop")
    drv = None
    sub = Subscriber(f"ipc://{tmp_path}/frames", topics=("frame/",), bind=True)
    try:
        _wait_for_paths(sim, [Path(f"{link}-{s}") for s in segs])
        drv = _cli("drive", "xbus", *[a for s in segs for a in ("--port", f"{s}={link}-{s}")],
                   "--performer", "ath1", "--frames", f"ipc://{tmp_path}/frames")
        frames = []
        deadline = time.monotonic() + FRAMES_S
        while len(frames) < 20 and time.monotonic() < deadline:
            msg = sub.recv(0.5)
            if msg is not None and msg.kind == "frame":
                frames.append(msg.body)
        assert len(frames) >= 20, drv.stderr.read() if drv.poll() is not None else "no frames"
        f = frames[-1]
        assert f.performer_id == "ath1" and "r_knee" in f.joints and "r_ankle" in f.joints
        assert f.time_s > 2.0  # after the 2 s calibration pose
    finally:
        sub.socket.close()
        if drv is not None:
            _stop(drv)
        _stop(sim)


def test_bus_simulator_and_driver_processes(tmp_path):
    trc = shared_file(DRIBBLE)
    link = tmp_path / "bus"
    segs = "pelvis,r_thigh,l_thigh"
    sim = _cli("simulate", "xbus", str(trc), "--link", str(link), "--segments", segs, "--bus", "--loop")
    drv = None
    sub = Subscriber(f"ipc://{tmp_path}/frames", topics=("frame/",), bind=True)
    try:
        _wait_for_paths(sim, [link])
        drv = _cli("drive", "xbus", "--bus", f"{link}={segs}", "--frames", f"ipc://{tmp_path}/frames")
        got = None
        deadline = time.monotonic() + FRAMES_S
        while got is None and time.monotonic() < deadline:
            msg = sub.recv(0.5)
            if msg is not None and msg.kind == "frame":
                got = msg.body
        assert got is not None, drv.stderr.read() if drv.poll() is not None else "no frames"
        assert "l_knee" in got.joints and "r_knee" in got.joints
    finally:
        sub.socket.close()
        if drv is not None:
            _stop(drv)
        _stop(sim)


@pytest.mark.parametrize("args, message", [
    (("drive", "xbus"), "no sensors"),
    (("drive", "xbus", "--port", "tail=/dev/x"), "unknown segment 'tail'"),
    (("drive", "xbus", "--bus", "/dev/x"), "write PATH=SEGMENT,SEGMENT"),
    (("drive", "xbus", "--port", "/nonexistent/tty"), "cannot open serial port"),
    (("simulate", "xbus", "/nonexistent.trc"), "does not exist"),
    (("simulate", "xbus", "x.trc", "--noise", "1,2"), "needs 3 comma-separated numbers"),
])
def test_user_errors_are_one_line(args, message):
    p = _cli(*args, env={**os.environ})
    out, err = p.communicate(timeout=30)
    assert p.returncode == 2
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


@pytest.mark.parametrize("segments, message", [
    ("pelvis,tail", "unknown segment(s) tail"),
    ("r_thigh", "lacks the joints to build segment(s) r_thigh"),   # racing has no leg markers
])
def test_bad_simulator_segments_are_one_line(segments, message):
    trc = shared_file("optical/kineticstoolkit/racing_full.c3d")
    p = _cli("simulate", "xbus", str(trc), "--segments", segments, env={**os.environ})
    out, err = p.communicate(timeout=60)
    assert p.returncode == 2
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_suit_with_a_shared_port_builds_one_bus_device(tmp_path):
    import argparse

    from coach_live.errors import ConfigError
    from drivers.xbus import add_arguments, build_driver

    suit = tmp_path / "suit.toml"
    suit.write_text('[suit]\nname = "bus"\n[sensors.pelvis]\nport = "/dev/a"\n'
                    '[sensors.r_thigh]\nport = "/dev/a"\nbus_id = 5\n[sensors.trunk]\nport = "/dev/b"\n')
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    driver = build_driver(parser.parse_args(["--suit", str(suit)]))
    assert [d.port for d in driver.devices] == ["/dev/a", "/dev/b"]
    assert driver.devices[0].bus == {1: "pelvis", 5: "r_thigh"}
    suit.write_text('[sensors.pelvis]\nport = "/dev/a"\nbus_id = 0\n')
    with pytest.raises(ConfigError, match="bus_id"):
        build_driver(parser.parse_args(["--suit", str(suit)]))
