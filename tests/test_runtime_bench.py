"""The live-chain benchmark runs and writes its rows, the messaging floor beside the engine's
CPU (no timing thresholds here: see benchmarks/runtime_bench.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_runtime_bench_reports_the_engine_and_its_messaging_floor(tmp_path):
    out = tmp_path / "runtime.json"
    run = subprocess.run([sys.executable, str(REPO / "benchmarks" / "runtime_bench.py"), "--quick", "--transport",
                          "ipc", "--rate", "240", "--performers", "3", "--json", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    (row,) = json.loads(out.read_text())
    assert (row["transport"], row["rate_hz"], row["performers"]) == ("ipc", 240, 3)
    assert row["sent"] > 0 and row["received"] > 0 and row["dropped"] == 0   # (a slow CI may leave some queued)
    # both are CPU the process really spent on the frames it took in
    assert row["engine_cpu_us_per_frame"] > 0 and row["floor_cpu_us_per_frame"] > 0
