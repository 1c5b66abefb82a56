"""``coach-live compare`` and ``coach-live expert``: real files in, exact columns out, one-line errors."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from coach_live.cli import main

DJ = "optical/opencap-subject4/{}.trc"
COLUMNS = ["frame", "time", "expert_frame", "joint", "dx", "dy", "dz", "distance", "tempo", "timing"]


def test_compare_writes_the_exact_columns(shared, tmp_path, capsys):
    out = tmp_path / "diff.csv"
    rc = main(["compare", str(shared(DJ.format("DJ1"))), str(shared(DJ.format("DJAsym1"))), "-o", str(out),
               "--summary", str(tmp_path / "s.json"), "--plot", str(tmp_path / "r.png")])
    assert rc == 0
    with out.open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == COLUMNS
    joints = {r[3] for r in rows[1:]}
    assert len(rows) - 1 == 250 * len(joints)                 # DJAsym1: 250 frames, same rate
    frames = [int(r[0]) for r in rows[1::len(joints)]]
    assert frames == list(range(250))
    assert float(rows[1 + len(joints)][1]) == pytest.approx(0.01)
    assert {r[9] for r in rows[1:]} <= {"ok", "fast", "slow"}
    r = rows[1]
    d = np.array([float(r[4]), float(r[5]), float(r[6])])
    assert float(r[7]) == pytest.approx(np.linalg.norm(d))
    summary = json.loads((tmp_path / "s.json").read_text())
    assert set(summary["per_joint"]) == joints
    assert {"mean_frames", "p95_frames"} <= set(summary["online_vs_offline"])
    assert "repetitions" in summary and "dtw_distance" in summary
    assert sum(summary["timing"].values()) == pytest.approx(1.0)
    assert (tmp_path / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("fmt", ["npz", "json"])
def test_other_formats(shared, tmp_path, fmt):
    out = tmp_path / f"diff.{fmt}"
    assert main(["compare", str(shared(DJ.format("DJ1"))), str(shared(DJ.format("DJ2"))), "-o", str(out)]) == 0
    if fmt == "npz":
        with np.load(out) as z:
            assert z["diff"].shape == (271, len(z["joints"]), 3) and z["frame"][-1] == 270
    else:
        doc = json.loads(out.read_text())
        assert doc["columns"] == COLUMNS and len(doc["frames"]) == 271


def test_expert_add_list_show_remove_then_compare_by_name(shared, tmp_path, capsys):
    src = str(shared(DJ.format("DJ1")))
    assert main(["expert", "add", src, "--name", "dj1", "--from", "0.1", "--to", "2.5"]) == 0
    assert "stored expert 'dj1'" in capsys.readouterr().out
    assert main(["expert", "list"]) == 0
    assert capsys.readouterr().out.split() == ["dj1"]
    assert main(["expert", "show", "dj1"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == 241 and info["from_s"] == 0.1
    out = tmp_path / "d.csv"
    assert main(["compare", "dj1", str(shared(DJ.format("DJ2"))), "-o", str(out)]) == 0
    assert out.read_text().splitlines()[0] == ",".join(COLUMNS)
    assert main(["expert", "remove", "dj1"]) == 0
    assert main(["expert", "list"]) == 0
    capsys.readouterr()
    assert main(["expert", "show", "dj1"]) == 2


@pytest.mark.parametrize("args,needle", [
    (["compare", "no_such_expert", "{learner}", "-o", "{tmp}/x.csv"], "no stored expert named"),
    (["compare", "{learner}", "{tmp}/missing.trc", "-o", "{tmp}/x.csv"], "missing.trc"),
    (["expert", "add", "{learner}", "--name", "bad/name"], "invalid expert name"),
    (["expert", "add", "{learner}", "--name", "x", "--from", "2", "--to", "1"], "--to"),
    (["expert", "remove", "ghost"], "no stored expert"),
    (["expert"], "name an action"),
])
def test_bad_input_is_one_line_and_exit_2(shared, tmp_path, args, needle):
    learner = str(shared(DJ.format("DJ2")))
    argv = [a.format(learner=learner, tmp=tmp_path) for a in args]
    proc = subprocess.run([sys.executable, "-m", "coach_live", *argv], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr


def test_progress_bar_on_long_files(shared, tmp_path):
    squats = str(shared("optical/opencap-subject4/squats1.trc"))          # 13.45 s
    proc = subprocess.run([sys.executable, "-m", "coach_live", "compare", squats, squats, "-o",
                           str(tmp_path / "d.npz")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "compare [" in proc.stderr and "100%" in proc.stderr and "1346/1346 frames" in proc.stderr
