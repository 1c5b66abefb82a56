"""``coach-live compare`` and ``coach-live expert``: real files in, exact columns out, one-line errors.

All on bundled recordings: the CMU basketball dribble-and-shoot (494 frames, 120 Hz) as learner,
the package's CMU 02_05 (1854 frames, 120 Hz, same 41-marker set) or the dribble itself as expert,
and the 10 s wheelchair-racing trial (700 frames) as a long file."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from coach_live.cli import main
from coach_live.paths import bundled_data_dir

DRIBBLE = "optical/cmu/cmu_dribble_shoot_basketball.c3d"        # 494 frames at 120 Hz
CMU_02_05 = str(bundled_data_dir() / "cmu_02_05.c3d")
COLUMNS = ["frame", "time", "expert_frame", "joint", "dx", "dy", "dz", "distance", "tempo", "timing"]


def test_compare_writes_the_exact_columns(shared, tmp_path, capsys):
    out = tmp_path / "diff.csv"
    rc = main(["compare", CMU_02_05, str(shared(DRIBBLE)), "-o", str(out),
               "--summary", str(tmp_path / "s.json"), "--plot", str(tmp_path / "r.png")])
    assert rc == 0
    with out.open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == COLUMNS
    joints = {r[3] for r in rows[1:]}
    assert len(rows) - 1 == 494 * len(joints)                 # the dribble: 494 frames, same rate
    frames = [int(r[0]) for r in rows[1::len(joints)]]
    assert frames == list(range(494))
    assert float(rows[1 + len(joints)][1]) == pytest.approx(1 / 120)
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
    dribble = str(shared(DRIBBLE))
    assert main(["compare", dribble, dribble, "-o", str(out)]) == 0
    if fmt == "npz":
        with np.load(out) as z:
            assert z["diff"].shape == (494, len(z["joints"]), 3) and z["frame"][-1] == 493
    else:
        doc = json.loads(out.read_text())
        assert doc["columns"] == COLUMNS and len(doc["frames"]) == 494


def test_expert_add_list_show_remove_then_compare_by_name(shared, tmp_path, capsys):
    src = str(shared(DRIBBLE))
    # cut between frames (0.504 s = frame 60.48, 2.504 s = frame 300.48 at 120 Hz): frames 61..300
    assert main(["expert", "add", src, "--name", "dribble", "--from", "0.504", "--to", "2.504"]) == 0
    assert "stored expert 'dribble'" in capsys.readouterr().out
    assert main(["expert", "list"]) == 0
    assert capsys.readouterr().out.split() == ["dribble"]
    assert main(["expert", "show", "dribble"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == 240 and info["from_s"] == 0.504
    out = tmp_path / "d.csv"
    assert main(["compare", "dribble", src, "-o", str(out)]) == 0
    assert out.read_text().splitlines()[0] == ",".join(COLUMNS)
    assert main(["expert", "remove", "dribble"]) == 0
    assert main(["expert", "list"]) == 0
    capsys.readouterr()
    assert main(["expert", "show", "dribble"]) == 2


@pytest.mark.parametrize("args,needle", [
    (["compare", "no_such_expert", "{learner}", "-o", "{tmp}/x.csv"], "no stored expert named"),
    (["compare", "{learner}", "{tmp}/missing.trc", "-o", "{tmp}/x.csv"], "missing.trc"),
    (["expert", "add", "{learner}", "--name", "bad/name"], "invalid expert name"),
    (["expert", "add", "{learner}", "--name", "x", "--from", "2", "--to", "1"], "--to"),
    (["expert", "remove", "ghost"], "no stored expert"),
    (["expert"], "name an action"),
])
def test_bad_input_is_one_line_and_exit_2(shared, tmp_path, args, needle):
    learner = str(shared(DRIBBLE))
    argv = [a.format(learner=learner, tmp=tmp_path) for a in args]
    proc = subprocess.run([sys.executable, "-m", "coach_live", *argv], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr


def test_progress_bar_on_long_files(shared, tmp_path):
    racing = str(shared("optical/kineticstoolkit/racing_full.c3d"))          # 10.00 s, 700 frames
    proc = subprocess.run([sys.executable, "-m", "coach_live", "compare", racing, racing, "-o",
                           str(tmp_path / "d.npz")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "compare [" in proc.stderr and "100%" in proc.stderr and "700/700 frames" in proc.stderr
