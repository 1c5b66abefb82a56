"""Online extremum tracking per 1-D signal: the source design's Algorithm 2.

Each coordinate of each joint is a signal.  Scanning its samples we count consecutive rises and
consecutive falls; when a run of ``threshold`` rises completes while the confirmed trend was
falling, the sample where that run began is a valley (V); a run of ``threshold`` falls after a
rising trend marks a peak (P) at the start of the falls.  The first confirmed trend only sets
the direction.  Start (S) is each signal's first valid sample and end (E) its last one (emitted
by ``finish``).  Equal consecutive samples neither extend nor break a run.  An optional
``min_delta`` (default 0, i.e. Algorithm 2 as published) also requires the confirming run to
have moved that far, a hysteresis for noisy still signals.  Confirmation costs ``threshold``
samples of delay.  Here ``threshold`` counts samples; the engine sets it as a duration
(:func:`threshold_samples`: 0.05 s is the source design's 5 samples at 100 Hz).

:class:`ExtremumTracker` runs the compiled :func:`track_sample` (one call per frame for all J·3
signals; the temporal analyser's frame kernel calls it too); :func:`extremum_table` runs it over
a whole recording (an expert's events); :func:`find_extrema` is the literal per-signal loop, the
batch reference.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..jit import kernel
from ..stage import Stage

#: Event types, in the row/column order of the source design's Table 4.1.
VALLEY, PEAK, START, END = 0, 1, 2, 3
KIND_NAMES = ("V", "P", "S", "E")
#: Rows of the tracker's integer state (one column per signal): the last valid sample's index
#: (−1: none yet); the signed length of the current run (+r after r rises, −r after r falls; a
#: rise ends a fall run and vice versa, an equal sample changes nothing) and where it began;
#: the confirmed trend (+1 rising, −1 falling, 0 none); this sample's events (at most one per
#: signal): signal, index, kind.
PREV_I, RUN, RUN_AT, TREND, EV_SIGNAL, EV_INDEX, EV_KIND = range(7)
#: Rows of its float state: the last valid sample, the value where the run began, the events' values.
PREV, RUN_VAL, EV_VALUE = range(3)


def threshold_samples(threshold_s: float, rate_hz: float) -> int:
    """Algorithm 2's run length in samples for a threshold given as a duration: at least 1.

    The source design counts samples (5 at its 100 Hz); a duration keeps the segmentation
    equally fine at any capture rate (0.05 s is 5 samples at 100 Hz, 18 at 360 Hz).
    """
    return max(1, int(round(float(threshold_s) * float(rate_hz))))


class Event(NamedTuple):
    """One typed event of one signal: sample ``index`` (from the tracker's start), confirmed at
    sample ``confirmed`` (``index + threshold`` or later for V/P)."""

    signal: int
    index: int
    kind: int
    value: float
    confirmed: int


class ExtremumTracker(Stage):
    """Algorithm 2 on ``n_signals`` channels at once: ``update((x, valid))`` → new events."""

    def __init__(self, n_signals: int, threshold: int = 5, min_delta: float = 0.0):
        if int(threshold) < 1:
            raise ValueError(f"threshold must be at least 1 sample, got {threshold}")
        self.n_signals = int(n_signals)
        self.threshold = int(threshold)
        self.min_delta = float(min_delta)
        self._all_valid = np.ones(self.n_signals, dtype=bool)   # the ``valid`` of an item that gives None
        self.reset()

    def reset(self) -> None:
        self._i = np.zeros(1, dtype=np.int64)          # index of the next sample
        # the state in two arrays (rows PREV_I ... and PREV ...), so a kernel takes it in two arguments
        self._ints = np.zeros((7, self.n_signals), dtype=np.int64)
        self._ints[PREV_I] = -1
        self._floats = np.zeros((3, self.n_signals))

    def update(self, item: tuple[np.ndarray, np.ndarray | None]) -> list[Event]:
        """One sample of every signal; ``valid`` None means "every finite value"."""
        x, valid = item
        x = np.asarray(x, dtype=np.float64).reshape(self.n_signals)
        valid = self._all_valid if valid is None else np.asarray(valid, dtype=bool).reshape(self.n_signals)
        n = track_sample(x, valid, self.threshold, self.min_delta, self._i, self._ints, self._floats)
        if n == 0:
            return []
        i = int(self._i[0]) - 1
        ints = self._ints
        return [Event(s, at, kind, value, i) for s, at, kind, value in
                zip(ints[EV_SIGNAL, :n].tolist(), ints[EV_INDEX, :n].tolist(),
                    ints[EV_KIND, :n].tolist(), self._floats[EV_VALUE, :n].tolist())]

    def finish(self) -> list[Event]:
        end = int(self._i[0])
        prev_i = self._ints[PREV_I]
        return [Event(int(s), int(prev_i[s]), END, float(self._floats[PREV, s]), end)
                for s in np.flatnonzero(prev_i >= 0)]

    def batch(self, items: list) -> list[Event]:
        if not items:
            return []
        x = np.array([np.asarray(it[0], dtype=np.float64).reshape(self.n_signals) for it in items])
        v = np.array([np.asarray(it[1], dtype=bool).reshape(self.n_signals) for it in items])
        x = np.where(v, x, np.nan)
        events = []
        for s in range(self.n_signals):
            events.extend(Event(s, *e) for e in find_extrema(x[:, s], self.threshold, self.min_delta))
        return sorted(events, key=lambda e: (e.confirmed, e.signal))

    @classmethod
    def _unit_test_params(cls) -> list[dict]:
        return [{"n_signals": 3}, {"n_signals": 5, "threshold": 2}, {"n_signals": 2, "threshold": 4, "min_delta": 0.05}]

    @classmethod
    def _conformance_inputs(cls, params: dict, n: int, rng: np.random.Generator) -> list:
        d = params["n_signals"]
        t = np.arange(n)[:, None] / 50.0
        x = np.sin(2 * np.pi * t * rng.uniform(0.3, 2.0, d)) + rng.normal(0, 0.02, (n, d))
        x[rng.uniform(size=(n, d)) < 0.02] = np.nan
        return [(x[k], np.isfinite(x[k])) for k in range(n)]


@kernel
def track_sample(x: np.ndarray, valid: np.ndarray, threshold: int, min_delta: float, next_i: np.ndarray,
                 ints: np.ndarray, floats: np.ndarray) -> int:
    """Algorithm 2 for one sample of every signal, on the tracker's state arrays (updated in place).

    ``next_i[0]`` is the sample's index (then advanced); ``ints`` / ``floats`` hold the state by
    the rows :data:`PREV_I` … / :data:`PREV` …; a sample counts where ``valid`` and finite.  The
    sample's events (START, or a VALLEY/PEAK confirmed now; at most one per signal, in signal
    order) go to the first ``n`` columns of the event rows; returns ``n``.  Per signal, the steps
    of :func:`find_extrema` with one signed run length instead of two counters.
    """
    prev_i, run, run_at, trend = ints[PREV_I], ints[RUN], ints[RUN_AT], ints[TREND]
    ev_signal, ev_index, ev_kind = ints[EV_SIGNAL], ints[EV_INDEX], ints[EV_KIND]
    prev, run_val, ev_value = floats[PREV], floats[RUN_VAL], floats[EV_VALUE]
    i = next_i[0]
    next_i[0] = i + 1
    n = 0
    for s in range(len(x)):
        v = x[s]
        if not (valid[s] and math.isfinite(v)):
            continue
        if prev_i[s] < 0:
            ev_signal[n], ev_index[n], ev_kind[n], ev_value[n] = s, i, START, v
            n += 1
        elif v != prev[s]:
            step = 1 if v > prev[s] else -1
            if step * run[s] > 0:
                run[s] += step
            else:                                   # a new run, beginning at the previous sample
                run[s] = step
                run_at[s] = prev_i[s]
                run_val[s] = prev[s]
            if step * run[s] >= threshold and step != trend[s] and abs(v - run_val[s]) >= min_delta:
                if trend[s] == -step:               # the trend turns: the run's start is the extremum
                    ev_signal[n], ev_index[n], ev_value[n] = s, run_at[s], run_val[s]
                    ev_kind[n] = VALLEY if step > 0 else PEAK
                    n += 1
                trend[s] = step
        prev[s] = v
        prev_i[s] = i
    return n


def extremum_table(x: np.ndarray, threshold: int = 5,
                   min_delta: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every signal's events of a whole recording ``x`` (T, S) at once, with END: the arrays
    ``(signal, index, kind, value)`` sorted by signal, then index (START before END at one index).

    One compiled pass (:func:`track_all`) instead of :func:`find_extrema` per signal, whose
    events per signal it equals; it builds an expert's event sequences in milliseconds, also
    when the threshold changes while a comparison runs.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    t, s = x.shape
    cap = s * (t // max(int(threshold), 1) + 3)        # V/P alternate, ≥ threshold samples apart
    sig, idx, kind = (np.empty(cap, dtype=np.int64) for _ in range(3))
    val = np.empty(cap)
    n = track_all(x, int(threshold), float(min_delta), sig, idx, kind, val)
    order = np.lexsort((idx[:n], sig[:n]))              # stable: confirmation order breaks ties
    return sig[:n][order], idx[:n][order], kind[:n][order], val[:n][order]


@kernel
def track_all(x: np.ndarray, threshold: int, min_delta: float, sig: np.ndarray, idx: np.ndarray,
              kind: np.ndarray, val: np.ndarray) -> int:
    """:func:`track_sample` over every row of ``x`` from a fresh state, then each signal's END;
    the events in confirmation order into ``sig/idx/kind/val`` (returns how many)."""
    t, d = x.shape
    next_i = np.zeros(1, dtype=np.int64)
    ints = np.zeros((7, d), dtype=np.int64)
    ints[PREV_I] = -1
    floats = np.zeros((3, d))
    valid = np.ones(d, dtype=np.bool_)
    n = 0
    for i in range(t):
        k = track_sample(x[i], valid, threshold, min_delta, next_i, ints, floats)
        for e in range(k):
            sig[n], idx[n], kind[n] = ints[EV_SIGNAL, e], ints[EV_INDEX, e], ints[EV_KIND, e]
            val[n] = floats[EV_VALUE, e]
            n += 1
    for s in range(d):
        if ints[PREV_I, s] >= 0:
            sig[n], idx[n], kind[n], val[n] = s, ints[PREV_I, s], END, floats[PREV, s]
            n += 1
    return n


def find_extrema(signal: np.ndarray, threshold: int = 5,
                 min_delta: float = 0.0) -> list[tuple[int, int, float, int]]:
    """Algorithm 2 on one whole signal: ``(index, kind, value, confirmed)`` in confirmation order.

    NaN samples are skipped (runs continue across them).  The literal loop the online tracker
    must reproduce.
    """
    out: list[tuple[int, int, float, int]] = []
    prev_i = -1
    prev = 0.0
    rises = falls = 0
    rise_at = fall_at = 0
    rise_val = fall_val = 0.0
    trend = 0
    for i, x in enumerate(np.asarray(signal, dtype=np.float64)):
        if not np.isfinite(x):
            continue
        if prev_i < 0:
            out.append((i, START, float(x), i))
        elif x > prev:
            if rises == 0:
                rise_at, rise_val = prev_i, prev
            rises, falls = rises + 1, 0
            if rises >= threshold and trend != 1 and x - rise_val >= min_delta:
                if trend == -1:
                    out.append((rise_at, VALLEY, float(rise_val), i))
                trend = 1
        elif x < prev:
            if falls == 0:
                fall_at, fall_val = prev_i, prev
            falls, rises = falls + 1, 0
            if falls >= threshold and trend != -1 and fall_val - x >= min_delta:
                if trend == 1:
                    out.append((fall_at, PEAK, float(fall_val), i))
                trend = -1
        prev_i, prev = i, float(x)
    if prev_i >= 0:
        out.append((prev_i, END, prev, len(signal)))
    return out
