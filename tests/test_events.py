"""Event-level typed DTW (Table 4.1, Algorithm 3): offline vs a brute-force cell loop, online vs offline."""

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


def test_real_pair_online_equals_offline_columns():
    from coach_live.io import load_motion
    dj1 = load_motion(shared_file("optical/opencap-subject4/DJ1.trc"))
    dj2 = load_motion(shared_file("optical/opencap-subject4/DJ2.trc"))
    j = dj1.joints.index("pelvis")
    exp = _events(dj1.positions[:, j, 1])
    lea = _events(dj2.positions[:, j, 1])
    assert exp[0][0] == START and exp[0][-1] == END and len(exp[0]) >= 4
    d, path = event_dtw(lea, exp)
    np.testing.assert_allclose(d, _brute(*lea, *exp), rtol=1e-12, atol=1e-12)
    online = OnlineEventDTW(*exp)
    for i in range(len(lea[0])):
        (match, col), = online.update((lea[0][i], lea[1][i], lea[2][i]))
        assert np.abs(col - d[i]).max() <= 1e-12
        assert match == int(np.argmin(d[i]))
    # the two drop jumps have the same structure: the optimal path pairs like types throughout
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
