"""The inertial benchmark runs and writes its JSON (no timing thresholds here: see benchmarks/)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_bench_writes_p50_and_p99(tmp_path):
    out = tmp_path / "bench.json"
    subprocess.run([sys.executable, str(REPO / "benchmarks" / "inertial_bench.py"), "--frames", "60",
                    "--json", str(out)], check=True, capture_output=True, timeout=120)
    result = json.loads(out.read_text())
    assert result["sensors"] == 17 and result["rate_hz"] == 240.0
    assert 0 < result["p50_ms"] <= result["p99_ms"]
    assert result["device_quaternion_path"]["frames"] == 50
