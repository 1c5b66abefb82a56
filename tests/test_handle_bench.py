"""The engine's per-frame breakdown benchmark runs and writes its JSON (no timing thresholds
here: see benchmarks/handle_bench.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_handle_bench_splits_the_engine_time_and_compares_the_codec_with_pickle(tmp_path):
    out = tmp_path / "handle.json"
    run = subprocess.run([sys.executable, str(REPO / "benchmarks" / "handle_bench.py"), "--quick",
                          "--performers", "1", "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    result = json.loads(out.read_text())
    assert result["performers"] == 1 and result["rate_hz"] == 240.0 and result["frames"] == 3 * 300
    split = result["handle"]
    parts = [split[f"{k}_us"] for k in ("decode", "update", "encode", "send")]
    # every frame was decoded, compared, and its feedback encoded and sent: each part took time,
    # the comparison most, and handle() its own bookkeeping besides
    assert all(p > 0 for p in parts) and split["other_us"] > 0
    assert sum(parts) < split["timed_us"] and split["handle_us"] > 0
    assert split["paced_us"] > 0                 # the paced pass ran (and gave every feedback: rc 0)
    codec = result["codec"]
    assert codec["messages"] == 100
    assert all(codec[k] > 0 for k in codec if k.endswith("_us"))
    # the wire format is raw float64 arrays with a small header: smaller than a pickle of the object
    assert 3000 < codec["feedback_bytes"] < codec["feedback_pickle_bytes"]
    assert "handle" in run.stdout and "pickle" in run.stdout
