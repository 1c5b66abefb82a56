"""``coach-live simulate joycon|dualsense`` and ``coach-live drive joycon|dualsense`` as processes.

The simulator serves its device on a loopback TCP port and prints the endpoint; the driver
process connects with ``--device`` and, without a suit, prints the samples as CSV.
"""

from __future__ import annotations

import signal
import subprocess
import sys

import numpy as np
import pytest

from conftest import shared_file
from simulators.joycon.recording import load_imu_recording

CLI = [sys.executable, "-m", "coach_live"]


def _start_simulator(kind: str, recording: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(CLI + ["simulate", kind, recording, "--port", "0"],
                            stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()
    if "tcp://" not in line:
        proc.kill()
        pytest.fail(f"simulator did not announce its endpoint: {line!r} {proc.stderr.read()}")
    return proc, line.strip().rsplit(" ", 1)[-1]


def _stop(sim: subprocess.Popen) -> None:
    """Ctrl-C the simulator and wait for it; killed if it has not gone in 10 s (never left behind)."""
    sim.send_signal(signal.SIGINT)
    try:
        sim.wait(10)
    except subprocess.TimeoutExpired:
        sim.kill()
        sim.wait()
        raise


@pytest.mark.parametrize("kind,rate", [("joycon", 200.0), ("dualsense", 250.0)])
def test_driver_process_reads_simulator_process(kind, rate):
    path = shared_file("imu/scikit-kinematics/data_xsens.txt")
    sim, endpoint = _start_simulator(kind, str(path))
    try:
        out = subprocess.run(CLI + ["drive", kind, "--device", endpoint, "--count", "9"],
                             capture_output=True, text=True, timeout=60)
    finally:
        _stop(sim)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0] == "sensor,time_s,acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z" and len(lines) == 10
    rows = np.array([[float(v) for v in ln.split(",")[1:]] for ln in lines[1:]])
    assert np.allclose(np.diff(rows[:, 0]), 1 / rate)
    acc, gyr = load_imu_recording(path).at(rows[:, 0])
    assert np.abs(rows[:, 1:4] - acc).max() < 0.01 and np.abs(rows[:, 4:7] - gyr).max() < 0.01
    assert sim.returncode == 0


def test_bad_recording_is_one_line_error(tmp_path):
    bad = tmp_path / "x.csv"
    bad.write_text("a,b,c\n1,2,3\n")
    for args in (["simulate", "joycon", str(tmp_path / "missing.csv")], ["simulate", "dualsense", str(bad)]):
        out = subprocess.run(CLI + args, capture_output=True, text=True, timeout=60)
        assert out.returncode == 2
        assert len(out.stderr.strip().splitlines()) == 1 and "IMU recording" in out.stderr


def test_driver_without_device_is_one_line_error():
    out = subprocess.run(CLI + ["drive", "joycon", "--device", "tcp://127.0.0.1:1"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1
    assert "simulate" in out.stderr


def test_sigterm_ends_the_published_stream(tmp_path):
    """A driver process stopped with SIGTERM (how the demo and service managers stop it) still says
    ``end``, so the engine flushes that performer's last frames."""
    from coach_live.runtime.bus import Subscriber
    from _rigs import one_sensor_suit

    sim, endpoint = _start_simulator("joycon", str(shared_file("imu/scikit-kinematics/data_xsens.txt")))
    suit = one_sensor_suit(tmp_path, "SIM-JC-0001", "jc")
    sub = Subscriber("tcp://127.0.0.1:0", ("frame/", "hello/"), bind=True)
    drv = subprocess.Popen(CLI + ["drive", "joycon", "--device", endpoint, "--suit", str(suit),
                                  "--sensor-id", "jc", "--performer", "ath1", "--frames", sub.endpoint],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        kinds = []
        while kinds.count("frame") < 20:
            msg = sub.recv(30.0)
            assert msg is not None, "no frames from the driver: " + (drv.stderr.read() if drv.poll() else "")
            kinds.append(msg.kind)
        assert kinds[0] == "hello"
        drv.send_signal(signal.SIGTERM)
        assert drv.wait(20) == 0
        while (msg := sub.recv(5.0)) is not None and msg.kind != "end":
            pass
        assert msg is not None and msg.kind == "end" and msg.topic == "frame/ath1"
    finally:
        if drv.poll() is None:
            drv.kill()
        _stop(sim)
        sub.close()
