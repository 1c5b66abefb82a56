"""Temporal truth at the TemporalAnalyzer level: real recordings time-stretched, fed the true alignment.

The experts are canonical (``Expert.build``), as the comparator gives them to the analyser; the
learners are those poses played at another speed (every joint, so every part is off in time).
The recordings: the bundled CMU dribble-and-shoot (120 Hz, on a fresh clone) for every test; for
breadth the stretch tests also run OpenCap DJ1 and Hamner run200 (100 Hz) from ../shared.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from coach_live.engine.temporal import TemporalAnalyzer, expert_timing_profile
from coach_live.engine.tempo import classify
from coach_live.model import TIMING_FAST, TIMING_OK, TIMING_SLOW
from _bundled import DRIBBLE_SHOOT
from conftest import shared_file

DJ1 = "optical/opencap-subject4/DJ1.trc"
RUN200 = "optical/hamner-subject04/run200.trc"
_EXPERTS: dict = {}


def _canonical(rel: str):
    """The canonical expert of a real recording (built once per test session)."""
    if rel not in _EXPERTS:
        from coach_live.engine.expert import Expert
        from coach_live.io import load_motion
        _EXPERTS[rel] = Expert.build(load_motion(shared_file(rel)), "expert")
    return _EXPERTS[rel]


def _expert(rel: str) -> np.ndarray:
    return np.nan_to_num(_canonical(rel).positions)


def _joints(rel: str) -> tuple[str, ...]:
    return _canonical(rel).joints


def _rate(rel: str) -> float:
    return _canonical(rel).rate_hz


def _analyser(rel: str, **kw) -> TemporalAnalyzer:
    return TemporalAnalyzer(_expert(rel), _rate(rel), _joints(rel), **kw)


def _warped(rel: str, warp):
    """Learner frames at the expert's rate sampling the expert at expert time ``warp(learner
    time)``; true index."""
    expert, rate = _expert(rel), _rate(rel)
    te = np.arange(len(expert)) / rate
    tl = np.arange(0.0, te[-1] * 1.5, 1.0 / rate)
    e = warp(tl)
    e = e[e <= te[-1]]
    return CubicSpline(te, expert, axis=0)(e), e * rate


def _run(rel, learner, true_index, *, jitter=None, **kw):
    expert = _expert(rel)
    ta = _analyser(rel, **kw)
    idx = np.rint(true_index).astype(int)
    if jitter is not None:
        idx = np.clip(idx + jitter, 0, len(expert) - 1)
    out = [ta.update((k, learner[k], int(idx[k])))[0] for k in range(len(learner))]
    tempo = np.array([o[0] for o in out])
    timing = np.array([o[1] for o in out])
    moving = ta._moving[np.clip(np.rint(true_index).astype(int), 0, len(expert) - 1)]
    return ta, tempo, timing, moving


def _half_warp(duration):
    h = duration / 2
    return lambda t: np.where(t < h / 0.8, 0.8 * t, h + 1.25 * (t - h / 0.8))


@pytest.mark.parametrize("rel,speed,code", [(DRIBBLE_SHOOT, 0.8, TIMING_SLOW), (DRIBBLE_SHOOT, 1.25, TIMING_FAST),
                                            (DJ1, 0.8, TIMING_SLOW), (RUN200, 1.25, TIMING_FAST)])
def test_uniform_stretch(rel, speed, code):
    expert = _expert(rel)
    learner, true_index = _warped(rel, lambda t: speed * t)
    ta, tempo, timing, moving = _run(rel, learner, true_index)
    assert moving.sum() > 0.3 * moving.size
    assert ((timing == code) & moving).sum() >= 0.9 * moving.sum()
    assert np.all(timing[~moving] == TIMING_OK) and np.all(tempo[~moving] == 1.0)
    assert np.abs(np.median(tempo[moving]) - speed) < 0.02
    assert ta.anchors > 0                         # event matches delimited segments


@pytest.mark.parametrize("rel", [DRIBBLE_SHOOT, RUN200])
def test_slow_first_half_fast_second(rel):
    expert = _expert(rel)
    learner, true_index = _warped(rel, _half_warp((len(expert) - 1) / _rate(rel)))
    _, tempo, timing, moving = _run(rel, learner, true_index)
    first = (true_index < (len(expert) - 1) / 2)[:, None] & moving
    second = ~(true_index < (len(expert) - 1) / 2)[:, None] & moving
    right = np.where((true_index < (len(expert) - 1) / 2)[:, None], TIMING_SLOW, TIMING_FAST)
    hits = (timing == right)
    assert (hits & moving).sum() >= 0.9 * moving.sum()
    assert (hits & first).sum() >= 0.9 * first.sum()
    assert (hits & second).sum() >= 0.8 * second.sum()       # a causal estimate lags the switch a little


def test_same_speed_is_ok_and_jittered_path_still_classifies():
    rel = DRIBBLE_SHOOT
    expert = _expert(rel)
    learner, true_index = _warped(rel, lambda t: t)
    _, tempo, timing, moving = _run(rel, learner, true_index)
    assert ((timing == TIMING_OK) & moving).sum() >= 0.95 * moving.sum()
    slow, idx = _warped(rel, lambda t: 0.8 * t)
    jitter = np.random.default_rng(0).integers(-1, 2, len(slow))
    for part_timing in (True, False):
        _, _, timing, moving = _run(rel, slow, idx, jitter=jitter, part_timing=part_timing)
        assert ((timing == TIMING_SLOW) & moving).sum() >= 0.85 * moving.sum()


def test_tolerance_reset_and_shape_check():
    rel = DRIBBLE_SHOOT
    expert = _expert(rel)
    learner, true_index = _warped(rel, lambda t: 0.8 * t)
    ta = _analyser(rel)
    first = [ta.update((k, learner[k], int(round(true_index[k]))))[0] for k in range(120)]
    ta.reset()
    again = [ta.update((1000 + k, learner[k], int(round(true_index[k]))))[0] for k in range(120)]
    for a, b in zip(first, again):                    # frame numbers restart per repetition
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    ta.set_tolerance(0.5)
    tempo, timing = ta.update((1120, learner[120], int(round(true_index[120]))))[0]
    assert np.array_equal(timing, classify(tempo, 0.5)) and not np.any(timing == TIMING_SLOW)
    with pytest.raises(ValueError, match="expert poses must be"):
        TemporalAnalyzer(expert[:, 1:], _rate(rel), _joints(rel))
    with pytest.raises(ValueError, match="canonical order"):
        TemporalAnalyzer(expert[:, ::-1], _rate(rel), _joints(rel)[::-1])


def test_profile_arrays_are_algorithm_2_per_signal():
    from coach_live.engine.extrema import END, START, find_extrema
    rel, threshold = DRIBBLE_SHOOT, 6                                    # 0.05 s at 120 Hz
    expert = _expert(rel)
    p = expert_timing_profile(expert, _rate(rel))
    j = expert.shape[1]
    assert len(p["offsets"]) == 3 * j + 1 and p["offsets"][-1] == len(p["event_kind"])
    assert (float(p["threshold_s"]), int(p["threshold"]), float(p["min_delta"])) == (0.05, threshold, 0.005)
    o = p["offsets"]
    for s in range(3 * j):
        kinds = p["event_kind"][o[s]:o[s + 1]]
        assert kinds[0] == START and kinds[-1] == END
        ref = sorted(find_extrema(expert.reshape(len(expert), -1)[:, s], threshold, 0.005), key=lambda e: e[0])
        got = zip(p["event_index"][o[s]:o[s + 1]], kinds, p["event_value"][o[s]:o[s + 1]])
        assert [(i, k, v) for i, k, v, _ in ref] == [(int(i), int(k), float(v)) for i, k, v in got]
    assert all(isinstance(v, np.ndarray) for v in p.values())


def test_event_matches_the_path_contradicts_are_not_segment_boundaries():
    rel = DRIBBLE_SHOOT
    learner, true_index = _warped(rel, lambda t: t)
    for part_timing in (True, False):
        ta, _, _, _ = _run(rel, learner, true_index, part_timing=part_timing)
        assert ta.anchors > 3 * ta.rejected
    off = round(0.6 * _rate(rel))                                                  # a body path 0.6 s off
    shifted, _, _, _ = _run(rel, learner, true_index + off, part_timing=False)
    assert shifted.rejected > 3 * shifted.anchors


def _exact_slope(e):
    """Least-squares slope of e against 0, 1, ... as an exact fraction (the reference)."""
    n = len(e)
    x = [Fraction(i) for i in range(n)]
    y = [Fraction(float(v)) for v in e]
    mx, my = sum(x) / n, sum(y) / n
    return sum((a - mx) * (b - my) for a, b in zip(x, y)) / sum((a - mx) ** 2 for a in x)


def test_path_tempos_are_the_exact_least_squares_slope_rounded_once():
    from coach_live.engine.tempo import PathTempo
    rng = np.random.default_rng(4)
    path = PathTempo(4, 12)
    assert np.isnan(path.tempos(0, np.zeros(3, dtype=np.int64))).all() and not path.ready
    e = np.cumsum(rng.integers(0, 3, 60)) + 0.5 * rng.integers(0, 2, 60)   # integer and half frames
    e = np.maximum.accumulate(e)                                             # a path that never goes back
    for now in range(60):
        path.push(now, e[now])
        starts = np.array([now - 20, now - 7, now - 2, now, now + 3])
        held = min(now + 1, 12)
        if held < 2:
            assert np.isnan(path.tempos(now, starts)).all()
            continue
        got = path.tempos(now, starts)
        for start, g in zip(starts, got):
            m = min(max(now + 1 - start, 4), held)
            assert g == max(float(_exact_slope(e[now + 1 - m:now + 1])), 1.0 / m)
        assert path.expert_at(now - held + 1) == e[now - held + 1] and path.expert_at(now - held) is None
    # a window whose exact slope is 1.15 gives exactly 1.15, on the ok side of the 1 + 0.15 edge
    e = np.round(np.arange(20) * 1.15 * 2) / 2
    e[[10, 14]] += 0.5
    assert _exact_slope(e) == Fraction(23, 20) and float(Fraction(23, 20)) == 1.0 + 0.15
    edge = PathTempo(20, 20)
    for k, v in enumerate(e):
        edge.push(k, v)
    tempo = edge.tempos(19, np.array([0]))
    assert tempo[0] == 1.15 and classify(tempo, 0.15)[0] == TIMING_OK


def test_a_retreating_match_is_recorded_as_no_progress_and_tempo_stays_positive():
    """A live match that goes back (10, 12, 11, 11, 13, 9) is recorded as 10, 12, 12, 12, 13, 13;
    a path that does not advance over m frames reads 1/m, never 0 or below."""
    from coach_live.engine.tempo import PathTempo
    path = PathTempo(2, 8)
    for k, v in enumerate([10, 12, 11, 11, 13, 9]):
        path.push(k, v)
    assert [path.expert_at(k) for k in range(6)] == [10, 12, 12, 12, 13, 13]
    # the last 3 recorded frames 12, 13, 13: slope (−1·12 + 0·13 + 1·13) / 2 = 0.5
    assert path.tempos(5, np.array([3]))[0] == 0.5
    flat = PathTempo(4, 8)
    for k in range(6):
        flat.push(k, 7.0)
    assert flat.tempos(5, np.array([0, 2, 5])).tolist() == [1 / 6, 1 / 4, 1 / 4]


def _part_reference(planes, parents, bodies, bones, half, reach, weights, alpha):
    """Each part's banded asymmetric DTW written out in numpy, column by column: the reference
    for :func:`~coach_live.engine.part_align.part_columns` (matches and evidence per frame).
    A part's band is ±``reach`` around its previous match, kept within ±``half`` of the body's."""
    j_n, _, n = planes.shape
    w0, w1, w2 = weights
    prev = np.full((j_n, n + 2), np.inf)
    evidence = np.zeros((j_n, 2))
    match = np.array(bodies[:1] * j_n)
    out = []
    for t, (b, bone) in enumerate(zip(bodies, bones)):
        blo, bhi = min(max(b - half, 0), n - 1), min(b + half + 1, n)
        at = min(max(b, 0), n - 1)
        for j in range(j_n):
            if parents[j] < 0:
                match[j] = b
                continue
            centre = min(max(match[j], blo), bhi - 1) if t else at
            lo, hi = max(centre - reach, blo), min(centre + reach + 1, bhi)
            d = planes[j, :, lo:hi] - bone[j][:, None]
            c = d[0] ** 2 + d[1] ** 2 + d[2] ** 2
            if t == 0:
                new = c.copy()
            else:
                p = prev[j]
                new = np.minimum(np.minimum(p[lo + 2:hi + 2] + w0 * c, p[lo + 1:hi + 1] + w1 * c), p[lo:hi] + w2 * c)
            if new.min() == np.inf:
                new = c.copy()
            best = int(np.argmin(new))
            prev[j] = np.inf
            prev[j, lo + 2:hi + 2] = new - new[best]
            match[j] = lo + best
            along = ((planes[j, :, at] - bone[j]) ** 2).sum()
            evidence[j] += alpha * (np.array([c[best], along]) - evidence[j])
        out.append((match.copy(), evidence.copy()))
    return out


def _composed(ta, items):
    """TemporalAnalyzer's steps written out with the stand-alone stages (one OnlineEventDTW per
    signal, one PathTempo per joint and for the body, the numpy part alignment, numpy for the
    rules): the reference for its one-kernel frame.  Without part timing every joint counts as
    a root: its path is the body's; so does, with it, a joint whose bone never moves (a hip on
    the pelvis).  The durations are the analyser's defaults in seconds (a tempo window of
    0.12–0.2 s, an anchor within 0.1 s), in frames at the recording's rate."""
    from coach_live.engine.events import OnlineEventDTW
    from coach_live.engine.extrema import START, ExtremumTracker
    from coach_live.engine.tempo import PathTempo
    rate, n_joints = ta.rate_hz, ta.n_joints
    parents = ta._parents if ta.part_timing else np.full(n_joints, -1)
    aligned = (parents >= 0) & ta._local_moving.any(axis=0)
    o, kinds, index, values = ta._offsets, ta._kinds, ta._index, ta._values
    dtw = [OnlineEventDTW(kinds[o[s]:o[s + 1]], values[o[s]:o[s + 1]], index[o[s]:o[s + 1]] / rate)
           for s in range(3 * n_joints)]
    tracker = ExtremumTracker(3 * n_joints, ta.threshold, ta.min_delta)
    shortest = max(2, round(0.12 * rate))
    longest = max(shortest, round(0.2 * rate))
    hold = max(longest, 4 * ta.threshold + 2)
    body = PathTempo(shortest, hold)
    paths = [PathTempo(shortest, hold) for _ in range(n_joints)]
    anchor = np.full(n_joints, -10 ** 9)
    anchors = rejected = 0
    out = []
    bodies = np.maximum.accumulate([e for _, _, e in items])       # the body path never goes back
    bones = [np.where((parents >= 0)[:, None], x - x[np.maximum(parents, 0)], 0.0) for _, x, _ in items]
    parts = _part_reference(ta._planes, np.where(aligned, parents, -1), list(bodies), bones, ta._half, ta._reach,
                            ta._steps, ta._alpha)
    for now, (_, x, e) in enumerate(items):
        body.push(now, float(e))
        match, evidence = parts[now]
        for j in range(n_joints):
            paths[j].push(now, float(match[j]))
        for ev in tracker.update((x.reshape(-1), None)):
            j = dtw[ev.signal].match(ev.kind, ev.value, ev.index / rate)
            if ev.kind == START or j < 0:
                continue
            jt = ev.signal // 3
            path = paths[jt] if aligned[jt] else body
            pe = path.expert_at(ev.index)
            if kinds[o[ev.signal] + j] == ev.kind and pe is not None and abs(index[o[ev.signal] + j] - pe) <= 0.1 * rate:
                anchor[jt] = max(anchor[jt], ev.index)
                anchors += 1
            else:
                rejected += 1
        starts = np.maximum(anchor, now - (longest - 1))
        own = np.array([(paths[j] if aligned[j] else body).tempos(now, starts[j:j + 1])[0]
                        for j in range(n_joints)])
        at = min(max(bodies[now], 0), len(ta._moving) - 1)
        internal = np.empty(n_joints)
        for j in range(n_joints):
            trusted = ta._local_moving[min(max(match[j], 0), len(ta._moving) - 1), j] \
                and evidence[j, 0] < 0.2 * evidence[j, 1]
            internal[j] = internal[parents[j]] if parents[j] >= 0 and not trusted else own[j]
        tempo = np.where(ta._moving[at] & body.ready, internal, 1.0)
        out.append((tempo, classify(tempo, 0.15)))
    return out, anchors, rejected


@pytest.mark.parametrize("shift_s", [0.0, 0.6])
@pytest.mark.parametrize("part_timing", [True, False])
def test_frame_kernel_equals_the_composed_stages(shift_s, part_timing):
    from _engine_util import descendants
    rel = DRIBBLE_SHOOT
    expert, rate = _expert(rel), _rate(rel)
    learner, true_index = _warped(rel, _half_warp((len(expert) - 1) / rate))
    joints = _joints(rel)
    arm = [joints.index(j) for j in descendants(joints, "r_shoulder")]
    learner[:, arm] = np.roll(learner[:, arm], round(0.08 * rate), axis=0)      # the right arm 80 ms late
    idx = np.clip(np.rint(true_index).astype(int) + round(shift_s * rate), 0, len(expert) - 1)
    idx[40:45] -= 3                                                 # a match that retreats a little
    items = [(50 + k, learner[k], int(idx[k])) for k in range(len(learner))]
    ta = _analyser(rel, part_timing=part_timing)
    got = [ta.update(it)[0] for it in items]
    ref, anchors, rejected = _composed(ta, items)
    assert (ta.anchors, ta.rejected) == (anchors, rejected) and anchors + rejected > 100
    for (t, c), (rt, rc) in zip(got, ref):
        assert np.array_equal(t, rt) and np.array_equal(c, rc) and c.dtype == np.int8
        assert np.all(t > 0) and np.isfinite(t).all()


def test_inconsistent_profiles_are_refused():
    rel = DRIBBLE_SHOOT
    expert = _expert(rel)
    profile = expert_timing_profile(expert, _rate(rel))
    offsets = profile["offsets"].copy()
    offsets[-1] += 1
    with pytest.raises(ValueError, match="offsets"):
        _analyser(rel, profile=dict(profile, offsets=offsets))
    kinds = profile["event_kind"].copy()
    kinds[3] = 9
    with pytest.raises(ValueError, match="kinds"):
        _analyser(rel, profile=dict(profile, event_kind=kinds))
    with pytest.raises(ValueError, match="signals"):
        _analyser(rel, profile=dict(profile, offsets=profile["offsets"][:-3]))


def test_a_deep_copy_mid_stream_carries_its_own_state():
    import copy
    rel = DRIBBLE_SHOOT
    learner, true_index = _warped(rel, lambda t: 0.8 * t)
    items = [(k, learner[k], int(round(true_index[k]))) for k in range(len(learner))]
    ta = _analyser(rel)
    for it in items[:100]:
        ta.update(it)
    twin = copy.deepcopy(ta)
    rest = [ta.update(it)[0] for it in items[100:]]
    assert ta.anchors > twin.anchors                  # the original's counters moved, the copy's did not
    for it, (tempo, timing) in zip(items[100:], rest):
        t2, c2 = twin.update(it)[0]
        assert np.array_equal(tempo, t2) and np.array_equal(timing, c2)
    assert (twin.anchors, twin.rejected) == (ta.anchors, ta.rejected)
