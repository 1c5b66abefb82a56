"""Algorithm 2 (online extremum tracking), on synthetic and real signals: the bundled CMU
recordings (dribble-and-shoot, the first 4 s of 02_05) and, for the README's squat minima, the
shared OpenCap squats1."""

from __future__ import annotations

import numpy as np
import pytest

from coach_live.engine.extrema import END, PEAK, START, VALLEY, ExtremumTracker, find_extrema
from conftest import shared_file

SQUAT_MINIMA_S = [1.36, 3.93, 6.72, 9.39, 12.25]      # shared/data README, squats1 pelvis height


@pytest.fixture(scope="module")
def squat_pelvis_height():
    from coach_live.io import load_markers
    d = load_markers(shared_file("optical/opencap-subject4/squats1.trc"))
    idx = [d.labels.index(n) for n in ("L.ASIS", "L.PSIS", "r.ASIS", "r.PSIS")]
    return d.times - d.times[0], d.points[:, idx, 1].mean(axis=1)


def _stream(tracker, x):
    out = []
    for row in x:
        out += tracker.update((row, np.isfinite(row)))
    return out + tracker.finish()


def test_hand_worked_sequence():
    x = [0, 1, 2, 3, 2, 1, 0, -1, 0, 1, 2, 1]
    ev = find_extrema(np.array(x, float), threshold=3)
    assert [(i, k) for i, k, _, _ in ev] == [(0, START), (3, PEAK), (7, VALLEY), (11, END)]
    assert ev[1][3] == 6 and ev[2][3] == 10          # confirmed threshold samples after the turn
    # with 4, the opening rise (3 samples) never confirms a trend: the falls only set the direction
    assert find_extrema(np.array(x, float), threshold=4)[1:-1] == []
    y = [3, 2, 1, 0, -1, 0, 1, 2, 3, 2, 1, 0, -1]
    assert find_extrema(np.array(y, float), threshold=4)[1:-1] == [(4, VALLEY, -1.0, 8), (8, PEAK, 3.0, 12)]


def test_squat_valleys_match_readme(squat_pelvis_height):
    t, y = squat_pelvis_height
    plain = [t[i] for i, k, _, _ in find_extrema(y, 5) if k == VALLEY]
    for m in SQUAT_MINIMA_S:                           # Algorithm 2 as published finds every squat minimum ...
        assert min(abs(np.array(plain) - m)) <= 0.05
    assert len(plain) > 5                              # ... plus standing sway, which the hysteresis removes
    ev = find_extrema(y, 5, min_delta=0.005)
    valleys = [(t[i], v) for i, k, v, _ in ev if k == VALLEY]
    assert len(valleys) == 5
    assert np.abs(np.array([v[0] for v in valleys]) - SQUAT_MINIMA_S).max() <= 0.05
    assert all(0.63 <= v[1] <= 0.69 for v in valleys)


def test_online_equals_literal_loop_on_real_signals():
    from _bundled import dribble_shoot
    m = dribble_shoot()
    x = m.positions.reshape(m.n_frames, -1).copy()
    x[np.random.default_rng(0).uniform(size=x.shape) < 0.02] = np.nan
    for threshold, min_delta in ((5, 0.0), (3, 0.0), (5, 0.005)):
        tracker = ExtremumTracker(x.shape[1], threshold, min_delta)
        online = _stream(tracker, x)
        assert online == tracker.batch([(r, np.isfinite(r)) for r in x])
        assert sum(e.kind in (PEAK, VALLEY) for e in online) > 20
        for e in online:
            if e.kind in (PEAK, VALLEY):
                assert e.confirmed >= e.index + threshold


def test_peaks_and_valleys_alternate():
    rng = np.random.default_rng(1)
    x = np.sin(np.linspace(0, 20, 600))[:, None] + rng.normal(0, 0.05, (600, 4))
    ev = _stream(ExtremumTracker(4, 5), x)
    for s in range(4):
        kinds = [e.kind for e in ev if e.signal == s and e.kind in (PEAK, VALLEY)]
        assert all(a != b for a, b in zip(kinds, kinds[1:]))
        assert [e.kind for e in ev if e.signal == s][0] == START
        assert [e.kind for e in ev if e.signal == s][-1] == END


def test_masked_samples_and_the_every_finite_default():
    """Samples hidden by ``valid`` are skipped like NaN; ``valid`` None is "every finite value"."""
    from _bundled import dribble_shoot
    m = dribble_shoot()
    x = m.positions.reshape(m.n_frames, -1).copy()
    rng = np.random.default_rng(2)
    valid = rng.uniform(size=x.shape) > 0.05
    x[rng.uniform(size=x.shape) < 0.01] = np.inf
    tracker = ExtremumTracker(x.shape[1], 4, 0.002)
    masked = []
    for row, v in zip(x, valid):
        masked += tracker.update((row, v))
    masked += tracker.finish()
    ref = tracker.batch([(r, v & np.isfinite(r)) for r, v in zip(x, valid)])
    assert masked == ref and sum(e.kind == PEAK for e in ref) > 20
    tracker.reset()
    default = []
    for row in x:
        default += tracker.update((row, None))
    default += tracker.finish()
    assert default == tracker.batch([(r, np.isfinite(r)) for r in x]) != ref


def test_threshold_is_a_duration_converted_with_the_rate():
    from coach_live.engine.extrema import threshold_samples
    assert [threshold_samples(0.05, r) for r in (100.0, 120.0, 250.0, 359.0, 360.0)] == [5, 6, 12, 18, 18]
    assert threshold_samples(0.001, 100.0) == 1 and threshold_samples(0.2, 100.0) == 20


def test_the_whole_recording_table_equals_the_literal_loop_per_signal():
    from coach_live.engine.extrema import extremum_table
    from _bundled import cmu_02_05
    m = cmu_02_05().slice_time(0.0, 4.0)
    x = m.positions.reshape(m.n_frames, -1).copy()
    x[np.random.default_rng(3).uniform(size=x.shape) < 0.02] = np.nan
    for threshold, min_delta in ((5, 0.0), (2, 0.0), (5, 0.005)):
        sig, idx, kind, val = extremum_table(x, threshold, min_delta)
        assert np.all(np.diff(sig) >= 0)
        for s in range(x.shape[1]):
            ref = sorted(find_extrema(x[:, s], threshold, min_delta), key=lambda e: e[0])
            mine = sig == s
            assert [(i, k, v) for i, k, v, _ in ref] == list(zip(idx[mine].tolist(), kind[mine].tolist(),
                                                                  val[mine].tolist()))
