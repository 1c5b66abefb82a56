"""Event-level DTW over typed extremum sequences (the source design's Algorithm 3, Table 4.1).

Local cost of pairing a learner event ``a`` with an expert event ``b``:
``sqrt((value_a − value_b)² + (time_scale · (time_a − time_b))²) · W[kind_a, kind_b]``
— the value-and-time distance of Algorithm 3 (read as a Euclidean distance in (value, time);
values in metres, times in seconds, ``time_scale`` in metres per second trades them), weighted by
the type table (rows/columns V, P, S, E; Table 4.1 by default, any 4×4 table of finite
non-negative weights through :func:`event_weights`, also while a comparison runs).  Recurrence
(symmetric1): ``D(i, j) = c(i, j) + min(D(i−1, j), D(i−1, j−1), D(i, j−1))``.

Online (:class:`OnlineEventDTW`), each confirmed learner event adds one column over the expert's
events with the compiled :func:`event_column` (the temporal analyser's frame kernel calls it on
every signal's column, all held in one flat array): the prefix-sum / running-minimum form
(algorithms.md §2.2) with the operations of the offline :func:`event_dtw` in the same order, so
column t equals column t of the offline matrix bit for bit; the live match of the newest learner
event is ``argmin_j D(t, j)`` (open end).
"""

from __future__ import annotations

import math

import numpy as np

from .extrema import END, PEAK, START, VALLEY  # codes 0..3 index TABLE_4_1
from ..jit import kernel
from ..stage import Stage

#: Table 4.1 of the source design: rows/columns V, P, S, E.
TABLE_4_1 = np.array([[1.0, 5.0, 1.0, 1.0],
                      [5.0, 1.0, 1.0, 1.0],
                      [1.0, 1.0, 0.0, 8.0],
                      [1.0, 1.0, 8.0, 0.0]])


def event_weights(table: object) -> np.ndarray:
    """A type weight table as the analysis uses it: 4×4 (rows/columns V, P, S, E, as Table 4.1),
    finite and not negative, as a fresh float64 array; ValueError in one line otherwise."""
    try:
        w = np.array(table, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"event weights must be a 4x4 table of numbers (rows V, P, S, E), got {table!r}") from None
    if w.shape != TABLE_4_1.shape:
        raise ValueError(f"event weights must be a 4x4 table (rows/columns V, P, S, E), got shape {w.shape}")
    if not (np.isfinite(w).all() and (w >= 0).all()):
        raise ValueError("event weights must be finite and not negative (Table 4.1 is "
                         f"{TABLE_4_1.astype(int).tolist()})")
    return np.ascontiguousarray(w)


def check_kinds(kinds: np.ndarray, weights: np.ndarray) -> None:
    """Raise ValueError unless ``weights`` is a square type table and every expert event kind
    indexes it (the compiled column reads it unchecked)."""
    if weights.ndim != 2 or weights.shape[0] != weights.shape[1]:
        raise ValueError(f"the type weight table must be square, got shape {weights.shape}")
    if len(kinds) and not (0 <= kinds.min() and kinds.max() < len(weights)):
        raise ValueError(f"event kinds must lie in 0..{len(weights) - 1}, got {kinds.min()}..{kinds.max()}")


def event_cost(kind: int, value: float, time: float, kinds: np.ndarray, values: np.ndarray,
               times: np.ndarray, weights: np.ndarray = TABLE_4_1, time_scale: float = 1.0) -> np.ndarray:
    """Cost of one learner event against every expert event: (M,)."""
    dist = np.sqrt((values - value) ** 2 + (time_scale * (times - time)) ** 2)
    return dist * weights[int(kind), kinds]


def _column(prev: np.ndarray | None, c: np.ndarray) -> np.ndarray:
    """One symmetric1 DTW column from the previous one (None for the first), in numpy: prefix
    sums and a running minimum (algorithms.md §2.2), row 0 continuing horizontally from
    ``prev[0]``.  ``D(i) = s(i) + min_{k≤i} (min(prev(k), prev(k−1)) − s(k−1))``."""
    s = np.cumsum(c)
    if prev is None:
        return s
    a = np.empty_like(c)
    a[0] = prev[0]
    np.minimum(prev[1:], prev[:-1], out=a[1:])
    a[1:] -= s[:-1]
    np.minimum.accumulate(a, out=a)
    return a + s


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
        self.kinds = np.ascontiguousarray(kinds, dtype=np.int64)
        self.values = np.ascontiguousarray(values, dtype=np.float64)
        self.times = np.ascontiguousarray(times, dtype=np.float64)
        self.weights = np.ascontiguousarray(TABLE_4_1 if weights is None else weights, dtype=np.float64)
        self.time_scale = float(time_scale)
        check_kinds(self.kinds, self.weights)
        self.reset()

    def reset(self) -> None:
        self._col = np.zeros(len(self.kinds))
        self._started = False                 # a first column has been computed

    def update(self, item: tuple[int, float, float]) -> list[tuple[int, np.ndarray]]:
        if len(self.kinds) == 0:
            return [(-1, np.empty(0))]
        j = self.match(*item)
        return [(j, self._col.copy())]

    def match(self, kind: int, value: float, time: float) -> int:
        """Add one learner event; the expert event it matches (−1 when the expert has none)."""
        if not 0 <= int(kind) < len(self.weights):
            raise ValueError(f"event kind {kind} is not a row of the {len(self.weights)}-type weight table")
        j = event_column(self.kinds, self.values, self.times, self.weights, self.time_scale, self._col,
                         0, len(self.kinds), not self._started, int(kind), float(value), float(time))
        self._started = j >= 0
        return j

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


@kernel
def event_column(kinds: np.ndarray, values: np.ndarray, times: np.ndarray, weights: np.ndarray,
                 time_scale: float, col: np.ndarray, lo: int, hi: int, first: bool, kind: int,
                 value: float, time: float) -> int:
    """One learner event's DTW column over the expert events ``lo:hi``, in place in ``col[lo:hi]``.

    ``first``: no previous column (the column is the prefix sum of the costs); otherwise
    ``col[lo:hi]`` holds the previous one.  Returns the open-end match ``argmin_j D(t, j)`` (the
    first minimum, relative to ``lo``), −1 for an empty range.  The arithmetic of
    :func:`event_cost` and of :func:`_column`, in their order, one row at a time.
    """
    if hi <= lo:
        return -1
    acc = 0.0                          # prefix sum of this column's costs up to the row before
    g = col[lo]                        # running minimum of (predecessor − prefix sum)
    above = 0.0                        # the previous column's value one row up (overwritten by now)
    best = 0
    for r in range(lo, hi):
        dv = values[r] - value
        dt = time_scale * (times[r] - time)
        c = math.sqrt(dv * dv + dt * dt) * weights[kind, kinds[r]]
        if not first and r > lo:
            a = col[r] if col[r] < above else above
            a -= acc
            if a < g:
                g = a
        above = col[r]
        acc += c
        col[r] = acc if first else acc + g
        if col[r] < col[lo + best]:
            best = r - lo
    return best
