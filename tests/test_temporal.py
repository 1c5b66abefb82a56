"""Temporal truth at the TemporalAnalyzer level: real recordings time-stretched, fed the true alignment."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from coach_live.engine.temporal import TemporalAnalyzer, expert_timing_profile
from coach_live.engine.tempo import classify
from coach_live.model import TIMING_FAST, TIMING_OK, TIMING_SLOW
from conftest import shared_file

RATE = 100.0


def _expert(rel: str) -> np.ndarray:
    from coach_live.io import load_motion
    return load_motion(shared_file(rel)).positions


def _warped(expert: np.ndarray, warp):
    """Learner frames at RATE sampling ``expert`` at expert time ``warp(learner time)``; true index."""
    te = np.arange(len(expert)) / RATE
    tl = np.arange(0.0, te[-1] * 1.5, 1.0 / RATE)
    e = warp(tl)
    e = e[e <= te[-1]]
    return CubicSpline(te, expert, axis=0)(e), e * RATE


def _run(expert, learner, true_index, *, jitter=None, **kw):
    profile = expert_timing_profile(expert, RATE)
    ta = TemporalAnalyzer(profile, RATE, expert.shape[1], **kw)
    idx = np.rint(true_index).astype(int)
    if jitter is not None:
        idx = np.clip(idx + jitter, 0, len(expert) - 1)
    out = [ta.update((k, learner[k], int(idx[k])))[0] for k in range(len(learner))]
    tempo = np.array([o[0] for o in out])
    timing = np.array([o[1] for o in out])
    moving = profile["activity"][np.clip(np.rint(true_index).astype(int), 0, len(expert) - 1)] >= ta.still_speed
    return ta, tempo, timing, moving


def _half_warp(duration):
    h = duration / 2
    return lambda t: np.where(t < h / 0.8, 0.8 * t, h + 1.25 * (t - h / 0.8))


@pytest.mark.parametrize("rel", ["optical/opencap-subject4/DJ1.trc", "optical/hamner-subject04/run200.trc"])
@pytest.mark.parametrize("speed,code", [(0.8, TIMING_SLOW), (1.25, TIMING_FAST)])
def test_uniform_stretch(rel, speed, code):
    expert = _expert(rel)
    learner, true_index = _warped(expert, lambda t: speed * t)
    ta, tempo, timing, moving = _run(expert, learner, true_index)
    assert moving.sum() > 0.3 * moving.size
    assert ((timing == code) & moving).sum() >= 0.9 * moving.sum()
    assert np.all(timing[~moving] == TIMING_OK) and np.all(tempo[~moving] == 1.0)
    assert np.abs(np.median(tempo[moving]) - speed) < 0.02
    assert ta.anchors > 0                         # event matches delimited segments


@pytest.mark.parametrize("rel", ["optical/opencap-subject4/DJ1.trc", "optical/hamner-subject04/run200.trc"])
def test_slow_first_half_fast_second(rel):
    expert = _expert(rel)
    learner, true_index = _warped(expert, _half_warp((len(expert) - 1) / RATE))
    _, tempo, timing, moving = _run(expert, learner, true_index)
    first = (true_index < (len(expert) - 1) / 2)[:, None] & moving
    second = ~(true_index < (len(expert) - 1) / 2)[:, None] & moving
    right = np.where((true_index < (len(expert) - 1) / 2)[:, None], TIMING_SLOW, TIMING_FAST)
    hits = (timing == right)
    assert (hits & moving).sum() >= 0.9 * moving.sum()
    assert (hits & first).sum() >= 0.9 * first.sum()
    assert (hits & second).sum() >= 0.8 * second.sum()       # a causal estimate lags the switch a little


def test_same_speed_is_ok_and_jittered_path_still_classifies():
    expert = _expert("optical/opencap-subject4/DJ1.trc")
    learner, true_index = _warped(expert, lambda t: t)
    _, tempo, timing, moving = _run(expert, learner, true_index)
    assert ((timing == TIMING_OK) & moving).sum() >= 0.95 * moving.sum()
    slow, idx = _warped(expert, lambda t: 0.8 * t)
    jitter = np.random.default_rng(0).integers(-1, 2, len(slow))
    _, _, timing, moving = _run(expert, slow, idx, jitter=jitter)
    assert ((timing == TIMING_SLOW) & moving).sum() >= 0.85 * moving.sum()


def test_tolerance_reset_and_shape_check():
    expert = _expert("optical/opencap-subject4/DJ1.trc")
    learner, true_index = _warped(expert, lambda t: 0.8 * t)
    profile = expert_timing_profile(expert, RATE)
    ta = TemporalAnalyzer(profile, RATE, expert.shape[1])
    first = [ta.update((k, learner[k], int(round(true_index[k]))))[0] for k in range(120)]
    ta.reset()
    again = [ta.update((1000 + k, learner[k], int(round(true_index[k]))))[0] for k in range(120)]
    for a, b in zip(first, again):                    # frame numbers restart per repetition
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    ta.set_tolerance(0.5)
    tempo, timing = ta.update((1120, learner[120], int(round(true_index[120]))))[0]
    assert np.array_equal(timing, classify(tempo, 0.5)) and not np.any(timing == TIMING_SLOW)
    with pytest.raises(ValueError, match="signals"):
        TemporalAnalyzer(profile, RATE, expert.shape[1] - 1)


def test_profile_arrays():
    expert = _expert("optical/opencap-subject4/DJ1.trc")
    p = expert_timing_profile(expert, RATE)
    j = expert.shape[1]
    assert len(p["offsets"]) == 3 * j + 1 and p["offsets"][-1] == len(p["event_kind"])
    assert p["activity"].shape == (len(expert), j)
    for s in range(3 * j):
        kinds = p["event_kind"][p["offsets"][s]:p["offsets"][s + 1]]
        assert kinds[0] == 2 and kinds[-1] == 3          # S first, E last
    assert all(isinstance(v, np.ndarray) for v in p.values())


def test_event_matches_the_path_contradicts_are_not_segment_boundaries():
    expert = _expert("optical/opencap-subject4/DJ1.trc")
    learner, true_index = _warped(expert, lambda t: t)
    ta, _, _, _ = _run(expert, learner, true_index)
    assert ta.anchors > 3 * ta.rejected
    shifted, _, _, _ = _run(expert, learner, true_index + 60)       # a path 0.6 s off
    assert shifted.rejected > 3 * shifted.anchors


def _exact_slope(e):
    """Least-squares slope of e against 0, 1, ... as an exact fraction (the reference)."""
    n = len(e)
    x = [Fraction(i) for i in range(n)]
    y = [Fraction(float(v)) for v in e]
    mx, my = sum(x) / n, sum(y) / n
    return sum((a - mx) * (b - my) for a, b in zip(x, y)) / sum((a - mx) ** 2 for a in x)


def test_path_slopes_are_the_exact_least_squares_slope_rounded_once():
    from coach_live.engine.tempo import PathTempo
    rng = np.random.default_rng(4)
    path = PathTempo(4, 12)
    assert np.isnan(path.slopes(0, np.zeros(3, dtype=np.int64))).all() and not path.ready
    e = np.cumsum(rng.integers(0, 3, 60)) + 0.5 * rng.integers(0, 2, 60)   # integer and half frames
    for now in range(60):
        path.push(now, e[now])
        starts = np.array([now - 20, now - 7, now - 2, now, now + 3])
        held = min(now + 1, 12)
        if held < 2:
            assert np.isnan(path.slopes(now, starts)).all()
            continue
        got = path.slopes(now, starts)
        for start, g in zip(starts, got):
            m = min(max(now + 1 - start, 4), held)
            assert g == float(_exact_slope(e[now + 1 - m:now + 1]))
        assert path.expert_at(now - held + 1) == e[now - held + 1] and path.expert_at(now - held) is None
    # a window whose exact slope is 1.15 gives exactly 1.15, on the ok side of the 1 + 0.15 edge
    e = np.round(np.arange(20) * 1.15 * 2) / 2
    e[[10, 14]] += 0.5
    assert _exact_slope(e) == Fraction(23, 20) and float(Fraction(23, 20)) == 1.0 + 0.15
    edge = PathTempo(20, 20)
    for k, v in enumerate(e):
        edge.push(k, v)
    tempo = edge.slopes(19, np.array([0]))
    assert tempo[0] == 1.15 and classify(tempo, 0.15)[0] == TIMING_OK


def _composed(profile, rate, n_joints, items, threshold=5, min_delta=0.005, tolerance=0.15):
    """TemporalAnalyzer's steps written out with the stand-alone stages (one OnlineEventDTW per
    signal, numpy for the still-joint rule): the reference for its one-kernel frame."""
    from coach_live.engine.events import OnlineEventDTW
    from coach_live.engine.extrema import START, ExtremumTracker
    from coach_live.engine.tempo import PathTempo
    o = profile["offsets"]
    kinds, index, values = profile["event_kind"], profile["event_index"], profile["event_value"]
    dtw = [OnlineEventDTW(kinds[o[s]:o[s + 1]], values[o[s]:o[s + 1]], index[o[s]:o[s + 1]] / rate)
           for s in range(3 * n_joints)]
    tracker = ExtremumTracker(3 * n_joints, threshold, min_delta)
    path = PathTempo(12, max(20, 4 * threshold + 2))
    anchor = np.full(n_joints, -10 ** 9)
    anchors = rejected = 0
    moving_all = profile["activity"] >= 0.2
    out = []
    for now, (_, x, e) in enumerate(items):
        path.push(now, float(e))
        for ev in tracker.update((x.reshape(-1), None)):
            j = dtw[ev.signal].match(ev.kind, ev.value, ev.index / rate)
            if ev.kind == START or j < 0:
                continue
            pe = path.expert_at(ev.index)
            if kinds[o[ev.signal] + j] == ev.kind and pe is not None and abs(index[o[ev.signal] + j] - pe) <= 10.0:
                anchor[ev.signal // 3] = max(anchor[ev.signal // 3], ev.index)
                anchors += 1
            else:
                rejected += 1
        tempo = path.slopes(now, np.maximum(anchor, now - 19))
        moving = moving_all[min(max(int(e), 0), len(moving_all) - 1)] & np.isfinite(tempo)
        tempo = np.where(moving, tempo, 1.0)
        out.append((tempo, classify(tempo, tolerance)))
    return out, anchors, rejected


@pytest.mark.parametrize("shift", [0, 60])
def test_frame_kernel_equals_the_composed_stages(shift):
    expert = _expert("optical/hamner-subject04/run200.trc")
    learner, true_index = _warped(expert, _half_warp((len(expert) - 1) / RATE))
    idx = np.clip(np.rint(true_index).astype(int) + shift, 0, len(expert) - 1)
    items = [(50 + k, learner[k], int(idx[k])) for k in range(len(learner))]
    profile = expert_timing_profile(expert, RATE)
    ta = TemporalAnalyzer(profile, RATE, expert.shape[1])
    got = [ta.update(it)[0] for it in items]
    ref, anchors, rejected = _composed(profile, RATE, expert.shape[1], items)
    assert (ta.anchors, ta.rejected) == (anchors, rejected) and anchors + rejected > 100
    for (t, c), (rt, rc) in zip(got, ref):
        assert np.array_equal(t, rt) and np.array_equal(c, rc) and c.dtype == np.int8


def test_inconsistent_profiles_are_refused():
    expert = _expert("optical/opencap-subject4/DJ1.trc")
    profile = expert_timing_profile(expert, RATE)
    j = expert.shape[1]
    bad = dict(profile, activity=profile["activity"][:, 1:])
    with pytest.raises(ValueError, match="activity"):
        TemporalAnalyzer(bad, RATE, j)
    offsets = profile["offsets"].copy()
    offsets[-1] += 1
    with pytest.raises(ValueError, match="offsets"):
        TemporalAnalyzer(dict(profile, offsets=offsets), RATE, j)
    kinds = profile["event_kind"].copy()
    kinds[3] = 9
    with pytest.raises(ValueError, match="kinds"):
        TemporalAnalyzer(dict(profile, event_kind=kinds), RATE, j)


def test_a_deep_copy_mid_stream_carries_its_own_state():
    import copy
    expert = _expert("optical/opencap-subject4/DJ1.trc")
    learner, true_index = _warped(expert, lambda t: 0.8 * t)
    items = [(k, learner[k], int(round(true_index[k]))) for k in range(len(learner))]
    ta = TemporalAnalyzer(expert_timing_profile(expert, RATE), RATE, expert.shape[1])
    for it in items[:100]:
        ta.update(it)
    twin = copy.deepcopy(ta)
    rest = [ta.update(it)[0] for it in items[100:]]
    assert ta.anchors > twin.anchors                  # the original's counters moved, the copy's did not
    for it, (tempo, timing) in zip(items[100:], rest):
        t2, c2 = twin.update(it)[0]
        assert np.array_equal(tempo, t2) and np.array_equal(timing, c2)
    assert (twin.anchors, twin.rejected) == (ta.anchors, ta.rejected)
