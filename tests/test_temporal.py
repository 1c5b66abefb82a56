"""Temporal truth at the TemporalAnalyzer level: real recordings time-stretched, fed the true alignment."""

from __future__ import annotations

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
