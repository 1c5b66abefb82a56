"""Online extremum tracking per 1-D signal: the source design's Algorithm 2.

Each coordinate of each joint is a signal.  Scanning its samples we count consecutive rises and
consecutive falls; when a run of ``threshold`` rises completes while the confirmed trend was
falling, the sample where that run began is a valley (V); a run of ``threshold`` falls after a
rising trend marks a peak (P) at the start of the falls.  The first confirmed trend only sets
the direction.  Start (S) is each signal's first valid sample and end (E) its last one (emitted
by ``finish``).  Equal consecutive samples neither extend nor break a run.  An optional
``min_delta`` (default 0, i.e. Algorithm 2 as published) also requires the confirming run to
have moved that far, a hysteresis for noisy still signals.  Confirmation costs ``threshold``
samples of delay.

:class:`ExtremumTracker` runs the compiled :func:`track_sample` (one call per frame for all J·3
signals; the temporal analyser's frame kernel calls it too); :func:`find_extrema` is the literal
per-signal loop, the batch reference.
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
        d = self.n_signals
        self._i = np.zeros(1, dtype=np.int64)          # index of the next sample
        self._prev = np.zeros(d)
        self._prev_i = np.full(d, -1, dtype=np.int64)  # -1: no valid sample yet
        # signed length of the current run: +r after r rises, −r after r falls (a rise ends a
        # fall run and vice versa; an equal sample changes nothing), and where it began
        self._run = np.zeros(d, dtype=np.int64)
        self._run_at = np.zeros(d, dtype=np.int64)
        self._run_val = np.zeros(d)
        self._trend = np.zeros(d, dtype=np.int64)      # confirmed trend: +1 rising, −1 falling, 0 none
        # this sample's events (at most one per signal), written by the kernel
        self._ev_signal = np.zeros(d, dtype=np.int64)
        self._ev_index = np.zeros(d, dtype=np.int64)
        self._ev_kind = np.zeros(d, dtype=np.int64)
        self._ev_value = np.zeros(d)

    def update(self, item: tuple[np.ndarray, np.ndarray | None]) -> list[Event]:
        """One sample of every signal; ``valid`` None means "every finite value"."""
        x, valid = item
        x = np.asarray(x, dtype=np.float64).reshape(self.n_signals)
        valid = self._all_valid if valid is None else np.asarray(valid, dtype=bool).reshape(self.n_signals)
        n = track_sample(x, valid, self.threshold, self.min_delta, self._i, self._prev, self._prev_i,
                         self._run, self._run_at, self._run_val, self._trend,
                         self._ev_signal, self._ev_index, self._ev_kind, self._ev_value)
        if n == 0:
            return []
        i = int(self._i[0]) - 1
        return [Event(s, at, kind, value, i) for s, at, kind, value in
                zip(self._ev_signal[:n].tolist(), self._ev_index[:n].tolist(),
                    self._ev_kind[:n].tolist(), self._ev_value[:n].tolist())]

    def finish(self) -> list[Event]:
        end = int(self._i[0])
        return [Event(int(s), int(self._prev_i[s]), END, float(self._prev[s]), end)
                for s in np.flatnonzero(self._prev_i >= 0)]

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
                 prev: np.ndarray, prev_i: np.ndarray, run: np.ndarray, run_at: np.ndarray,
                 run_val: np.ndarray, trend: np.ndarray, ev_signal: np.ndarray, ev_index: np.ndarray,
                 ev_kind: np.ndarray, ev_value: np.ndarray) -> int:
    """Algorithm 2 for one sample of every signal, on the tracker's state arrays (updated in place).

    ``next_i[0]`` is the sample's index (then advanced); a sample counts where ``valid`` and
    finite.  The sample's events (START, or a VALLEY/PEAK confirmed now; at most one per signal,
    in signal order) go to ``ev_*[:n]``; returns ``n``.  Per signal, the steps of
    :func:`find_extrema` with one signed run length instead of two counters.
    """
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
