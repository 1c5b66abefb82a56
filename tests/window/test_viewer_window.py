"""The glfw window path, checked in a separate process under Xvfb (EGL and GLX contexts must not
share a process)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.window
CHECK = Path(__file__).with_name("_window_check.py")


def test_click_slider_and_keys_in_a_real_window():
    if shutil.which("xvfb-run") is None:
        pytest.skip("xvfb-run not found (Debian package 'xvfb'); the window path cannot be tested here")
    env = dict(os.environ)
    env.pop("DISPLAY", None)
    proc = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1280x720x24", sys.executable, str(CHECK)],
                          capture_output=True, text=True, timeout=120, env=env)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert out.count("ok ") >= 9 and "ok paced run" in out, out


def test_demo_with_a_window_starts_the_viewer_and_stops_everything(tmp_path):
    """``coach-live demo`` on a display: five children, the viewer among them, all gone after."""
    if shutil.which("xvfb-run") is None:
        pytest.skip("xvfb-run not found (Debian package 'xvfb'); the window path cannot be tested here")
    import json

    import psutil

    env = dict(os.environ)
    env.pop("DISPLAY", None)
    proc = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1280x720x24", sys.executable, "-m", "coach_live",
                           "demo", "--seconds", "8", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120, env=env)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "viewer running" in out and "close the window or press Ctrl-C" in out, out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [c["name"] for c in summary["children"]] == ["engine", "recorder", "simulator", "driver", "viewer"]
    for c in summary["children"]:
        assert c["returncode"] is not None
        assert not psutil.pid_exists(c["pid"]) or psutil.Process(c["pid"]).status() == psutil.STATUS_ZOMBIE
