"""Repetitions: SPRING subsequence matching against the expert template, with or without rest.

The source design needed recordings cut by hand; here the stream is cut automatically.
``Spring`` is Sakurai, Faloutsos & Yamamuro's SPRING (ICDE 2007) in the vectorised column form
of algorithms.md §2.4: symmetric1 DTW whose row 0 may start at any stream frame ("star
padding"), with the start frame of the best path carried along every cell, and their reporting
rule, which reports a match once no path still running could beat it.  Its distances are exact:
the best reported match equals a brute-force search over all subsequences.  Joints missing
from a frame are left out of its cost and the seen ones scaled to the full weight
(:func:`seen_cost`), so gaps never look like a good match.

``RepetitionTracker`` runs SPRING **always armed** (a match may begin at any frame, also in
continuous motion such as strikes, strokes or squats without pause) and accepts a match when
its RMS joint distance is at most ``accept_rms_m`` and at most ``still_ratio`` × the RMS of
*not moving* — holding the template's best still pose for its length (:func:`still_rms`).  That
ε comes from the template's own scale: a template that moves one arm gets a tight one, so a
learner standing in the start pose is never a repetition.  A repetition *ends* when SPRING
reports its match, with start, end, distance and a 0–100 score.

When a repetition *starts* (the comparator then restarts the frame-level alignment):
- on **leaving rest** (``RestDetector``: mean joint speed below a threshold for ``rest_s``);
- without rest, on **moving off the template's start pose**: from within ``near_ratio`` × the
  template's largest RMS excursion from its first pose to outside it, while moving;
- in **continuous motion** (the repetition began without rest), right after the previous one
  ends: its match is reported, or, once the alignment is near the template's end, the learner
  leaves rest, moves off the start pose or, having come closer to the start pose, turns away
  from it again (the pending match, if any, is then reported at once).  If no match is pending
  then, the repetition goes on, but the alignment still restarts for the next attempt.

Boundaries.  SPRING's own start is not a usable boundary when the template begins standing
still: any start inside the learner's stillness matches the template's still lead-in about as
well.  The reported start is therefore where the learner *leaves rest* for this match: the first
frame whose mean joint speed reaches the rest threshold after a rest of at least ``rest_s`` —
the leaving that precedes the match when the match began just after it (within ``rest_s``),
the first leaving after the match start when the match began during the rest, and the match
start itself when the learner was moving there long after leaving rest (a template cut in
mid-motion: a pause inside the movement, e.g. at a squat's bottom, is no start).  The reported
end is SPRING's match end.  With no rest near the match (continuous motion, a forced start)
the SPRING start is kept.

Speed.  The numeric work of a frame — rest detector, start-pose cost, the ``seen_cost`` column
and the SPRING step every ``stride`` frames — and the state machine above are one compiled
kernel call (``coach_live.jit``) on state kept in preallocated arrays; ``Spring``,
``RestDetector`` and :func:`seen_cost` run the same kernels on their own.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np

from ..jit import kernel
from .align import LocalCost, local_cost_into, sq3
from ..stage import Stage

_INF = np.inf
_F8 = np.dtype(np.float64)
_new_tuple = tuple.__new__                                   # a NamedTuple from its values, as _make does
_HORIZONTAL = np.array([1.0, 0.0, 1.0])      # the coordinates of a position along the floor (Y up)


@kernel
def seen_cost_into(planes: np.ndarray, x: np.ndarray, valid: np.ndarray, weights: np.ndarray, loss: int,
                   tau2: float, hi: int, out: np.ndarray) -> None:
    """``out[:hi]`` = :func:`seen_cost` of pose ``x`` against template frames 0..hi−1 (``valid``
    all True: :class:`LocalCost`'s kernel arguments)."""
    seen = local_cost_into(planes, x, valid, weights, loss, tau2, 0, hi, out)
    total = 0.0
    complete = True
    for j in range(x.shape[0]):
        total += weights[j]
        complete = complete and np.isfinite(x[j, 0]) and np.isfinite(x[j, 1]) and np.isfinite(x[j, 2])
    if complete:
        return
    if seen > 0:
        f = total / seen
        for k in range(hi):
            out[k] *= f
    else:
        out[:hi] = tau2 * total if loss == 0 else _INF


def seen_cost(cost: LocalCost, x: np.ndarray) -> np.ndarray:
    """Local costs of pose ``x`` against every frame of ``cost``.  Joints missing from ``x`` (NaN)
    are left out and the others scaled up to the full weight, so a frame with gaps costs what
    its seen joints say (not less, which would let gaps pass for a match); a frame with no joint
    seen costs the most a frame can (τ² per unit weight; infinite for the unbounded losses)."""
    out = np.empty(cost.n_frames)
    seen_cost_into(cost.planes, cost.check(x, None), cost.all_valid, cost.weights, cost.loss_code,
                   cost.tau2, cost.n_frames, out)
    return out


@kernel
def spring_step(c: np.ndarray, armed: bool, wh: float, wd: float, wv: float, threshold: float,
                d: np.ndarray, s: np.ndarray, state: np.ndarray, fstate: np.ndarray) -> bool:
    """One SPRING column in place (see :meth:`Spring.step`); True when it reports a match.

    ``d`` / ``s`` are the column and the start frame of each cell's best path, ``state`` =
    (t, ts, te, reported ts, reported te), ``fstate`` = (dmin, reported distance).  One pass:
    the arrival from the previous column (horizontal, or diagonal where better; a new path at
    row 0 when armed), then the vertical steps inside the column as prefix sum + running
    minimum (algorithms.md §2.2), whose argmin carries the start frame.
    """
    t = state[0] + 1
    state[0] = t
    n = len(d)
    dmin, ts, te = fstate[0], state[1], state[2]
    acc = 0.0               # prefix sum of wv · c
    g = _INF                # running minimum of b − acc
    start = 0               # the start frame of the arrival where it was reached (the path climbs from there)
    beaten = True           # every cell either costs at least dmin or started after te
    prev_d, prev_s = 0.0, 0
    for i in range(n):
        ci = c[i]
        di, si = d[i], s[i]
        b, origin = di + wh * ci, si
        wdc = wd * ci
        if i == 0:
            if armed and wdc <= b:
                b, origin = wdc, t               # a new match starts here (the star row)
        elif prev_d + wdc < b:
            b, origin = prev_d + wdc, prev_s
        acc += wv * ci
        v = b - acc
        if v <= g:
            start = origin
        if v < g:
            g = v
        prev_d, prev_s = di, si
        d[i] = acc + g
        s[i] = start
        if not (d[i] >= dmin or s[i] > te):
            beaten = False
    reported = dmin <= threshold and beaten
    if reported:
        fstate[1], state[3], state[4] = dmin, ts, te
        for i in range(n):
            if s[i] <= te:
                d[i] = _INF
        dmin = _INF
    if d[n - 1] <= threshold and d[n - 1] < dmin:
        dmin, ts, te = d[n - 1], s[n - 1], t
    fstate[0], state[1], state[2] = dmin, ts, te
    return reported


@kernel
def spring_take(threshold: float, state: np.ndarray, fstate: np.ndarray) -> bool:
    """Report SPRING's pending candidate now (state and fstate as in :func:`spring_step`);
    False when there is none."""
    if not fstate[0] <= threshold:
        return False
    fstate[1], state[3], state[4] = fstate[0], state[1], state[2]
    fstate[0] = _INF
    return True


@kernel
def spring_flush(threshold: float, d: np.ndarray, s: np.ndarray, state: np.ndarray, fstate: np.ndarray) -> bool:
    """:func:`spring_take`, and end the paths the reported match overlaps."""
    if not spring_take(threshold, state, fstate):
        return False
    for i in range(len(d)):
        if s[i] <= state[4]:
            d[i] = _INF
    return True


class SpringMatch(NamedTuple):
    """A reported subsequence match: stream frames ``start..end`` (inclusive) and its DTW cost."""

    start: int
    end: int
    distance: float


class Spring(Stage):
    """SPRING over poses: ``update(pose)`` or ``update((pose, armed))`` → reported matches.

    ``step_weights`` (w_h, w_d, w_v) multiply the local cost of a horizontal (stream advances),
    diagonal and vertical (template advances) step; (1, 1, 1) is classic symmetric1 SPRING.
    Weights above 1 on h/v prefer diagonal paths, which pins where a match begins when the
    template starts with still frames (otherwise any start inside the stillness costs the same).

    ``threshold`` is ε, the largest total DTW cost that counts as a match.  While ``armed`` is
    False no new path may begin (paths already running continue).
    """

    def __init__(self, template: np.ndarray, *, threshold: float, loss: str = "truncated",
                 truncation_m: float = 0.25, weights: np.ndarray | None = None,
                 step_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> None:
        self.step_weights = tuple(float(w) for w in step_weights)
        self.cost = LocalCost(template, loss=loss, truncation_m=truncation_m, weights=weights)
        self.n = self.cost.n_frames
        self.threshold = float(threshold)
        self._column = np.empty(self.n)                   # update's local costs
        # the state, reset in place (RepetitionTracker holds references to it)
        self._d = np.empty(self.n)                         # the last column
        self._s = np.empty(self.n, dtype=np.int64)         # the start frame of each cell's best path
        self._state = np.empty(5, dtype=np.int64)          # t, ts, te, reported ts, reported te
        self._fstate = np.empty(2)                         # dmin, reported distance
        self.reset()

    def reset(self) -> None:
        self._d.fill(_INF)
        self._s.fill(0)
        self._state.fill(-1)
        self._fstate.fill(_INF)

    def update(self, item: np.ndarray | tuple[np.ndarray, bool]) -> list[SpringMatch]:
        x, armed = item if isinstance(item, tuple) else (item, True)
        cost = self.cost
        seen_cost_into(cost.planes, cost.check(x, None), cost.all_valid, cost.weights,
                       cost.loss_code, cost.tau2, self.n, self._column)
        return self.step(self._column, armed)

    def step(self, c: np.ndarray, armed: bool = True) -> list[SpringMatch]:
        """One stream frame given its local costs ``c`` (N,) against the template (see update)."""
        c = np.asarray(c, dtype=np.float64)
        if c.shape != (self.n,):
            raise ValueError(f"SPRING needs {self.n} local costs (one per template frame), got {c.shape}")
        wh, wd, wv = self.step_weights
        if spring_step(c, bool(armed), wh, wd, wv, self.threshold, self._d, self._s,
                       self._state, self._fstate):
            return [SpringMatch(int(self._state[3]), int(self._state[4]), float(self._fstate[1]))]
        return []

    def finish(self) -> list[SpringMatch]:
        """The pending candidate, if any: the stream ended before the reporting rule confirmed it."""
        if spring_take(self.threshold, self._state, self._fstate):
            return [SpringMatch(int(self._state[3]), int(self._state[4]), float(self._fstate[1]))]
        return []

    def flush(self) -> SpringMatch | None:
        """Report the pending candidate now (e.g. the learner came to rest), or None."""
        if spring_flush(self.threshold, self._d, self._s, self._state, self._fstate):
            return SpringMatch(int(self._state[3]), int(self._state[4]), float(self._fstate[1]))
        return None

    def batch(self, items: list) -> list[SpringMatch]:
        """The independent reference: SPRING as Sakurai et al. write it, cell by cell —
        d(t, i) = min(horizontal d(t−1, i) + w_h c, diagonal d(t−1, i−1) + w_d c, vertical
        d(t, i−1) + w_v c), row 0 may start anew at t — with the local costs from numpy and the
        same tie order (a new start, then horizontal, diagonal, vertical)."""
        tpl = self.cost.planes.transpose(2, 0, 1)                    # (N, J, 3)
        w, tau2, loss = self.cost.weights, self.cost.tau2, self.cost.loss_code
        wh, wd, wv = self.step_weights
        d_prev, s_prev = np.full(self.n, _INF), np.zeros(self.n, dtype=np.int64)
        dmin, ts, te = _INF, -1, -1
        out = []
        for t, item in enumerate(items):
            x, armed = item if isinstance(item, tuple) else (item, True)
            x = np.asarray(x, dtype=np.float64)
            seen = np.isfinite(x).all(axis=1)
            sq = ((tpl[:, seen] - x[seen]) ** 2).sum(axis=2)                # (N, seen joints)
            c = ((np.minimum(sq, tau2) if loss == 0 else sq) * w[seen]).sum(axis=1)
            c = np.sqrt(c) if loss == 2 else c
            if not seen.all():                                          # seen_cost: scale up, or the most
                full = tau2 * w.sum() if loss == 0 else _INF
                c = c * (w.sum() / w[seen].sum()) if w[seen].sum() > 0 else np.full(self.n, full)
            d, s = np.empty(self.n), np.empty(self.n, dtype=np.int64)
            for i in range(self.n):
                best, start = d_prev[i] + wh * c[i], s_prev[i]
                if i == 0 and armed and wd * c[0] <= best:
                    best, start = wd * c[0], t
                elif i > 0 and d_prev[i - 1] + wd * c[i] < best:
                    best, start = d_prev[i - 1] + wd * c[i], s_prev[i - 1]
                if i > 0 and d[i - 1] + wv * c[i] < best:
                    best, start = d[i - 1] + wv * c[i], s[i - 1]
                d[i], s[i] = best, start
            if dmin <= self.threshold and np.all((d >= dmin) | (s > te)):
                out.append(SpringMatch(int(ts), int(te), float(dmin)))
                d[s <= te] = _INF
                dmin = _INF
            if d[-1] <= self.threshold and d[-1] < dmin:
                dmin, ts, te = d[-1], s[-1], t
            d_prev, s_prev = d, s
        if dmin <= self.threshold:
            out.append(SpringMatch(int(ts), int(te), float(dmin)))
        return out

    @classmethod
    def _unit_test_params(cls) -> list[dict]:
        rng = np.random.default_rng(3)
        template = np.cumsum(rng.normal(scale=0.05, size=(20, 3, 3)), axis=0)
        return [dict(template=template, threshold=0.5)]

    @classmethod
    def _conformance_inputs(cls, params: dict, n: int, rng: np.random.Generator) -> list:
        tpl = params["template"]
        out = []
        while len(out) < n:
            if len(out) % 2 == 0:                      # a gap, or the next play right after this one
                out += [tpl[0] + rng.normal(scale=0.2, size=tpl.shape[1:]) for _ in range(7)]
            steps = np.cumsum(rng.choice([0, 1, 1, 2], size=2 * len(tpl)))    # warped: held and skipped frames
            out += [tpl[i] + rng.normal(scale=0.01, size=tpl.shape[1:]) for i in steps[steps < len(tpl)]]
        for k in range(5, n, 11):                      # now and then a joint missing (seen_cost)
            out[k][k % out[k].shape[0]] = np.nan
        return out[:n]


@kernel
def rest_step(x: np.ndarray, prev: np.ndarray, state: np.ndarray, speed: np.ndarray, rate_hz: float,
              speed_mps: float, frames: int) -> bool:
    """One frame of :class:`RestDetector`: the mean joint speed from ``prev`` (the last pose,
    overwritten with ``x``) into ``speed[0]``, ``state`` = (frames seen, still frames); at rest?"""
    if state[0]:
        total, seen = 0.0, 0
        for j in range(x.shape[0]):
            v = np.sqrt(sq3(x[j, 0] - prev[j, 0], x[j, 1] - prev[j, 1], x[j, 2] - prev[j, 2]))
            if np.isfinite(v):                    # joints that are NaN in either pose are left out
                total += v
                seen += 1
        speed[0] = total / seen * rate_hz if seen else 0.0
        state[1] = state[1] + 1 if speed[0] < speed_mps else 0
    state[0] += 1
    prev[:, :] = x
    return state[1] >= frames


class RestDetector(Stage):
    """Still or not: ``update(pose)`` → ``[at_rest]``; still = mean joint speed < ``speed_mps``
    for ``rest_s`` seconds (joints that are NaN are left out)."""

    def __init__(self, rate_hz: float, *, speed_mps: float = 0.12, rest_s: float = 0.2) -> None:
        self.rate_hz = float(rate_hz)
        self.speed_mps = float(speed_mps)
        self.frames = max(1, int(round(rest_s * self.rate_hz)))
        # the state, reset in place (RepetitionTracker holds references to it)
        self._prev = np.empty((0, 3))                  # the last pose (shaped by the first one)
        self._state = np.zeros(2, dtype=np.int64)      # frames seen, still frames
        self._speed = np.zeros(1)
        self.reset()

    def reset(self) -> None:
        self._state.fill(0)
        self._speed.fill(0.0)

    @property
    def speed(self) -> float:
        """Mean joint speed (m/s) at the last frame."""
        return float(self._speed[0])

    def fit(self, shape: tuple[int, ...]) -> None:
        """Shape the state for poses of ``shape`` (J, 3): at the first pose, or a new skeleton
        (which then has no speed yet); ``rest_step`` relies on it."""
        if len(shape) != 2 or shape[1] != 3:
            raise ValueError(f"poses must be (J, 3) joint positions, got shape {shape}")
        if self._prev.shape != shape:
            self._prev = np.empty(shape)
            self._state[0] = 0

    def update(self, item: np.ndarray) -> list[bool]:
        x = np.asarray(item, dtype=np.float64)
        if x.shape != self._prev.shape:
            self.fit(x.shape)
        return [rest_step(x, self._prev, self._state, self._speed, self.rate_hz, self.speed_mps, self.frames)]

    def batch(self, items: list) -> list[bool]:
        """The independent reference (numpy): the mean finite joint step times the rate per frame,
        and a frame is at rest when it ends a run of at least ``frames`` frames below the speed."""
        x = np.array([np.asarray(p, dtype=np.float64) for p in items])
        if not len(x):
            return []
        step = np.sqrt(((x[1:] - x[:-1]) ** 2).sum(axis=2))                   # (T−1, J), NaN if unseen
        n = np.isfinite(step).sum(axis=1)
        speed = np.where(n > 0, np.where(np.isfinite(step), step, 0.0).sum(axis=1) / np.maximum(n, 1), 0.0)
        still = np.concatenate([[False], speed * self.rate_hz < self.speed_mps])
        t = np.arange(len(x))
        run = t - np.maximum.accumulate(np.where(still, 0, t))               # still frames ending at t
        return list(run >= self.frames)

    @classmethod
    def _unit_test_params(cls) -> list[dict]:
        return [dict(rate_hz=100.0)]

    @classmethod
    def _conformance_inputs(cls, params: dict, n: int, rng: np.random.Generator) -> list:
        steps = np.where((np.arange(n) // 30) % 2 == 0, 0.0005, 0.01)
        poses = np.cumsum(rng.normal(size=(n, 4, 3)) * steps[:, None, None], axis=0)
        poses[7::13, 1] = np.nan                       # now and then a joint missing
        return list(poses)


class RepUpdate(NamedTuple):
    """What the tracker says about one frame."""

    started: bool                 #: a repetition starts at this frame
    ended: list                   #: repetitions that ended: (rep_id, start_frame, end_frame, distance, score)
    at_rest: bool
    rep_id: int                   #: the current (or last) repetition, −1 before the first
    realign: bool = False         #: restart the frame-level alignment at this frame


def rep_score(distance: float, frames: int, weight_sum: float, truncation_m: float) -> float:
    """0–100 from a match cost: 100 × (1 − RMS joint distance / truncation), clipped to 0..100
    (also the comparator's running score; plain floats, it runs every output frame)."""
    if not math.isfinite(distance) or frames <= 0 or weight_sum <= 0:
        return 0.0
    score = 100.0 * (1.0 - math.sqrt(distance / (frames * weight_sum)) / truncation_m)
    return 100.0 if score > 100.0 else (score if score > 0.0 else 0.0)     # NaN: 0, as min/max would


# RepetitionTracker's state: integers (``_st``) and floats (``_fs``), by index
_T, _REP, _ACTIVE, _CHAIN, _WAS_REST, _WAS_NEAR, _RISES, _REALIGNED, _ENDED_REP = range(9)
_C0, _APEX, _LOW = range(3)
# bits of _tracker_step's result
_AT_REST, _STARTED, _REALIGN, _LEAVING, _ARRIVING, _ENDED = 1, 2, 4, 8, 16, 32


@kernel
def _close(st: np.ndarray) -> bool:
    """Close the current repetition with the match SPRING just reported (its id into
    ``st[_ENDED_REP]``); a match with no start seen (e.g. moving from the first frame) is a
    repetition of its own."""
    if not st[_ACTIVE]:
        st[_REP] += 1
    st[_ACTIVE] = 0
    st[_ENDED_REP] = st[_REP]
    return True


@kernel
def _tracker_step(x: np.ndarray, progress: float, prev: np.ndarray, rest_state: np.ndarray, speed: np.ndarray,
                  rate_hz: float, speed_mps: float, frames: int, planes: np.ndarray, valid: np.ndarray,
                  weights: np.ndarray, loss: int, tau2: float, column: np.ndarray, d: np.ndarray, s: np.ndarray,
                  sp_state: np.ndarray, sp_fstate: np.ndarray, wh: float, wd: float, wv: float,
                  threshold: float, stride: int, near_cost: float, root: int, pose: np.ndarray,
                  st: np.ndarray, fs: np.ndarray) -> int:
    """One frame of :class:`RepetitionTracker` (its docstring and the module's say what and why):
    the pose as matched (``x`` less the horizontal position of joint ``root`` when root ≥ 0, into
    ``pose``), the rest detector, the start-pose cost (the whole ``seen_cost`` column on stride frames,
    then a SPRING step), and the repetition state machine.  Returns the ``_AT_REST`` ...
    ``_ENDED`` bits.  At most one repetition ends per frame (SPRING's report or a flush): after
    a flush no candidate is pending, so the step cannot report, and the flush on arriving needs
    none to have ended.
    """
    t = st[_T] + 1
    st[_T] = t
    on_stride = t % stride == 0
    for j in range(x.shape[0]):
        for k in range(3):
            pose[j, k] = x[j, k] - x[root, k] * _HORIZONTAL[k] if root >= 0 else x[j, k]
    at_rest = rest_step(pose, prev, rest_state, speed, rate_hz, speed_mps, frames)
    seen_cost_into(planes, pose, valid, weights, loss, tau2, len(column) if on_stride else 1, column)
    c0 = column[0]
    near = c0 <= near_cost
    st[_RISES] = st[_RISES] + 1 if c0 > fs[_C0] else 0
    fs[_C0] = c0
    if c0 > fs[_APEX]:                      # farthest from the start pose in this attempt ...
        fs[_APEX] = fs[_LOW] = c0
    if c0 < fs[_LOW]:                       # ... and closest to it since
        fs[_LOW] = c0
    was_rest, active, chain = st[_WAS_REST] != 0, st[_ACTIVE] != 0, st[_CHAIN] != 0
    leaving = was_rest and not at_rest
    arriving = at_rest and not was_rest
    moving = speed[0] >= speed_mps
    departing = st[_WAS_NEAR] != 0 and not near and moving    # moving off the start pose
    # in continuous motion the learner may never come near the start pose: having passed its
    # closest to it (3 frames moving away) at the end of the template also begins the next
    # (it came back from the attempt's farthest point to 0.7 of its cost, not a drift away)
    turn = chain and st[_RISES] == 3 and moving and fs[_LOW] <= 0.7 * fs[_APEX]
    fresh = t - st[_REALIGNED] <= frames    # progress still from before a realign
    done = (leaving or departing or turn) and active and progress >= 0.9 and not fresh
    ended = done and spring_flush(threshold, d, s, sp_state, sp_fstate) and _close(st)
    if on_stride and spring_step(column, True, wh, wd, wv, threshold, d, s, sp_state, sp_fstate):
        ended = _close(st)
    started = False
    if not st[_ACTIVE]:
        if leaving:
            started, st[_CHAIN] = True, 0
        elif departing or ((ended or done) and chain and not at_rest):
            started, st[_CHAIN] = True, 1
    if started:
        st[_REP] += 1
        st[_ACTIVE] = 1
    elif arriving and st[_ACTIVE] and progress >= 0.9 and not ended:
        ended = spring_flush(threshold, d, s, sp_state, sp_fstate) and _close(st)
    st[_WAS_REST], st[_WAS_NEAR] = at_rest, near
    realign = (started and st[_REP] >= 1) or (done and (departing or turn))   # a new attempt
    if realign:
        st[_REALIGNED] = t
        fs[_APEX] = fs[_LOW] = 0.0
    return (at_rest * _AT_REST + started * _STARTED + realign * _REALIGN + leaving * _LEAVING
            + arriving * _ARRIVING + ended * _ENDED)


def still_rms(template: np.ndarray, cost: LocalCost, weight_sum: float) -> float:
    """RMS joint distance (under ``cost``, over ``template``) of the cheapest way of *not moving*:
    holding one of the template's own poses for its whole length.  A repetition must match
    clearly better than that."""
    n = len(template)
    if not n or weight_sum <= 0:
        return 0.0
    total = min(float(cost(pose, 0, n).sum()) for pose in template)
    return math.sqrt(total / (n * weight_sum))


class RepetitionTracker(Stage):
    """Rest detector + SPRING: ``update((pose, progress))`` → ``[RepUpdate]`` (one per frame).

    ``template`` is the canonical expert (N, J, 3).  SPRING runs always armed (star padding:
    a match may begin at any frame, the reporting rule decides).  A match is accepted when its
    RMS joint distance is at most ``accept_rms_m`` and at most ``still_ratio`` × the RMS of
    holding the template's best still pose (:func:`still_rms`): ε comes from the template's own
    scale, so standing still never counts, however little of the body the template moves.
    Templates longer than ``max_template`` frames are matched at a stride (every s-th template
    and stream frame, s = ⌈N / max_template⌉), which bounds the per-frame cost; boundaries are
    then reported to within s frames.  ``progress`` (0..1, the alignment's position in the
    expert) lets a rest, or leaving the start pose, after a nearly complete repetition close it
    before SPRING has confirmed the match (then the pending candidate, if any, is reported).

    When a repetition starts, see the module docstring: on leaving rest; without rest, on
    leaving the neighbourhood of the template's start pose (RMS within ``near_ratio`` × the
    template's largest RMS excursion from it); and, in continuous motion, right after the
    previous repetition ended.

    ``root`` (a joint index): the horizontal position of that joint is removed from every pose,
    template and stream alike, so where in the room a repetition happens does not matter (its
    vertical path, e.g. a jump, still does); the stream's poses then come in as they are.  Each
    frame is one kernel call (:func:`_tracker_step`); only the rare frames where the learner
    leaves or comes to rest or a repetition ends do more in Python.
    """

    def __init__(self, template: np.ndarray, rate_hz: float, *, speed_mps: float = 0.12,
                 rest_s: float = 0.2, accept_rms_m: float = 0.15, truncation_m: float = 0.25,
                 weights: np.ndarray | None = None,
                 step_weights: tuple[float, float, float] = (2.0, 1.0, 2.0),
                 max_template: int = 300, still_ratio: float = 0.8, near_ratio: float = 0.25,
                 root: int | None = None) -> None:
        template = np.asarray(template, dtype=np.float64)
        self.root = -1 if root is None else int(root)
        if root is not None:
            template = template - template[:, root:root + 1] * _HORIZONTAL
        self.stride = max(1, int(np.ceil(len(template) / max_template)))
        template = template[::self.stride]
        w = np.ones(template.shape[1]) if weights is None else np.asarray(weights, dtype=np.float64)
        self.weight_sum = float(w.sum())
        self.truncation_m = float(truncation_m)
        self.spring = Spring(template, threshold=0.0, truncation_m=truncation_m, weights=w,
                             step_weights=step_weights)
        self.still_rms_m = still_rms(template, self.spring.cost, self.weight_sum)
        self.accept_rms_m = min(float(accept_rms_m), float(still_ratio) * self.still_rms_m)
        self.spring.threshold = self.accept_rms_m ** 2 * len(template) * self.weight_sum
        excursion = self.spring.cost(template[0], 0, len(template)).max() / self.weight_sum
        self.near_m = float(near_ratio) * math.sqrt(excursion)
        self._near_cost = self.near_m ** 2 * self.weight_sum
        self.rest = RestDetector(rate_hz, speed_mps=speed_mps, rest_s=rest_s)
        self.n_template = len(template)
        self._shape = template.shape[1:]              # (J, 3): the poses it takes
        self.rest.fit(self._shape)
        self._column = np.empty(self.n_template)     # this frame's local costs against the template
        self._pose = np.empty(self._shape)           # this frame's pose as matched (root removed)
        # t, rep (−1 before the first), active, chain (the current repetition began without rest:
        # chain the next), was at rest, was near the start pose, frames the start-pose cost has
        # risen, the frame of the last realignment, the id of the repetition that ended last
        self._st = np.empty(9, dtype=np.int64)
        # start-pose cost of the last frame; its largest since the last realignment; its least since
        self._fs = np.empty(3)
        # _tracker_step's arguments after the pose and progress: parameters and state arrays, which
        # every reset (this one's, the detector's, SPRING's) fills in place
        rest, cost, sp = self.rest, self.spring.cost, self.spring
        self._args = (rest._prev, rest._state, rest._speed, rest.rate_hz, rest.speed_mps, rest.frames,
                      cost.planes, cost.all_valid, cost.weights, cost.loss_code, cost.tau2, self._column,
                      sp._d, sp._s, sp._state, sp._fstate, *sp.step_weights, sp.threshold,
                      self.stride, self._near_cost, self.root, self._pose, self._st, self._fs)
        self.reset()

    def reset(self) -> None:
        self.spring.reset()
        self.rest.reset()
        self._st[:] = (-1, -1, 0, 0, 0, 0, 0, -(10 ** 9), -1)
        self._fs[:] = (_INF, 0.0, 0.0)
        self._leaves: deque[int] = deque(maxlen=64)    # recent frames where the learner left rest
        self._arrives: deque[int] = deque(maxlen=64)   # ... and where it came to rest

    def update(self, item: tuple[np.ndarray, float]) -> list[RepUpdate]:
        x, progress = item
        if type(x) is not np.ndarray or x.dtype is not _F8:       # (every frame: cheaper than asarray)
            x = np.asarray(x, dtype=np.float64)
        if x.shape != self._shape:
            raise ValueError(f"poses must be {self._shape} like the template's, got {x.shape}")
        r = _tracker_step(x, float(progress), *self._args)
        ended = []
        if r >= _LEAVING:                     # rare: a rest boundary or a repetition ended
            if r & _LEAVING:
                self._leaves.append(int(self._st[_T]))
            elif r & _ARRIVING:
                self._arrives.append(int(self._st[_T]))
            if r & _ENDED:
                ended = [self._report()]
        return [_new_tuple(RepUpdate, (r & _STARTED != 0, ended, r & _AT_REST != 0, self._st.item(_REP),
                                       r & _REALIGN != 0))]

    def force_start(self) -> int:
        """A repetition starts now (a user reset): returns its id."""
        self._st[_REP] += 1
        self._st[_ACTIVE] = 1
        return int(self._st[_REP])

    def finish(self) -> list[RepUpdate]:
        sp = self.spring
        if not sp.finish():
            return []
        _close(self._st)
        return [RepUpdate(False, [self._report()], bool(self._st[_WAS_REST]), int(self._st[_REP]))]

    def start_of(self, start: int, end: int) -> int:
        """The repetition start for a match over frames ``start..end``: where the learner left
        rest for it (see the module docstring), or ``start`` when no such leaving is known."""
        left = [f for f in self._leaves if f <= start]
        came = [f for f in self._arrives if f <= start]
        if left and (not came or left[-1] > came[-1]):     # moving at the match start ...
            if left[-1] >= start - self.rest.frames - self.stride:
                return left[-1]                            # ... having left rest just before
            return start                                   # ... long since (a template cut mid-motion)
        later = [f for f in self._leaves if start < f <= end]      # at rest: where it leaves
        return later[0] if later else start

    def _report(self) -> tuple[int, int, int, float, float]:
        """The repetition that ended this frame as (rep id, start frame, end frame, distance, score)."""
        rep, ts, te = int(self._st[_ENDED_REP]), int(self.spring._state[3]), int(self.spring._state[4])
        dist = float(self.spring._fstate[1])
        frames = max(self.n_template, te - ts + 1)
        start, end = ts * self.stride, te * self.stride
        return (rep, self.start_of(start, end), end, dist,
                rep_score(dist, frames, self.weight_sum, self.truncation_m))

    @classmethod
    def _unit_test_params(cls) -> list[dict]:
        rng = np.random.default_rng(5)
        tpl = np.cumsum(rng.normal(scale=0.03, size=(25, 3, 3)), axis=0)
        return [dict(template=tpl, rate_hz=100.0, rest_s=0.05),
                dict(template=tpl + [0.4, 0.0, -0.3], rate_hz=100.0, rest_s=0.05, root=1)]

    @classmethod
    def _conformance_inputs(cls, params: dict, n: int, rng: np.random.Generator) -> list:
        tpl = params["template"]
        out: list = []
        while len(out) < n:
            out += [(tpl[0] + rng.normal(scale=1e-4, size=tpl.shape[1:]), 0.0) for _ in range(10)]
            out += [(p + rng.normal(scale=1e-3, size=p.shape), i / (len(tpl) - 1)) for i, p in enumerate(tpl)]
            out += [(tpl[-1] + rng.normal(scale=1e-4, size=tpl.shape[1:]), 1.0) for _ in range(10)]
        return out[:n]
