"""Frame-level alignment: incremental open-end DTW of the learner stream against the expert.

One learner pose in, one expert frame index out (the live match), computed by one DTW column
per frame over a band of expert frames around the current match (algorithms.md §2).  A frame is
one compiled kernel call (``coach_live.jit``): local cost, column, argmin, rebasing, band move
and the fixed-lag back-pointers, on state kept in preallocated arrays.  :func:`offline_path`
(numpy) and :func:`direct_cost_matrix` stay the independent references the tests hold it to.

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

from ..jit import kernel
from ..stage import Stage

_INF = np.inf
_F8 = np.dtype(np.float64)
_new_tuple = tuple.__new__                                   # a NamedTuple from its values, as _make does
_LOSSES = {"truncated": 0, "squared": 1, "euclidean": 2}     # the loss codes the kernels take


@kernel
def sq3(a: float, b: float, c: float) -> float:
    """a² + b² + c², summed in that order."""
    return a * a + b * b + c * c


@kernel
def joint_sq_into(planes: np.ndarray, x: np.ndarray, lo: int, hi: int, out: np.ndarray) -> None:
    """``out[k, j]`` = squared distance of joint j of pose ``x`` (J, 3) to expert frame lo+k,
    for the expert stored as (J, 3, N) coordinate planes."""
    for j in range(planes.shape[0]):
        ex, ey, ez = planes[j, 0, lo:hi], planes[j, 1, lo:hi], planes[j, 2, lo:hi]
        x0, x1, x2 = x[j, 0], x[j, 1], x[j, 2]
        for k in range(hi - lo):
            out[k, j] = sq3(ex[k] - x0, ey[k] - x1, ez[k] - x2)


@kernel
def local_cost_into(planes: np.ndarray, x: np.ndarray, valid: np.ndarray, weights: np.ndarray,
                    loss: int, tau2: float, lo: int, hi: int, out: np.ndarray) -> float:
    """``out[:hi−lo]`` = :class:`LocalCost` of pose ``x`` against expert frames lo..hi−1; returns
    the weight of the joints that counted (those ``valid`` and finite in ``x``; the others carry
    no weight this frame).

    Joint by joint over the whole range (the inner loop runs over expert frames, independent
    iterations the compiler vectorises), so every cost sums its joints in joint order.
    """
    m = hi - lo
    out[:m] = 0.0
    seen = 0.0
    for j in range(planes.shape[0]):
        x0, x1, x2 = x[j, 0], x[j, 1], x[j, 2]
        if not (valid[j] and np.isfinite(x0) and np.isfinite(x1) and np.isfinite(x2)):
            continue
        w = weights[j]
        seen += w
        ex, ey, ez = planes[j, 0, lo:hi], planes[j, 1, lo:hi], planes[j, 2, lo:hi]
        if loss == 0:
            for k in range(m):
                d2 = sq3(ex[k] - x0, ey[k] - x1, ez[k] - x2)
                out[k] += w * (tau2 if d2 > tau2 else d2)
        else:
            for k in range(m):
                out[k] += w * sq3(ex[k] - x0, ey[k] - x1, ez[k] - x2)
    if loss == 2:
        for k in range(m):
            out[k] = np.sqrt(out[k])
    return seen


class LocalCost:
    """Robust pose-to-poses cost: one learner pose against a range of expert poses.

    The expert is stored as (J, 3, N) coordinate planes, so the kernels run over contiguous
    expert frames for each joint.  Differences rather than ``|E|² − 2 E·x + |x|²``: exact zeros
    for identical poses and no cancellation.
    """

    def __init__(self, expert: np.ndarray, *, loss: str = "truncated", truncation_m: float = 0.08,
                 weights: np.ndarray | None = None) -> None:
        expert = np.ascontiguousarray(expert, dtype=np.float64)
        if expert.ndim != 3 or expert.shape[2] != 3:
            raise ValueError(f"expert poses must be (N, J, 3), got {expert.shape}")
        if loss not in _LOSSES:
            raise ValueError(f"unknown loss {loss!r}; use 'truncated', 'squared' or 'euclidean'")
        n, j, _ = expert.shape
        self.n_frames, self.n_joints = n, j
        self.pose_shape = (j, 3)
        self.loss = loss
        self.loss_code = _LOSSES[loss]
        self.tau2 = float(truncation_m) ** 2
        self.weights = np.ones(j) if weights is None else np.asarray(weights, dtype=np.float64).copy()
        self.planes = np.ascontiguousarray(expert.transpose(1, 2, 0))     # (J, 3, N)
        self.all_valid = np.ones(j, dtype=bool)        # the ``valid`` of a pose with every joint

    def check(self, x: np.ndarray, valid: np.ndarray | None, lo: int = 0, hi: int = 0) -> np.ndarray:
        """``x`` as a float64 pose, checked with ``valid`` and the frame range lo..hi−1 against
        the expert (the kernels index without bounds checks): raises ValueError on a mismatch."""
        x = np.asarray(x, dtype=np.float64)
        if x.shape != self.pose_shape or (valid is not None and len(valid) != self.n_joints):
            raise ValueError(f"poses must be {self.pose_shape} with {self.n_joints} valid flags like the "
                             f"expert's, got {x.shape}" + ("" if valid is None else f" and {len(valid)}"))
        if not 0 <= lo <= hi <= self.n_frames:
            raise ValueError(f"expert frames {lo}..{hi - 1} outside 0..{self.n_frames - 1}")
        return x

    def joint_sq(self, x: np.ndarray, lo: int, hi: int) -> np.ndarray:
        """(hi−lo, J) squared joint distances of pose ``x`` (J, 3) to expert frames lo..hi−1
        (a fresh array the caller may overwrite)."""
        out = np.empty((hi - lo, self.n_joints))
        joint_sq_into(self.planes, self.check(x, None, lo, hi), lo, hi, out)
        return out

    def __call__(self, x: np.ndarray, lo: int, hi: int, valid: np.ndarray | None = None) -> np.ndarray:
        """(hi−lo,) cost of learner pose ``x`` against expert frames lo..hi−1.

        Joints that are invalid in ``x`` (``valid`` False, or NaN) carry no weight this frame.
        """
        out = np.empty(hi - lo)
        local_cost_into(self.planes, self.check(x, valid, lo, hi), self.all_valid if valid is None else valid,
                        self.weights, self.loss_code, self.tau2, lo, hi, out)
        return out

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
                weights: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """One asymmetric column in numpy (the offline reference): predecessors at i, i−1, i−2
    (expert advancing 0, 1, 2), each step paying its weight × the local cost; returns the
    column and the int8 back-pointers."""
    w0, w1, w2 = weights
    if w0 == w1 == w2:
        q0, q1, q2 = p0, p1, p2
    else:
        q0, q1, q2 = p0 + w0 * c, p1 + w1 * c, p2 + w2 * c
    b1 = q1 < q0
    best = np.where(b1, q1, q0)
    b2 = q2 < best
    np.minimum(best, q2, out=best)
    bp = np.where(b2, 2, b1).astype(np.int8)
    if w0 == w1 == w2:
        best += w0 * c
    return best, bp


class Match(NamedTuple):
    """The aligner's verdict for one learner frame."""

    frame: int           #: learner frame (counted from the last restart)
    expert_frame: int    #: matched expert frame
    distance: float      #: accumulated open-end DTW cost of the best path ending there (at the newest frame)


@kernel
def symmetric1_column(prev: np.ndarray, c: np.ndarray, first: float, out: np.ndarray) -> None:
    """One symmetric1 DTW column into ``out`` by prefix sum + running minimum (algorithms.md §2.2).

    ``prev`` is the previous column over the same expert range, ``c`` this frame's local costs,
    ``first`` the value that replaces ``prev[0]`` as the horizontal predecessor of row 0.  With
    ``s`` the prefix sums of ``c``: ``out[i] = s[i] + min_{k≤i} (min(prev[k], prev[k−1]) − s[k−1])``,
    the operations of the numpy form in the same order (sequential sums and minima).
    """
    s = 0.0
    g = _INF
    for k in range(len(c)):
        if k == 0:
            a = first
        else:
            a = prev[k] if prev[k] < prev[k - 1] else prev[k - 1]
            a -= s
        s += c[k]
        if a < g:
            g = a
        out[k] = g + s


@kernel
def _backtrack(ring: np.ndarray, ring_lo: np.ndarray, t: int, best: int, steps: int) -> int:
    """The expert frame ``steps`` learner frames before frame ``t`` on the path ending at ``best``,
    from the back-pointer ring (row ``t % lag`` holds column t, from expert frame ``ring_lo``)."""
    lag = ring.shape[0]
    i = best
    for s in range(steps):
        r = (t - s) % lag
        i -= int(ring[r, i - ring_lo[r]])      # int: an int8 step, not int8 arithmetic
    return i


@kernel
def _align_step(x: np.ndarray, valid: np.ndarray, planes: np.ndarray, weights: np.ndarray, loss: int,
                tau2: float, symmetric: bool, w0: float, w1: float, w2: float, band: int,
                d: np.ndarray, work: np.ndarray, ring: np.ndarray, state: np.ndarray, offset: np.ndarray) -> int:
    """One learner frame of :class:`OnlineAligner`: local cost over the band, the DTW column,
    argmin, rebasing, the band move and (with a lag) the back-pointers and the backtrack.

    ``d`` is the previous column over all expert frames (2 cells of padding in front, inf outside
    its band), ``work`` (2, N) scratch for the costs and the new column, ``ring`` (lag, band) the
    back-pointers of the last ``lag`` columns, ``state`` = (t, lo, hi, best of the previous
    column, lead-in, then the first expert frame of each ring row) and ``offset[0]`` the Σ of the
    column minima subtracted.  Returns the frame to report: the best cell without a lag, else the
    backtracked frame of learner frame t − lag (−1 while t < lag).
    """
    n = planes.shape[2]
    lag = ring.shape[0]
    ring_lo = state[5:]
    lead_in = state[4]
    t = state[0] + 1
    c, col = work[0], work[1]
    if t == 0:
        lo, hi = 0, min(max(band, lead_in + 1), n)     # the band, or up to the last lead-in row
        m = hi
        local_cost_into(planes, x, valid, weights, loss, tau2, lo, hi, c)
        k_in = lead_in + 1
        if symmetric:                                  # paths begin at rows < k_in, then climb vertically
            s = 0.0
            g = _INF
            for k in range(m):
                a = 0.0 if k < k_in else _INF
                if k:
                    a -= s
                s += c[k]
                if a < g:
                    g = a
                col[k] = s + g
        else:
            for k in range(m):
                col[k] = c[k] if k < k_in else _INF
    else:
        lo = min(max(state[3] - band // 4, 0), n - band)
        hi = lo + band
        m = band
        local_cost_into(planes, x, valid, weights, loss, tau2, lo, hi, c)
        if symmetric:
            p1, p2 = d[lo + 2], d[lo + 1]
            symmetric1_column(d[lo + 2:hi + 2], c[:m], p1 if p1 < p2 else p2, col)
        else:
            r = t % lag if lag else 0
            same = w0 == w1 and w1 == w2
            for k in range(m):
                ck = c[k]
                if same:
                    q0, q1, q2 = d[lo + 2 + k], d[lo + 1 + k], d[lo + k]
                else:
                    q0, q1, q2 = d[lo + 2 + k] + w0 * ck, d[lo + 1 + k] + w1 * ck, d[lo + k] + w2 * ck
                ptr = 1 if q1 < q0 else 0
                b = q1 if ptr else q0
                if q2 < b:
                    b, ptr = q2, 2
                col[k] = b + w0 * ck if same else b
                if lag:
                    ring[r, k] = ptr
            if lag:
                ring_lo[r] = lo
    i = 0
    mn = col[0]
    for k in range(1, m):
        if col[k] < mn:
            mn, i = col[k], k
    if mn < _INF:                                      # rebase (algorithms.md §2.6)
        for k in range(m):
            col[k] -= mn
        offset[0] += mn
    for k in range(state[1] + 2, state[2] + 2):
        d[k] = _INF
    for k in range(m):
        d[lo + 2 + k] = col[k]
    best = lo + i
    state[0], state[1], state[2], state[3] = t, lo, hi, best
    if not lag:
        return best
    if t < lag:
        return -1
    return _backtrack(ring, ring_lo, t, best, lag)


class OnlineAligner(Stage):
    """Incremental banded open-end DTW; ``update(pose)`` → ``[Match]`` (delayed by ``lag`` frames).

    ``expert`` is the canonical expert (N, J, 3).  ``band`` expert frames are searched around the
    current match (a quarter behind, three quarters ahead); ``band >= N`` searches the whole
    expert and is then exact against offline DTW with the same step pattern.  ``lag`` > 0
    (asymmetric only) reports learner frame t−lag after frame t, from the back-pointers of the
    last ``lag`` columns: the fixed-lag smoothed path.  Items are poses (J, 3), or
    ``(pose, valid)`` pairs when joints may be missing.  Each frame is one kernel call
    (:func:`_align_step`) on state held in preallocated arrays.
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
        n = self.n_frames
        # the state, filled in place by restart: the last column (2 cells of padding in front); the
        # local costs and the new column (scratch); back-pointers of the last lag columns; t, lo, hi,
        # best of the last column, lead-in, the first expert frame of each ring row; Σ of the column
        # minima subtracted (rebasing)
        self._d = np.empty(n + 2)
        self._work = np.empty((2, n))
        self._ring = np.empty((self.lag, self.band), dtype=np.int8)
        self._state = np.empty(5 + self.lag, dtype=np.int64)
        self._offset = np.empty(1)
        cost = self.cost
        self._args = (cost.planes, cost.weights, cost.loss_code, cost.tau2, pattern == "symmetric1",
                      *self.step_weights, self.band, self._d, self._work, self._ring, self._state, self._offset)
        self.reset()

    # --- Stage interface -------------------------------------------------------------
    def reset(self) -> None:
        self.restart(0)

    def restart(self, lead_in: int = 0) -> None:
        """Begin a new alignment (e.g. a new repetition): its first learner frame may match any
        expert frame 0..lead_in (0 = closed begin, N−1 = open begin)."""
        self._d.fill(_INF)
        self._ring.fill(0)
        self._state.fill(0)
        self._state[0] = -1
        self._state[4] = min(max(lead_in, 0), self.n_frames - 1)
        self._offset[0] = 0.0

    def update(self, item: np.ndarray | tuple[np.ndarray, np.ndarray | None]) -> list[Match]:
        x, valid = (item if isinstance(item, tuple) else (item, None))
        cost = self.cost
        if type(x) is not np.ndarray or x.dtype is not _F8:       # (every frame: cheaper than asarray)
            x = np.asarray(x, dtype=np.float64)
        if x.shape != cost.pose_shape or (valid is not None and len(valid) != cost.n_joints):
            cost.check(x, valid)                       # raises, saying what is wrong
        f = _align_step(x, cost.all_valid if valid is None else valid, *self._args)
        if f < 0:
            return []
        # Match(...) without the Python-level __new__ (one per frame)
        return [_new_tuple(Match, (self._state.item(0) - self.lag, f, self._offset.item(0)))]

    def finish(self) -> list[Match]:
        """With a lag, the last ``lag`` frames, backtracked from the final best cell."""
        t, best = int(self._state[0]), int(self._state[3])
        if not self.lag or t < 0:
            return []
        first = max(0, t - self.lag + 1)
        return [Match(f, _backtrack(self._ring, self._state[5:], t, best, t - f), self.distance)
                for f in range(first, t + 1)]

    # --- inspection ------------------------------------------------------------------
    @property
    def distance(self) -> float:
        """Open-end DTW distance so far: the cost of the best path ending at the newest frame."""
        return float(self._offset[0])

    @property
    def live_frame(self) -> int:
        """The expert frame the newest learner frame matches now (the column's best cell, before
        the lag's smoothing); −1 before the first frame."""
        state = self._state
        return state.item(3) if state.item(0) >= 0 else -1

    @property
    def final_distance(self) -> float:
        """Closed-end distance: the best path ending at the expert's last frame (inf if outside the band)."""
        return float(self._d[self.n_frames + 1]) + self.distance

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
