"""The team benchmark runs a small team end to end and writes the keys issue 13 names (no timing
thresholds here: the figures are in the README)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.timeout(300)
@pytest.mark.parametrize("transport", ["tcp", "ipc"])
def test_three_athletes_on_two_engines_lose_nothing_and_report_every_key(tmp_path, transport):
    out = tmp_path / "team.json"
    run = subprocess.run([sys.executable, str(REPO / "benchmarks" / "team_bench.py"), "--athletes", "3",
                          "--engines", "2", "--seconds", "1", "--warmup", "0.25", "--transport", transport,
                          "--json", str(out)],
                         capture_output=True, text=True, timeout=280)
    assert run.returncode == 0, run.stdout + run.stderr
    r = json.loads(out.read_text())
    assert {"athletes", "rate_hz", "engines", "sent", "received", "lost", "p50_ms", "p99_ms",
            "engine_cpu_us_per_frame", "cpu_cores_used"} <= set(r)
    assert (r["athletes"], r["rate_hz"], r["engines"], r["transport"]) == (3, 240, 2, transport)
    per_athlete, rest = divmod(r["sent"], 3)                 # every athlete's every frame published:
    assert rest == 0 and abs(per_athlete - 1.25 * 240) <= 1   # 1.25 s at 240 Hz each
    assert r["lost"] == 0 and r["received"] == r["published"] == r["sent"]   # one feedback per frame at lag 0
    assert len(r["recordings"]) == 3                        # a recording of its own for each athlete
    assert 0 < r["p50_ms"] <= r["p99_ms"] <= r["max_ms"]
    assert r["engine_cpu_us_per_frame"] > 0 and r["cpu_cores_used"] > 0
    assert set(r["cpu_cores_by_process"]) == {"broker", "driver", "engine-e1", "engine-e2", "subscribers"}
