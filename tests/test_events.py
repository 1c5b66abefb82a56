"""Event-level typed DTW (Table 4.1, Algorithm 3): offline vs a brute-force cell loop, online vs offline.

Real pairs: two strikes of the bundled CMU 02_05; OpenCap DJ1/DJ2 from ``../shared`` for
breadth (and the pinned match counts) where present."""

from __future__ import annotations

import numpy as np
import pytest

from coach_live.engine.events import TABLE_4_1, OnlineEventDTW, event_cost, event_dtw
from coach_live.engine.extrema import END, PEAK, START, VALLEY, find_extrema
from conftest import shared_file


def _brute(lk, lv, lt, ek, ev, et, w=TABLE_4_1, ts=1.0):
    d = np.full((len(lk) + 1, len(ek) + 1), np.inf)
    d[0, 0] = 0.0
    for i in range(1, len(lk) + 1):
        for j in range(1, len(ek) + 1):
            c = np.sqrt((lv[i - 1] - ev[j - 1]) ** 2 + (ts * (lt[i - 1] - et[j - 1])) ** 2) * w[lk[i - 1], ek[j - 1]]
            d[i, j] = c + min(d[i - 1, j], d[i - 1, j - 1], d[i, j - 1])
    return d[1:, 1:]


def _events(signal, rate=100.0):
    ev = sorted(find_extrema(signal, 5, 0.005), key=lambda e: e[0])
    return (np.array([e[1] for e in ev]), np.array([e[2] for e in ev]), np.array([e[0] for e in ev]) / rate)


def test_table_4_1():
    assert TABLE_4_1[VALLEY, PEAK] == TABLE_4_1[PEAK, VALLEY] == 5
    assert TABLE_4_1[START, END] == TABLE_4_1[END, START] == 8
    assert TABLE_4_1[START, START] == TABLE_4_1[END, END] == 0
    assert event_cost(VALLEY, 0.3, 1.0, np.array([PEAK]), np.array([0.0]), np.array([0.6]))[0] == 5 * 0.5


def test_offline_equals_brute_force_random():
    rng = np.random.default_rng(0)
    for _ in range(5):
        n, m = rng.integers(3, 25, 2)
        lk, ek = rng.integers(0, 4, n), rng.integers(0, 4, m)
        lv, ev = rng.normal(0, 0.3, n), rng.normal(0, 0.3, m)
        lt, et = np.sort(rng.uniform(0, 3, n)), np.sort(rng.uniform(0, 3, m))
        w = rng.uniform(0, 9, (4, 4))
        d, path = event_dtw((lk, lv, lt), (ek, ev, et), w, 0.5)
        ref = _brute(lk, lv, lt, ek, ev, et, w, 0.5)
        assert np.abs(d - ref).max() <= 1e-12 * max(1.0, ref.max())
        assert path[0] == (0, 0) and path[-1] == (n - 1, m - 1)
        cost = sum(np.sqrt((lv[i] - ev[j]) ** 2 + (0.5 * (lt[i] - et[j])) ** 2) * w[lk[i], ek[j]] for i, j in path)
        assert abs(cost - d[-1, -1]) <= 1e-12 * max(1.0, cost)


def _dj(name: str):
    from coach_live.io import load_motion
    return load_motion(shared_file(f"optical/opencap-subject4/{name}.trc"))


def _cmu_strike(start: float, stop: float):
    from _bundled import cmu_02_05
    return cmu_02_05().slice_time(start, stop)


#: real pairs (expert, learner) and the signal (joint, axis) followed: OpenCap DJ1 and DJ2
#: (``../shared``), the pelvis height; two strikes of the bundled CMU 02_05 (1.0–2.6 s as the
#: expert, 2.5–4.1 s as the learner), the right hand's height
PAIRS = {"DJ2-DJ1": (lambda: (_dj("DJ1"), _dj("DJ2")), ("pelvis", 1)),
         "cmu-strikes": (lambda: (_cmu_strike(1.0, 2.6), _cmu_strike(2.5, 4.1)), ("r_hand", 1))}


@pytest.mark.parametrize("pair", list(PAIRS))
def test_real_pair_online_equals_offline_columns(pair):
    load, (joint, axis) = PAIRS[pair]
    expert, learner = load()
    j = expert.joints.index(joint)
    exp = _events(expert.positions[:, j, axis], expert.rate_hz)
    lea = _events(learner.positions[:, j, axis], learner.rate_hz)
    assert exp[0][0] == START and exp[0][-1] == END and len(exp[0]) >= 4
    d, path = event_dtw(lea, exp)
    np.testing.assert_allclose(d, _brute(*lea, *exp), rtol=1e-12, atol=1e-12)
    online = OnlineEventDTW(*exp)
    for i in range(len(lea[0])):
        (match, col), = online.update((lea[0][i], lea[1][i], lea[2][i]))
        assert np.abs(col - d[i]).max() <= 1e-12
        assert match == int(np.argmin(d[i]))
    # the two drop jumps (strikes) have the same structure: the optimal path pairs like types throughout
    assert all(lea[0][a] == exp[0][b] for a, b in path)


def test_online_columns_equal_offline_bit_for_bit_long_sequences():
    """Random typed sequences, expert longer than a repetition's, a time scale and random weights."""
    rng = np.random.default_rng(7)
    for m in (1, 5, 80):
        ek = np.concatenate([[START], rng.integers(0, 2, m - 1)]) if m > 1 else np.array([START])
        ev, et = rng.normal(0, 0.3, m), np.sort(rng.uniform(0, 8, m))
        w = rng.uniform(0, 9, (4, 4))
        n = 30
        lk, lv, lt = rng.integers(0, 4, n), rng.normal(0, 0.3, n), np.sort(rng.uniform(0, 8, n))
        d, _ = event_dtw((lk, lv, lt), (ek, ev, et), w, 0.4)
        online = OnlineEventDTW(ek, ev, et, w, 0.4)
        for i in range(n):
            (match, col), = online.update((int(lk[i]), float(lv[i]), float(lt[i])))
            assert np.array_equal(col, d[i]) and match == int(np.argmin(d[i]))
        online.reset()
        assert online.match(int(lk[0]), float(lv[0]), float(lt[0])) == int(np.argmin(d[0]))
    assert OnlineEventDTW(np.array([], int), np.array([]), np.array([])).update((START, 0.0, 0.0))[0][0] == -1


def test_kinds_outside_the_weight_table_are_refused():
    with pytest.raises(ValueError, match="kinds"):
        OnlineEventDTW(np.array([START, 4]), np.zeros(2), np.arange(2.0))
    with pytest.raises(ValueError, match="square"):
        OnlineEventDTW(np.array([START]), np.zeros(1), np.zeros(1), np.ones((4, 3)))
    online = OnlineEventDTW(np.array([START, PEAK, END]), np.zeros(3), np.arange(3.0))
    with pytest.raises(ValueError, match="kind"):
        online.match(7, 0.0, 0.0)
    assert online.match(START, 0.0, 0.0) == 0


def test_swapping_two_table_4_1_weights_changes_the_match():
    """A learner valley at 1.15 s and 0 m, between an expert valley (1.0 s, −0.2 m) and the peak
    after it (1.2 s, +0.2 m): in value and time it is nearer the peak, so only the type weights
    (a valley–peak pair costs 5×) make it match the valley.  Swapping W[V, V] with W[V, P]
    makes it match the peak.  By hand: the learner's START column is 0, √1.04, + √1.48, + 2·8
    (the expert starts at 1 m: a START pair costs 0 whatever the values); the valley's costs
    are S √(1 + 1.15²), V 0.25·w_VV, P √0.0425·w_VP, E 0.85."""
    expert = (np.array([START, VALLEY, PEAK, END]), np.array([1.0, -0.2, 0.2, 0.0]), np.array([0.0, 1.0, 1.2, 2.0]))
    first = np.cumsum([0.0, np.sqrt(1.04), np.sqrt(1.48), 16.0])
    swapped = TABLE_4_1.copy()
    swapped[VALLEY, [VALLEY, PEAK]] = TABLE_4_1[VALLEY, [PEAK, VALLEY]]
    for weights, w_vv, w_vp, matched in ((TABLE_4_1, 1.0, 5.0, VALLEY), (swapped, 5.0, 1.0, PEAK)):
        online = OnlineEventDTW(*expert, weights=weights)
        (j0, col0), = online.update((START, 0.0, 0.0))
        np.testing.assert_allclose(col0, first, rtol=1e-15)
        (j, col), = online.update((VALLEY, 0.0, 1.15))
        c = np.array([np.sqrt(1 + 1.15 ** 2), 0.25 * w_vv, np.sqrt(0.0425) * w_vp, 0.85])
        d1 = c[1] + first[0]                              # diagonal from the START pair
        d2 = c[2] + min(d1, first[1])
        np.testing.assert_allclose(col, [c[0], d1, d2, c[3] + d2], rtol=1e-12)
        assert j0 == 0 and expert[0][j] == matched


def test_event_weights_are_checked_in_one_line():
    from coach_live.engine.events import event_weights
    assert np.array_equal(event_weights(TABLE_4_1.tolist()), TABLE_4_1)
    for bad, why in (([[1, 2], [3, 4]], "4x4"), (np.full((4, 4), -1.0), "not negative"),
                     (np.full((4, 4), np.nan), "finite"), ("heavy", "4x4")):
        with pytest.raises(ValueError, match=why) as err:
            event_weights(bad)
        assert "\n" not in str(err.value)


def _like_type_matches(expert, learner, weights, rate_hz):
    """(live matches of the same type, live matches, each signal's matched kinds) over every
    coordinate signal of a real pair."""
    same = total = 0
    kinds = {}
    for j, name in enumerate(expert.joints):
        for c in range(3):
            exp = _events(np.nan_to_num(expert.positions[:, j, c]), rate_hz)
            lea = _events(np.nan_to_num(learner.positions[:, j, c]), rate_hz)
            online = OnlineEventDTW(*exp, weights=weights)
            kinds[name, c] = (lea[0], np.array([exp[0][online.match(int(k), float(v), float(t))] for k, v, t in zip(*lea)]))
            same += int(np.sum(kinds[name, c][1] == lea[0]))
            total += len(lea[0])
    return same, total, kinds


def _swapped_rows():
    swapped = TABLE_4_1.copy()
    swapped[[VALLEY, PEAK]] = swapped[[PEAK, VALLEY]]
    return swapped


def test_the_weights_decide_which_real_events_are_matched():
    """DJ2 against DJ1, every coordinate signal: with Table 4.1, 270 of the 291 live matches pair
    events of the same type; with the valley and peak rows swapped (a valley costs least against
    a peak) only 189 do.  On the pelvis height the learner's first peak then matches a valley."""
    dj1, dj2 = _dj("DJ1"), _dj("DJ2")
    like = {}
    for name, weights in (("table", TABLE_4_1), ("swapped", _swapped_rows())):
        same, total, kinds = _like_type_matches(dj1, dj2, weights, 100.0)
        lea, matched = kinds["pelvis", 1]
        assert lea[2] == PEAK and matched[2] == (PEAK if name == "table" else VALLEY)
        like[name] = (same, total)
    assert like == {"table": (270, 291), "swapped": (189, 291)}


def test_the_weights_decide_which_events_of_two_real_strikes_are_matched():
    """Two strikes of the bundled CMU 02_05 (1.0–2.6 s as the expert, 2.5–4.1 s as the learner),
    every coordinate signal: with Table 4.1 most live matches (85 %+) pair events of the same
    type; with the valley and peak rows swapped far fewer do (10 points of the matches fewer).
    On the right hand's X (start, peak, valley, peak, valley, end in both strikes) every event
    matches its own type with Table 4.1; swapped, the learner's first valley matches a peak."""
    expert, learner = _cmu_strike(1.0, 2.6), _cmu_strike(2.5, 4.1)
    table, total, kinds = _like_type_matches(expert, learner, TABLE_4_1, 120.0)
    lea, matched = kinds["r_hand", 0]
    assert lea.tolist() == [START, PEAK, VALLEY, PEAK, VALLEY, END] and np.array_equal(matched, lea)
    swapped, total_swapped, kinds = _like_type_matches(expert, learner, _swapped_rows(), 120.0)
    assert total_swapped == total and kinds["r_hand", 0][1][2] == PEAK
    assert table >= 0.85 * total and swapped <= table - 0.1 * total, (table, swapped, total)
