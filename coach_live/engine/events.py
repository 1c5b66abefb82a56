"""Event-level DTW over typed extremum sequences (the source design's Algorithm 3, Table 4.1).

Local cost of pairing a learner event ``a`` with an expert event ``b``:
``sqrt((value_a − value_b)² + (time_scale · (time_a − time_b))²) · W[kind_a, kind_b]``
— the value-and-time distance of Algorithm 3 (read as a Euclidean distance in (value, time);
values in metres, times in seconds, ``time_scale`` in metres per second trades them), weighted by
the type table (rows/columns V, P, S, E).  Recurrence (symmetric1):
``D(i, j) = c(i, j) + min(D(i−1, j), D(i−1, j−1), D(i, j−1))``.

Online (:class:`OnlineEventDTW`), each confirmed learner event adds one column over the expert's
events, computed with the prefix-sum / running-minimum form (algorithms.md §2.2), so column t
equals column t of the offline matrix exactly; the live match of the newest learner event is
``argmin_j D(t, j)`` (open end).  Event sequences are tens of events per repetition: below
``NUMPY_FROM`` expert events the online column is a plain float loop, above it the numpy form
(about a dozen array calls, whose cost hardly grows with the length).  Both do the same
operations in the same order as the offline :func:`event_dtw` (prefix sums and running minima
are sequential in numpy), hence the same numbers bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from .align import column_symmetric1
from .extrema import END, PEAK, START, VALLEY  # codes 0..3 index TABLE_4_1
from ..stage import Stage

#: Expert sequences at least this long take the numpy column (shorter ones the float loop,
#: whose per-event cost grows with the length while numpy's call overhead stays fixed; they
#: cost the same at about 36 events).
NUMPY_FROM = 36

#: Table 4.1 of the source design: rows/columns V, P, S, E.
TABLE_4_1 = np.array([[1.0, 5.0, 1.0, 1.0],
                      [5.0, 1.0, 1.0, 1.0],
                      [1.0, 1.0, 0.0, 8.0],
                      [1.0, 1.0, 8.0, 0.0]])


def event_cost(kind: int, value: float, time: float, kinds: np.ndarray, values: np.ndarray,
               times: np.ndarray, weights: np.ndarray = TABLE_4_1, time_scale: float = 1.0) -> np.ndarray:
    """Cost of one learner event against every expert event: (M,)."""
    dist = np.sqrt((values - value) ** 2 + (time_scale * (times - time)) ** 2)
    return dist * weights[int(kind), kinds]


def _column(prev: np.ndarray | None, c: np.ndarray) -> np.ndarray:
    """One symmetric1 DTW column from the previous one (None for the first): the frame
    aligner's prefix-sum / running-minimum column, row 0 continuing horizontally from ``prev[0]``."""
    return np.cumsum(c) if prev is None else column_symmetric1(prev, c, prev[0])


def event_dtw(learner: tuple[np.ndarray, np.ndarray, np.ndarray], expert: tuple[np.ndarray, np.ndarray, np.ndarray],
              weights: np.ndarray = TABLE_4_1, time_scale: float = 1.0) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Offline typed DTW: ``(D (n_learner, n_expert), optimal path [(i, j), ...])``.

    ``learner`` / ``expert`` are ``(kinds, values, times)`` arrays.
    """
    lk, lv, lt = (np.asarray(a) for a in learner)
    ek, ev, et = (np.asarray(a) for a in expert)
    ek = ek.astype(np.int64)
    d = np.empty((len(lk), len(ek)))
    prev = None
    for i in range(len(lk)):
        prev = _column(prev, event_cost(lk[i], lv[i], lt[i], ek, ev, et, weights, time_scale))
        d[i] = prev
    path = []
    i, j = len(lk) - 1, len(ek) - 1
    while i >= 0 and j >= 0:
        path.append((i, j))
        if i == 0 and j == 0:
            break
        cands = []
        if i > 0 and j > 0:
            cands.append((d[i - 1, j - 1], i - 1, j - 1))
        if i > 0:
            cands.append((d[i - 1, j], i - 1, j))
        if j > 0:
            cands.append((d[i, j - 1], i, j - 1))
        _, i, j = min(cands, key=lambda c: c[0])
    return d, path[::-1]


class OnlineEventDTW(Stage):
    """Typed DTW of a stream of learner events against a fixed expert event sequence.

    ``update((kind, value, time))`` → ``[(j, D_t)]``: the expert event the newest learner event
    matches (open-end argmin) and the DTW column.  State: one column.
    """

    def __init__(self, kinds: np.ndarray, values: np.ndarray, times: np.ndarray,
                 weights: np.ndarray | None = None, time_scale: float = 1.0):
        self.kinds = np.asarray(kinds, dtype=np.int64)
        self.values = np.asarray(values, dtype=np.float64)
        self.times = np.asarray(times, dtype=np.float64)
        self.weights = TABLE_4_1 if weights is None else np.asarray(weights, dtype=np.float64)
        self.time_scale = float(time_scale)
        # per learner event kind: the type weight of every expert event, as plain floats
        self._rows = [self.weights[k, self.kinds].tolist() for k in range(len(self.weights))]
        self._values = self.values.tolist()
        self._times = self.times.tolist()
        self._vectorised = len(self.kinds) >= NUMPY_FROM
        self._row_arrays = [np.ascontiguousarray(self.weights[k, self.kinds]) for k in range(len(self.weights))]
        self.reset()

    def reset(self) -> None:
        self._col: list[float] | np.ndarray | None = None

    def update(self, item: tuple[int, float, float]) -> list[tuple[int, np.ndarray]]:
        if len(self.kinds) == 0:
            return [(-1, np.empty(0))]
        j = self.match(*item)
        return [(j, np.array(self._col))]

    def match(self, kind: int, value: float, time: float) -> int:
        """Add one learner event; the expert event it matches (−1 when the expert has none).

        Plain float arithmetic over the expert's few events (tens per repetition): the same
        operations, in the same order, as :func:`event_cost` and :func:`_column` (so the same
        numbers), without a dozen numpy calls on ten-element arrays per event.
        """
        if not self._values:
            return -1
        if self._vectorised:
            return self._match_numpy(int(kind), float(value), float(time))
        w = self._rows[int(kind)]
        ts = self.time_scale
        cost = []
        for v, t, wk in zip(self._values, self._times, w):
            dv, dt = v - value, t - time
            if ts != 1.0:
                dt *= ts
            cost.append(math.sqrt(dv * dv + dt * dt) * wk)
        prev = self._col
        col = []
        acc = 0.0
        if prev is None:
            for c in cost:
                acc += c
                col.append(acc)
        else:
            g = prev[0]
            for i, c in enumerate(cost):
                if i:
                    a = prev[i] if prev[i] < prev[i - 1] else prev[i - 1]
                    a -= acc                       # acc is the prefix sum up to i − 1 here
                    if a < g:
                        g = a
                acc += c
                col.append(acc + g)
        self._col = col
        return col.index(min(col))

    def _match_numpy(self, kind: int, value: float, time: float) -> int:
        """:meth:`match` for long expert sequences: :func:`event_cost` written out in place (the
        same arithmetic, so the same numbers), then :func:`_column`."""
        dv = self.values - value
        dt = self.times - time
        if self.time_scale != 1.0:
            dt *= self.time_scale                  # time_scale · (times − time), as event_cost
        dv *= dv
        dt *= dt
        dv += dt
        np.sqrt(dv, out=dv)
        dv *= self._row_arrays[kind]
        self._col = col = _column(self._col, dv)
        return int(col.argmin())

    def batch(self, items: list) -> list[tuple[int, np.ndarray]]:
        if not items:
            return []
        if len(self.kinds) == 0:
            return [(-1, np.empty(0)) for _ in items]
        k = np.array([it[0] for it in items])
        v = np.array([it[1] for it in items], dtype=np.float64)
        t = np.array([it[2] for it in items], dtype=np.float64)
        d, _ = event_dtw((k, v, t), (self.kinds, self.values, self.times), self.weights, self.time_scale)
        return [(int(np.argmin(row)), row.copy()) for row in d]

    @classmethod
    def _unit_test_params(cls) -> list[dict]:
        rng = np.random.default_rng(3)
        kinds = np.array([START] + [VALLEY, PEAK] * 6 + [END])
        times = np.sort(rng.uniform(0, 5, len(kinds)))
        return [{"kinds": kinds, "values": rng.normal(0, 0.2, len(kinds)), "times": times},
                {"kinds": kinds, "values": rng.normal(0, 0.2, len(kinds)), "times": times, "time_scale": 0.1}]

    @classmethod
    def _conformance_inputs(cls, params: dict, n: int, rng: np.random.Generator) -> list:
        kinds = [START] + [int(x) for x in rng.integers(0, 2, n - 1)]
        times = np.cumsum(rng.uniform(0.05, 0.4, n))
        return [(kinds[i], float(rng.normal(0, 0.2)), float(times[i])) for i in range(n)]
