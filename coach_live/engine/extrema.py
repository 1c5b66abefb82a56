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

:class:`ExtremumTracker` is vectorised over channels (one call per frame for all J·3 signals);
:func:`find_extrema` is the literal per-signal loop, the batch reference.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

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
        self.reset()

    def reset(self) -> None:
        d = self.n_signals
        self._i = 0                                   # index of the next sample
        self._prev = np.zeros(d)
        self._prev_i = np.full(d, -1, dtype=np.int64)  # -1: no valid sample yet
        # signed length of the current run: +r after r rises, −r after r falls (a rise ends a
        # fall run and vice versa; an equal sample changes nothing), and where it began
        self._run = np.zeros(d)
        self._run_at = np.zeros(d, dtype=np.int64)
        self._run_val = np.zeros(d)
        self._trend = np.zeros(d)                     # confirmed trend: +1 rising, −1 falling, 0 none
        self._all_seen = d == 0                        # every signal has had a valid sample

    def update(self, item: tuple[np.ndarray, np.ndarray | None]) -> list[Event]:
        """One sample of every signal; ``valid`` None means "every finite value"."""
        x, valid = item
        x = np.asarray(x, dtype=np.float64).reshape(self.n_signals)
        i = self._i
        self._i += 1
        if self._all_seen and valid is None and math.isfinite(x.sum()):   # (an overflow takes the long way)
            return self._update_all(x, np.sign(x - self._prev), i)
        ok = np.isfinite(x)
        if valid is not None:
            ok &= np.asarray(valid, dtype=bool).reshape(self.n_signals)
        if self._all_seen and ok.all():
            return self._update_all(x, np.sign(x - self._prev), i)
        has_prev = self._prev_i >= 0
        first = ok & ~has_prev
        seen = ok & has_prev
        step = np.sign(np.where(seen, x - self._prev, 0.0))
        confirm = self._runs(x, step)
        np.copyto(self._prev, x, where=ok)
        np.copyto(self._prev_i, i, where=ok)
        self._all_seen = bool((self._prev_i >= 0).all())
        if confirm is None:
            if not first.any():
                return []
            confirm = np.zeros(self.n_signals, dtype=bool)
        return self._events(x, i, first, confirm)

    def _update_all(self, x: np.ndarray, step: np.ndarray, i: int) -> list[Event]:
        """The common case: every signal has a previous sample and this one is valid."""
        confirm = self._runs(x, step)
        self._prev[:] = x
        self._prev_i.fill(i)
        if confirm is None:
            return []
        return self._events(x, i, None, confirm)

    def _runs(self, x: np.ndarray, step: np.ndarray) -> np.ndarray | None:
        """Advance the runs by one sample (``step`` = sign of the change, 0 when equal or not
        seen); which signals confirm a trend in the direction of their step (None when none
        does: the usual case, decided before the value checks)."""
        p = step * self._run                 # > 0: the run goes on; ≤ 0 with a step: a new run
        length = np.maximum(p, 0.0)
        sq = step * step                     # 1 for a step, 0 for none
        length += sq                         # the run's length after this sample when stepping, else 0
        start = length == 1.0                # a run begins at the previous sample
        np.copyto(self._run_at, self._prev_i, where=start)
        np.copyto(self._run_val, self._prev, where=start)
        moved = sq > 0.0
        np.copyto(self._run, length * step, where=moved)
        confirm = length >= self.threshold   # a trend is only confirmed on a step in its direction
        confirm &= step != self._trend
        if not confirm.any():
            return None
        confirm &= np.abs(x - self._run_val) >= self.min_delta
        return confirm

    def _events(self, x: np.ndarray, i: int, first: np.ndarray | None, confirm: np.ndarray) -> list[Event]:
        events: list[Event] = []
        hits = confirm if first is None else first | confirm
        for s in np.flatnonzero(hits).tolist():
            if first is not None and first[s]:
                events.append(Event(s, i, START, float(x[s]), i))
            elif self._run[s] > 0:
                if self._trend[s] == -1:
                    events.append(Event(s, int(self._run_at[s]), VALLEY, float(self._run_val[s]), i))
                self._trend[s] = 1.0
            else:
                if self._trend[s] == 1:
                    events.append(Event(s, int(self._run_at[s]), PEAK, float(self._run_val[s]), i))
                self._trend[s] = -1.0
        return events

    def finish(self) -> list[Event]:
        return [Event(int(s), int(self._prev_i[s]), END, float(self._prev[s]), self._i)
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
