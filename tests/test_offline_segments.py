"""A learner file whose time jumps forward: the offline comparison starts a new segment there, as
the live engine does, instead of resampling across the gap (one output per expert period: for a
one-hour gap at 120 Hz, 432,000 made-up rows).  Data: the bundled CMU 02_05 recording."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from coach_live.cli import main
from coach_live.engine.expert import Expert
from coach_live.engine.offline import run_compare
from coach_live.engine.stream_time import CLOCK_RESET, MAX_TIME_GAP_S, TIME_JUMP, StreamTime
from coach_live.io import load_motion, save_motion
from coach_live.paths import bundled_data_dir

GAP_S = 3600.0


@pytest.fixture(scope="module")
def cmu():
    return load_motion(bundled_data_dir() / "cmu_02_05.c3d").slice_time(0.0, 4.0)


def _with_gap(motion, at: int, gap_s: float):
    times = motion.times.copy()
    times[at:] += gap_s
    return replace(motion, times=times)


def test_stream_time_verdicts_at_the_limits():
    clock = StreamTime(0.1, 2.0)
    assert [clock.observe(t) for t in (0.0, 0.01, 2.01)] == [None, None, None]  # a 2.0 s step is bridged
    assert clock.observe(4.02) == TIME_JUMP                                      # 2.01 s is not
    assert clock.observe(3.95) is None                                           # 0.07 s back: jitter
    assert clock.observe(3.9) == CLOCK_RESET                                     # 0.12 s back: a reset
    assert clock.observe(float("nan")) is None and clock.newest == 3.9
    assert MAX_TIME_GAP_S == 2.0


def test_a_one_hour_gap_in_a_file_gives_two_segments_and_nothing_for_the_gap(cmu):
    expert = Expert.build(cmu, "cmu")
    at = cmu.n_frames // 2
    starts: list[tuple[int, float]] = []
    feedback, comp = run_compare(expert, _with_gap(cmu, at, GAP_S), segments=starts)
    gap_start = float(cmu.times[at] - cmu.times[0]) + GAP_S
    assert [t for _, t in starts] == [0.0, pytest.approx(gap_start)]
    assert len(feedback) < cmu.n_frames + 10  # about one row per learner frame, none for the gap
    # each segment is compared as if its part were a file of its own (times from its start)
    part = lambda sl: replace(cmu, times=cmu.times[sl], positions=cmu.positions[sl], valid=cmu.valid[sl])  # noqa: E731
    before, _ = run_compare(expert, part(slice(0, at)))
    after, _ = run_compare(expert, part(slice(at, None)))
    assert len(feedback) == len(before) + len(after) and [i for i, _ in starts] == [0, len(before)]
    for a, b in zip(feedback, before + after):
        assert (a.frame, a.expert_frame) == (b.frame, b.expert_frame) and a.time_s == pytest.approx(b.time_s, abs=1e-9)
        assert np.allclose(a.diff, b.diff, equal_nan=True)


def test_without_a_gap_there_is_one_segment(cmu):
    starts: list[tuple[int, float]] = []
    feedback, _ = run_compare(Expert.build(cmu, "cmu"), _with_gap(cmu, 10, MAX_TIME_GAP_S * 0.9), segments=starts)
    assert starts == [(0, 0.0)] and len(feedback) > cmu.n_frames + MAX_TIME_GAP_S * 0.9 * cmu.rate_hz * 0.9


def test_compare_cli_says_where_the_time_jumped(cmu, tmp_path, capsys):
    learner = tmp_path / "gap.npz"
    save_motion(_with_gap(cmu, 240, GAP_S), learner)
    expert = tmp_path / "cmu.npz"
    save_motion(cmu, expert)
    summary_path = tmp_path / "s.json"
    assert main(["compare", str(expert), str(learner), "-o", str(tmp_path / "d.csv"),
                 "--summary", str(summary_path)]) == 0
    out = capsys.readouterr().out
    assert "compared as 2 segments" in out and f"{240 / cmu.rate_hz + GAP_S:.3f} s" in out
    doc = json.loads(summary_path.read_text())          # the last segment's: its frames, its comparator
    assert doc["frames"] == cmu.n_frames - 240 == doc["stats"]["frames_in"]
