"""C3D fuzz: mutated headers and parameter sections of every real C3D (and the bundled one).

The batch runs through ``benchmarks/fuzz.py`` in child processes, so a segfault inside ezc3d
(which the old reader let through) is counted as a crash instead of killing the test runner.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
COUNT = 240  # a few hundred inputs; seed fixed, so every run feeds the same files


def test_c3d_mutations_only_format_errors(tmp_path):
    out = tmp_path / "fuzz.json"
    subprocess.run([sys.executable, str(REPO / "benchmarks" / "fuzz.py"), "--target", "c3d", "--count",
                    str(COUNT), "--seed", "12", "--json", str(out)], capture_output=True, text=True, cwd=tmp_path)
    res = json.loads(out.read_text())["c3d"]
    assert res["inputs"] == COUNT
    assert res["crashes"] == 0 and res["uncaught"] == 0, res["examples"]
    assert res["ok"] + res["refused"] == COUNT
    assert res["refused"] > COUNT // 4  # the mutations really damage files
