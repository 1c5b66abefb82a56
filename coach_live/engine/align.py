"""Frame-level alignment: incremental open-end DTW of the learner stream against the expert.

One learner pose in, one expert frame index out (the live match), computed by one vectorised
DTW column per frame over a band of expert frames around the current match (algorithms.md §2).

Local cost.  The cost of pairing learner pose x with expert pose E_i is a sum over joints of
the *truncated* squared joint distance, ``Σ_j w_j · min(|E_ij − x_j|², τ²)``.  A limb that is
10+ cm off (the very error we want to show) then adds the same constant τ² per joint at every
candidate frame, so it cannot pull the match away from the frames where the rest of the body
agrees; the full Euclidean norm would let one limb trade against all the others.  ``squared``
(the plain sum) and ``euclidean`` (the full norm, classic DTW) are kept for comparison.

Step patterns.  ``asymmetric`` (default): each learner frame maps to exactly one expert frame
and the expert advances 0, 1 or 2 frames, ``D_t[i] = c[i] + min(D_{t−1}[i], D_{t−1}[i−1],
D_{t−1}[i−2])`` (§2.5) — no dependency inside a column, a back-pointer per cell, and so a
fixed-lag smoothed path.  Optional step weights multiply the local cost of each step; the
engine's default (1.5, 1, 1.5) makes stalling or skipping the expert cost more than keeping
pace, which stops the live match from idling (or racing) through stretches where every
candidate costs about the same.  ``symmetric1``: ``D_t[i] = c[i] + min(D_t[i−1], D_{t−1}[i],
D_{t−1}[i−1])`` through the prefix-sum/running-minimum form of §2.2.  Both are exact against
offline DTW with the same pattern as long as the optimal path stays inside the band; the
column is rebased (§2.6) so long streams keep full precision.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..stage import Stage

_INF = np.inf


class LocalCost:
    """Robust pose-to-poses cost: one learner pose against a range of expert poses.

    The expert is stored per coordinate as three (N, J) planes in one (3, N, J) array, so one
    frame costs five array operations over (3, M, J): the difference (into a reused buffer),
    its square, and the sum of the three planes — no (M, J, 3) reduction over a length-3 axis
    and no BLAS call.  Differences rather than ``|E|² − 2 E·x + |x|²``: exact zeros for
    identical poses and no cancellation.
    """

    def __init__(self, expert: np.ndarray, *, loss: str = "truncated", truncation_m: float = 0.08,
                 weights: np.ndarray | None = None) -> None:
        expert = np.ascontiguousarray(expert, dtype=np.float64)
        if expert.ndim != 3 or expert.shape[2] != 3:
            raise ValueError(f"expert poses must be (N, J, 3), got {expert.shape}")
        if loss not in ("truncated", "squared", "euclidean"):
            raise ValueError(f"unknown loss {loss!r}; use 'truncated', 'squared' or 'euclidean'")
        n, j, _ = expert.shape
        self.n_frames, self.n_joints = n, j
        self.loss = loss
        self.tau2 = float(truncation_m) ** 2
        self.weights = np.ones(j) if weights is None else np.asarray(weights, dtype=np.float64).copy()
        self._planes = np.ascontiguousarray(expert.transpose(2, 0, 1))     # (3, N, J)
        self._buf = np.empty((3, 0, j))        # differences, reused (grown to the widest range asked)

    def joint_sq(self, x: np.ndarray, lo: int, hi: int) -> np.ndarray:
        """(hi−lo, J) squared joint distances of pose ``x`` (J, 3) to expert frames lo..hi−1
        (a fresh array the caller may overwrite)."""
        if self._buf.shape[1] < hi - lo:
            self._buf = np.empty((3, hi - lo, self.n_joints))
        d = np.subtract(self._planes[:, lo:hi], x.T[:, None, :], out=self._buf[:, :hi - lo])
        np.multiply(d, d, out=d)
        d2 = d[0] + d[1]
        d2 += d[2]
        return d2

    def __call__(self, x: np.ndarray, lo: int, hi: int, valid: np.ndarray | None = None) -> np.ndarray:
        """(hi−lo,) cost of learner pose ``x`` against expert frames lo..hi−1.

        Joints that are invalid in ``x`` (``valid`` False, or NaN) carry no weight this frame.
        """
        w = self.weights
        if valid is not None and not valid.all():
            x = np.where(valid[:, None], x, 0.0)
            w = w * valid
        elif not np.isfinite(x).all():
            ok = np.isfinite(x).all(axis=1)
            x = np.where(ok[:, None], x, 0.0)
            w = w * ok
        d2 = self.joint_sq(x, lo, hi)
        if self.loss == "truncated":
            np.minimum(d2, self.tau2, out=d2)
        c = d2 @ w
        return np.sqrt(c, out=c) if self.loss == "euclidean" else c

    def matrix(self, poses: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """(T, N) cost of every learner pose against every expert frame (offline use)."""
        out = np.empty((len(poses), self.n_frames))
        for t, x in enumerate(poses):
            out[t] = self(x, 0, self.n_frames, None if valid is None else valid[t])
        return out


def direct_cost_matrix(learner: np.ndarray, expert: np.ndarray, *, loss: str = "truncated",
                       truncation_m: float = 0.08, weights: np.ndarray | None = None) -> np.ndarray:
    """The same local cost as :class:`LocalCost`, from explicit differences (a reference for tests)."""
    d2 = ((learner[:, None, :, :] - expert[None, :, :, :]) ** 2).sum(axis=3)
    w = np.ones(expert.shape[1]) if weights is None else np.asarray(weights, dtype=np.float64)
    if loss == "truncated":
        return np.minimum(d2, truncation_m ** 2) @ w
    c = d2 @ w
    return np.sqrt(c) if loss == "euclidean" else c


def _asymmetric(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, c: np.ndarray,
                weights: tuple[float, float, float], pointers: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """One asymmetric column: predecessors at i, i−1, i−2 (expert advancing 0, 1, 2), each step
    paying its weight × the local cost; returns the column and the int8 back-pointers (None when
    not asked for: the live argmin needs none)."""
    w0, w1, w2 = weights
    if w0 == w1 == w2:
        q0, q1, q2 = p0, p1, p2
    else:
        wc = w0 * c
        q0, q2 = p0 + wc, (p2 + wc if w2 == w0 else p2 + w2 * c)
        q1 = p1 + c if w1 == 1.0 else p1 + w1 * c       # 1.0 · c is c exactly
    if not pointers:
        best = np.minimum(q0, q1)
        np.minimum(best, q2, out=best)
        bp = None
    else:
        b1 = q1 < q0
        best = np.where(b1, q1, q0)
        b2 = q2 < best
        np.minimum(best, q2, out=best)
        bp = np.where(b2, 2, b1).astype(np.int8)
    if w0 == w1 == w2:
        best += w0 * c if w0 != 1.0 else c
    return best, bp


class Match(NamedTuple):
    """The aligner's verdict for one learner frame."""

    frame: int           #: learner frame (counted from the last restart)
    expert_frame: int    #: matched expert frame
    distance: float      #: accumulated open-end DTW cost of the best path ending there (at the newest frame)


def column_symmetric1(prev: np.ndarray, c: np.ndarray, first: float) -> np.ndarray:
    """One symmetric1 DTW column by prefix sum + running minimum (algorithms.md §2.2).

    ``prev`` is the previous column over the same expert range, ``c`` this frame's local costs,
    ``first`` the value that replaces ``prev[0]`` as the horizontal predecessor of row 0.
    """
    a = np.empty_like(c)
    a[0] = first
    np.minimum(prev[1:], prev[:-1], out=a[1:])
    s = np.cumsum(c)
    a[1:] -= s[:-1]
    np.minimum.accumulate(a, out=a)
    a += s
    return a


class OnlineAligner(Stage):
    """Incremental banded open-end DTW; ``update(pose)`` → ``[Match]`` (delayed by ``lag`` frames).

    ``expert`` is the canonical expert (N, J, 3).  ``band`` expert frames are searched around the
    current match (a quarter behind, three quarters ahead); ``band >= N`` searches the whole
    expert and is then exact against offline DTW with the same step pattern.  ``lag`` > 0
    (asymmetric only) reports learner frame t−lag after frame t, from the back-pointers of the
    last ``lag`` columns: the fixed-lag smoothed path.  Items are poses (J, 3), or
    ``(pose, valid)`` pairs when joints may be missing.
    """

    def __init__(self, expert: np.ndarray, *, band: int = 200, pattern: str = "asymmetric",
                 loss: str = "truncated", truncation_m: float = 0.08, lag: int = 0,
                 weights: np.ndarray | None = None,
                 step_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> None:
        if pattern not in ("asymmetric", "symmetric1"):
            raise ValueError(f"unknown step pattern {pattern!r}; use 'asymmetric' or 'symmetric1'")
        if lag and pattern != "asymmetric":
            raise ValueError("fixed-lag smoothing needs the asymmetric step pattern")
        self.cost = LocalCost(expert, loss=loss, truncation_m=truncation_m, weights=weights)
        self.n_frames = self.cost.n_frames
        self.band = int(min(max(3, band), self.n_frames))
        self.pattern = pattern
        self.lag = int(lag)
        self.step_weights = tuple(float(w) for w in step_weights)
        if self.step_weights != (1.0, 1.0, 1.0) and pattern != "asymmetric":
            raise ValueError("step weights apply to the asymmetric step pattern")
        self.reset()

    # --- Stage interface -------------------------------------------------------------
    def reset(self) -> None:
        self.restart(0)

    def restart(self, lead_in: int = 0) -> None:
        """Begin a new alignment (e.g. a new repetition): its first learner frame may match any
        expert frame 0..lead_in (0 = closed begin, N−1 = open begin)."""
        n = self.n_frames
        self._lead_in = int(min(max(lead_in, 0), n - 1))
        self._t = -1
        self._lo, self._hi = 0, 0
        self._d = np.full(n + 2, _INF)       # previous column, 2 cells of padding in front
        self._spare = np.full(n + 2, _INF)   # the column before it (a reused buffer)
        self._spare_lo = self._spare_hi = 0
        self._offset = 0.0                   # Σ of the column minima subtracted (rebasing)
        self._best = 0
        self._bp: list[tuple[int, np.ndarray]] = []   # ring of (lo, back-pointers) for the lag
        self._pending: list[Match] = []

    def update(self, item: np.ndarray | tuple[np.ndarray, np.ndarray | None]) -> list[Match]:
        x, valid = (item if isinstance(item, tuple) else (item, None))
        x = np.asarray(x, dtype=np.float64)
        self._t += 1
        n, m = self.n_frames, self.band
        if self._t == 0:
            lo, hi = 0, min(max(m, self._lead_in + 1), n)     # the band, or up to the last lead-in row
            c = self.cost(x, lo, hi, valid)
            k = self._lead_in + 1
            if self.pattern == "symmetric1":   # paths begin at rows < k, then climb vertically
                s = np.cumsum(c)
                a = np.where(np.arange(hi - lo) < k, 0.0, _INF)
                a[1:] -= s[:-1]
                col = s + np.minimum.accumulate(a)
            else:
                col = np.full(hi - lo, _INF)
                col[:k] = c[:k]
            bp = np.zeros(hi - lo, dtype=np.int8)
        else:
            lo = min(max(self._best - m // 4, 0), n - m)
            hi = lo + m
            c = self.cost(x, lo, hi, valid)
            d = self._d
            if self.pattern == "asymmetric":
                col, bp = _asymmetric(d[lo + 2:hi + 2], d[lo + 1:hi + 1], d[lo:hi], c, self.step_weights,
                                      pointers=self.lag > 0)
            else:
                col = column_symmetric1(d[lo + 2:hi + 2], c, min(d[lo + 2], d[lo + 1]))
                bp = None
        i = int(col.argmin())
        mn = float(col[i])
        if mn < _INF:
            col -= mn
            self._offset += mn
        d, self._spare = self._spare, self._d       # reuse the column two frames back
        d[self._spare_lo + 2:self._spare_hi + 2] = _INF
        d[lo + 2:hi + 2] = col
        self._spare_lo, self._spare_hi = self._lo, self._hi
        self._d, self._lo, self._hi = d, lo, hi
        self._best = lo + i
        if not self.lag:
            return [Match(self._t, self._best, self._offset)]
        self._bp.append((lo, bp))
        if len(self._bp) > self.lag:
            del self._bp[0]
        if self._t < self.lag:
            return []
        return [Match(self._t - self.lag, self._backtrack(self.lag), self._offset)]

    def finish(self) -> list[Match]:
        """With a lag, the last ``lag`` frames, backtracked from the final best cell."""
        if not self.lag or self._t < 0:
            return []
        first = max(0, self._t - self.lag + 1)
        return [Match(f, self._backtrack(self._t - f), self._offset) for f in range(first, self._t + 1)]

    def _backtrack(self, steps: int) -> int:
        i = self._best
        for lo, bp in reversed(self._bp[len(self._bp) - steps:]):
            i -= int(bp[i - lo])
        return i

    # --- inspection ------------------------------------------------------------------
    @property
    def distance(self) -> float:
        """Open-end DTW distance so far: the cost of the best path ending at the newest frame."""
        return self._offset

    @property
    def final_distance(self) -> float:
        """Closed-end distance: the best path ending at the expert's last frame (inf if outside the band)."""
        return float(self._d[self.n_frames + 1]) + self._offset

    @classmethod
    def _unit_test_params(cls) -> list[dict]:
        rng = np.random.default_rng(7)
        expert = np.cumsum(rng.normal(scale=0.02, size=(60, 4, 3)), axis=0)
        return [dict(expert=expert, band=20),
                dict(expert=expert, band=60, lag=5),
                dict(expert=expert, band=30, pattern="symmetric1", loss="euclidean")]

    @classmethod
    def _conformance_inputs(cls, params: dict, n: int, rng: np.random.Generator) -> list:
        expert = params["expert"]
        idx = np.minimum((np.arange(n) * 0.8).astype(int), len(expert) - 1)
        return [expert[i] + rng.normal(scale=0.01, size=expert.shape[1:]) for i in idx]


def offline_path(cost: np.ndarray, *, lead_in: int = 0,
                 step_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> tuple[np.ndarray, float]:
    """Optimal open-end asymmetric DTW path of a whole (T, N) cost matrix: expert index per learner frame.

    Same step pattern, begin condition and tie-breaking as :class:`OnlineAligner` with the full
    band: the reference the online path is judged against.  Returns (path, distance).
    """
    t_len, n = cost.shape
    d = np.full((t_len, n), _INF)
    bp = np.zeros((t_len, n), dtype=np.int8)
    k = int(min(max(lead_in, 0), n - 1)) + 1
    d[0, :k] = cost[0, :k]
    pad = np.full(n + 2, _INF)
    for t in range(1, t_len):
        pad[2:] = d[t - 1]
        d[t], bp[t] = _asymmetric(pad[2:], pad[1:-1], pad[:-2], cost[t], step_weights)
    i = int(np.argmin(d[-1]))
    dist = float(d[-1, i])
    path = np.empty(t_len, dtype=np.int64)
    for t in range(t_len - 1, -1, -1):
        path[t] = i
        i -= int(bp[t, i])
    return path, dist
