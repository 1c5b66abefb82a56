"""The simulated HID link stays on loopback unless the user opts in.

``coach-live simulate joycon|dualsense --host H`` and ``coach-live drive joycon|dualsense
--device tcp://H:P`` speak plain TCP without authentication or encryption, so an address other
than 127.0.0.1 / ::1 / localhost is refused in one line naming the opt-in flag
(``--allow-remote`` for the simulators, ``--allow-remote-device`` for the drivers), before any
socket is bound or connected.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from conftest import shared_file

CLI = [sys.executable, "-m", "coach_live"]
#: 0.0.0.0 is every interface; 192.0.2.1 is a documentation address (RFC 5737), never local
REMOTE = ["0.0.0.0", "192.0.2.1"]


def _one_line_refusal(args: list[str], flag: str) -> str:
    out = subprocess.run(CLI + args, capture_output=True, text=True, timeout=30)
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 1, out.stderr
    assert "refusing" in lines[0] and flag in lines[0] and "Traceback" not in out.stderr
    return lines[0]


@pytest.mark.parametrize("kind", ["joycon", "dualsense"])
@pytest.mark.parametrize("host", REMOTE)
def test_simulator_refuses_a_non_loopback_host(kind, host):
    recording = str(shared_file("imu/scikit-kinematics/data_xsens.txt"))
    line = _one_line_refusal(["simulate", kind, recording, "--host", host, "--port", "0"], "--allow-remote")
    assert host in line


@pytest.mark.parametrize("kind", ["joycon", "dualsense"])
@pytest.mark.parametrize("host", [*REMOTE, "example.invalid"])
def test_driver_refuses_a_non_loopback_device(kind, host):
    line = _one_line_refusal(["drive", kind, "--device", f"tcp://{host}:7000", "--count", "1"],
                             "--allow-remote-device")
    assert f"tcp://{host}:7000" in line
