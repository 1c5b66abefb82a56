"""``coach-live demo --headless``: the whole chain as child processes, on the bundled CMU trial."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest


def test_first_strike_is_cut_from_the_right_hand_speed():
    from coach_live.cli.demo import first_strike
    from coach_live.io import load_motion
    from coach_live.paths import bundled_data_dir

    m = load_motion(bundled_data_dir() / "cmu_02_05.c3d")
    start, stop = first_strike(m.times, m.joint("r_hand"), m.rate_hz)
    hand = m.slice_time(start, stop).joint("r_hand")
    speed = np.linalg.norm(np.diff(hand, axis=0), axis=1) * m.rate_hz
    assert speed.max() > 2.5                       # the strike is inside the cut
    assert 0.5 < stop - start < 3.0                # one strike, not the trial (15.45 s)
    assert start < m.times[np.argmax(np.linalg.norm(np.diff(m.joint("r_hand"), axis=0), axis=1) > 2.5 / m.rate_hz)]


@pytest.mark.timeout(120)
def test_demo_headless_writes_snapshot_and_summary_and_leaves_no_children(tmp_path):
    env = dict(os.environ)
    env.pop("DISPLAY", None)
    proc = subprocess.run([sys.executable, "-m", "coach_live", "demo", "--headless", "--seconds", "10",
                           "--out", str(tmp_path), "--size", "640x400"],
                          capture_output=True, text=True, timeout=110, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert (tmp_path / "snapshot.png").stat().st_size > 10_000
    assert summary["frames_received"] > 100
    assert summary["repetitions"], summary
    assert all(np.isfinite(r["score"]) for r in summary["repetitions"])
    assert summary["latency_ms"]["p99"] is not None
    # the snapshot's HUD lists the finished repetitions' scores as whole numbers, the last one last
    hud = " ".join(json.loads((tmp_path / "snapshot.json").read_text())["hud"])
    assert "last " + " ".join(f"{r['score']:.0f}" for r in summary["repetitions"][-5:]) in hud, hud
    assert "0.00" not in hud
    # the recorder's session and its report: the report's scores are the run's repetitions
    assert Path(summary["session"]).parent == tmp_path and Path(summary["session"]).stat().st_size > 10_000
    html = (tmp_path / "report.html").read_text()
    scores = [float(s) for s in re.findall(r'data-score="([^"]+)"', html)]
    assert all(any(abs(s - r["score"]) < 1e-6 for s in scores) for r in summary["repetitions"]), (scores, summary)
    names = {c["name"] for c in summary["children"]}
    assert {"engine", "simulator", "driver"} <= names
    for c in summary["children"]:
        assert c["returncode"] is not None
        assert not psutil.pid_exists(c["pid"]) or psutil.Process(c["pid"]).status() == psutil.STATUS_ZOMBIE


@pytest.mark.timeout(120)
def test_demo_interrupted_stops_every_child(tmp_path):
    import signal

    env = dict(os.environ)
    env.pop("DISPLAY", None)
    proc = subprocess.Popen([sys.executable, "-m", "coach_live", "demo", "--headless", "--seconds", "60",
                             "--out", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=env)
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if "driver running" in line or proc.poll() is not None:
            break
    assert any("driver running" in ln for ln in lines), "".join(lines)
    deadline = time.monotonic() + 60
    while not _recorded_feedback(tmp_path):   # something for the report to show
        assert time.monotonic() < deadline and proc.poll() is None, "no feedback recorded:\n" + "".join(lines)
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    rest = proc.communicate(timeout=60)[0]
    assert proc.returncode == 130, "".join(lines) + rest
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [c["name"] for c in summary["children"]] == ["engine", "recorder", "simulator", "driver"]
    for c in summary["children"]:
        assert c["returncode"] is not None
        assert not psutil.pid_exists(c["pid"]) or psutil.Process(c["pid"]).status() == psutil.STATUS_ZOMBIE
    # interrupted or not, the run's report is there: the recorded session, read after its recorder stopped
    assert f"report: {tmp_path / 'report.html'}" in rest
    assert Path(summary["session"]).name in (tmp_path / "report.html").read_text()


def _recorded_feedback(folder: Path) -> bool:
    """Whether the demo's session file in ``folder`` holds a feedback message (in a complete chunk)."""
    from coach_live import wire
    from coach_live.errors import FormatError
    from coach_live.io.session import SessionReader

    for path in folder.glob("session-*.session"):
        try:
            records = list(SessionReader.open(path).records())
        except FormatError:          # created a moment ago: its header is not all there yet
            continue
        if any(wire.split(data)[0].startswith("feedback/") for _t, data in records):
            return True
    return False


def test_demo_names_the_child_that_failed(tmp_path, monkeypatch):
    """A child that cannot start (here: the engine, its TCP port taken by a real listener) stops
    the demo with the child's own words."""
    import argparse
    import socket

    from coach_live.cli import demo
    from coach_live.errors import CoachLiveError

    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    real = demo.free_ports
    monkeypatch.setattr(demo, "free_ports",
                        lambda count, kind: [port] * count if kind == socket.SOCK_STREAM else real(count, kind))
    parser = argparse.ArgumentParser()
    demo.add_arguments(parser)
    try:
        with pytest.raises(CoachLiveError) as info:
            demo.run(parser.parse_args(["--headless", "--seconds", "5", "--out", str(tmp_path)]))
    finally:
        taken.close()
    assert "engine exited" in str(info.value) and f"cannot bind tcp://127.0.0.1:{port}" in str(info.value)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert all(c["returncode"] is not None for c in summary["children"])
