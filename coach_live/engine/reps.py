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
else the first leaving after the match start (the match began during the rest).  The reported
end is SPRING's match end.  With no rest near the match (continuous motion, a forced start)
the SPRING start is kept.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np

from .align import LocalCost
from ..stage import Stage

_INF = np.inf
_ONES3 = np.ones(3)          # sums the coordinates of (J, 3) squares in one product


def seen_cost(cost: LocalCost, x: np.ndarray) -> np.ndarray:
    """Local costs of pose ``x`` against every frame of ``cost``.  Joints missing from ``x`` (NaN)
    are left out and the others scaled up to the full weight, so a frame with gaps costs what
    its seen joints say (not less, which would let gaps pass for a match); a frame with no joint
    seen costs the most a frame can (τ² per unit weight; infinite for the unbounded losses)."""
    c = cost(x, 0, cost.n_frames)
    if math.isfinite(float(x.sum())):
        return c
    ok = np.isfinite(x).all(axis=1)
    w = cost.weights
    seen, total = float(w[ok].sum()), float(w.sum())
    if seen > 0:
        return c * (total / seen)
    return np.full(cost.n_frames, cost.tau2 * total if cost.loss == "truncated" else _INF)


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
        self._idx = np.arange(self.n)
        self.reset()

    def reset(self) -> None:
        self._t = -1
        self._d = np.full(self.n, _INF)
        self._s = np.zeros(self.n, dtype=np.int64)
        self._dmin, self._ts, self._te = _INF, -1, -1

    def update(self, item: np.ndarray | tuple[np.ndarray, bool]) -> list[SpringMatch]:
        x, armed = item if isinstance(item, tuple) else (item, True)
        return self.step(seen_cost(self.cost, np.asarray(x, dtype=np.float64)), armed)

    def step(self, c: np.ndarray, armed: bool = True) -> list[SpringMatch]:
        """One stream frame given its local costs ``c`` (N,) against the template (see update)."""
        self._t += 1
        t = self._t
        dp, sp = self._d, self._s
        wh, wd, wv = self.step_weights
        # b[i]: best arrival into cell i from the previous column (horizontal, or diagonal where better)
        b = dp + wh * c
        wdc = c if wd == 1.0 else wd * c         # 1.0 · c is c exactly
        diag = dp[:-1] + wdc[1:]
        take = diag < b[1:]
        src = sp.copy()
        np.copyto(b[1:], diag, where=take)
        np.copyto(src[1:], sp[:-1], where=take)
        if armed and wdc[0] <= b[0]:
            b[0], src[0] = wdc[0], t             # a new match starts here (the star row)
        # vertical steps inside the column: prefix sum + running minimum (algorithms.md §2.2)
        s = np.cumsum(wv * c)
        v = b - s
        g = np.minimum.accumulate(v)
        k = np.maximum.accumulate(np.where(v <= g, self._idx, 0))
        d = s + g
        st = src[k]
        out: list[SpringMatch] = []
        if self._dmin <= self.threshold and np.all((d >= self._dmin) | (st > self._te)):
            out.append(SpringMatch(self._ts, self._te, self._dmin))
            d[st <= self._te] = _INF
            self._dmin = _INF
        if d[-1] <= self.threshold and d[-1] < self._dmin:
            self._dmin, self._ts, self._te = float(d[-1]), int(st[-1]), t
        self._d, self._s = d, st
        return out

    def finish(self) -> list[SpringMatch]:
        """The pending candidate, if any: the stream ended before the reporting rule confirmed it."""
        if self._dmin <= self.threshold:
            m = SpringMatch(self._ts, self._te, self._dmin)
            self._dmin = _INF
            return [m]
        return []

    def flush(self) -> SpringMatch | None:
        """Report the pending candidate now (e.g. the learner came to rest), or None."""
        got = self.finish()
        if got:
            self._d[self._s <= got[0].end] = _INF
        return got[0] if got else None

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
            out += [tpl[0] + rng.normal(scale=0.2, size=tpl.shape[1:]) for _ in range(7)]
            out += [p + rng.normal(scale=0.005, size=p.shape) for p in tpl]
        return out[:n]


class RestDetector(Stage):
    """Still or not: ``update(pose)`` → ``[at_rest]``; still = mean joint speed < ``speed_mps``
    for ``rest_s`` seconds (joints that are NaN are left out)."""

    def __init__(self, rate_hz: float, *, speed_mps: float = 0.12, rest_s: float = 0.2) -> None:
        self.rate_hz = float(rate_hz)
        self.speed_mps = float(speed_mps)
        self.frames = max(1, int(round(rest_s * self.rate_hz)))
        self.reset()

    def reset(self) -> None:
        self._prev: np.ndarray | None = None
        self._still = 0
        self.speed = 0.0

    def update(self, item: np.ndarray) -> list[bool]:
        x = np.asarray(item, dtype=np.float64)
        if self._prev is not None:
            d = x - self._prev
            d *= d
            v = np.sqrt(d @ _ONES3)
            total = float(v.sum())
            if math.isfinite(total):                  # no NaN joint: the mean of all (as v.mean())
                self.speed = total / len(v) * self.rate_hz if len(v) else 0.0
            else:
                v = v[np.isfinite(v)]
                self.speed = float(v.mean()) * self.rate_hz if len(v) else 0.0
            self._still = self._still + 1 if self.speed < self.speed_mps else 0
        self._prev = x
        return [self._still >= self.frames]

    @classmethod
    def _unit_test_params(cls) -> list[dict]:
        return [dict(rate_hz=100.0)]

    @classmethod
    def _conformance_inputs(cls, params: dict, n: int, rng: np.random.Generator) -> list:
        steps = np.where((np.arange(n) // 30) % 2 == 0, 0.0005, 0.01)
        return list(np.cumsum(rng.normal(size=(n, 4, 3)) * steps[:, None, None], axis=0))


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
    rms = math.sqrt(distance / (frames * weight_sum))
    return min(100.0, max(0.0, 100.0 * (1.0 - rms / truncation_m)))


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
    """

    def __init__(self, template: np.ndarray, rate_hz: float, *, speed_mps: float = 0.12,
                 rest_s: float = 0.2, accept_rms_m: float = 0.15, truncation_m: float = 0.25,
                 weights: np.ndarray | None = None,
                 step_weights: tuple[float, float, float] = (2.0, 1.0, 2.0),
                 max_template: int = 300, still_ratio: float = 0.8, near_ratio: float = 0.25) -> None:
        template = np.asarray(template, dtype=np.float64)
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
        self._pose0, self._w = template[0].copy(), w
        excursion = self.spring.cost(template[0], 0, len(template)).max() / self.weight_sum
        self.near_m = float(near_ratio) * math.sqrt(excursion)
        self._near_cost = self.near_m ** 2 * self.weight_sum
        self.rest = RestDetector(rate_hz, speed_mps=speed_mps, rest_s=rest_s)
        self.n_template = len(template)
        self.reset()

    def reset(self) -> None:
        self.spring.reset()
        self.rest.reset()
        self._t = -1
        self._rep = -1
        self._active = False
        self._chain = False          # the current repetition began without rest: chain the next
        self._was_rest = False
        self._was_near = False
        self._c0, self._rises = _INF, 0   # start-pose cost of the last frame; frames it has risen
        self._realigned = -(10 ** 9)      # the frame of the last realignment
        self._c0_apex = self._c0_low = 0.0    # largest start-pose cost since the last realignment; least since
        self._leaves: deque[int] = deque(maxlen=64)    # recent frames where the learner left rest
        self._arrives: deque[int] = deque(maxlen=64)   # ... and where it came to rest

    def update(self, item: tuple[np.ndarray, float]) -> list[RepUpdate]:
        x, progress = item
        self._t += 1
        at_rest = self.rest.update(x)[0]
        x = np.asarray(x, dtype=np.float64)
        column = seen_cost(self.spring.cost, x) if self._t % self.stride == 0 else None
        c0 = float(column[0]) if column is not None else self._start_pose_cost(x)
        near = c0 <= self._near_cost
        self._rises = self._rises + 1 if c0 > self._c0 else 0
        self._c0 = c0
        if c0 > self._c0_apex:                 # farthest from the start pose in this attempt ...
            self._c0_apex, self._c0_low = c0, c0
        self._c0_low = min(self._c0_low, c0)   # ... and closest to it since
        leaving = self._was_rest and not at_rest
        arriving = at_rest and not self._was_rest
        moving = self.rest.speed >= self.rest.speed_mps
        departing = self._was_near and not near and moving    # moving off the start pose
        if leaving:
            self._leaves.append(self._t)
        elif arriving:
            self._arrives.append(self._t)
        ended = []
        # in continuous motion the learner may never come near the start pose: having passed its
        # closest to it (3 frames moving away) at the end of the template also begins the next
        # (it came back from the attempt's farthest point to 0.7 of its cost, not a drift away)
        turn = (self._chain and self._rises == 3 and moving and self._c0_low <= 0.7 * self._c0_apex)
        fresh = self._t - self._realigned <= self.rest.frames    # progress still from before a realign
        done = (leaving or departing or turn) and self._active and progress >= 0.9 and not fresh
        if done:
            ended += self._flush()
        chain = self._chain
        if column is not None:
            ended += [self._close(m) for m in self.spring.step(column)]
        started = False
        if not self._active:
            if leaving:
                started, self._chain = True, False
            elif departing or ((ended or done) and chain and not at_rest):
                started, self._chain = True, True
        if started:
            self._rep += 1
            self._active = True
        elif arriving and self._active and progress >= 0.9 and not ended:
            ended += self._flush()
        self._was_rest, self._was_near = at_rest, near
        realign = (started and self._rep >= 1) or (done and (departing or turn))   # a new attempt
        if realign:
            self._realigned = self._t
            self._c0_apex = self._c0_low = 0.0
        return [RepUpdate(started, ended, at_rest, self._rep, realign)]

    def _start_pose_cost(self, x: np.ndarray) -> float:
        """``seen_cost`` of ``x`` against the template's first pose alone, without LocalCost's
        set-up (this runs every frame; the full column only every ``stride`` frames)."""
        d = x - self._pose0
        d *= d
        d2 = np.minimum(d @ _ONES3, self.spring.cost.tau2)
        total = float(d2 @ self._w)
        if math.isfinite(total):
            return total
        ok = np.isfinite(d2)
        seen = float(self._w[ok].sum())
        return float(d2[ok] @ self._w[ok]) * self.weight_sum / seen if seen > 0 else \
            self.spring.cost.tau2 * self.weight_sum

    def force_start(self) -> int:
        """A repetition starts now (a user reset): returns its id."""
        self._rep += 1
        self._active = True
        return self._rep

    def _flush(self) -> list:
        m = self.spring.flush()
        return [] if m is None else [self._close(m)]

    def finish(self) -> list[RepUpdate]:
        ended = [self._close(m) for m in self.spring.finish()]
        return [RepUpdate(False, ended, self._was_rest, self._rep)] if ended else []

    def start_of(self, start: int, end: int) -> int:
        """The repetition start for a match over frames ``start..end``: where the learner left
        rest for it (see the module docstring), or ``start`` when no such leaving is known."""
        left = [f for f in self._leaves if start - self.rest.frames - self.stride <= f <= start]
        came = [f for f in self._arrives if f <= start]
        if left and (not came or left[-1] > came[-1]):     # moving at the match start: it left just before
            return left[-1]
        later = [f for f in self._leaves if start < f <= end]
        return later[0] if later else start

    def _close(self, m: SpringMatch) -> tuple[int, int, int, float, float]:
        if not self._active:                 # a match with no start seen (e.g. moving from the first frame)
            self._rep += 1
        rep = self._rep
        self._active = False
        frames = max(self.n_template, m.end - m.start + 1)
        start, end = m.start * self.stride, m.end * self.stride
        return (rep, self.start_of(start, end), end, m.distance,
                rep_score(m.distance, frames, self.weight_sum, self.truncation_m))

    @classmethod
    def _unit_test_params(cls) -> list[dict]:
        rng = np.random.default_rng(5)
        tpl = np.cumsum(rng.normal(scale=0.03, size=(25, 3, 3)), axis=0)
        return [dict(template=tpl, rate_hz=100.0, rest_s=0.05)]

    @classmethod
    def _conformance_inputs(cls, params: dict, n: int, rng: np.random.Generator) -> list:
        tpl = params["template"]
        out: list = []
        while len(out) < n:
            out += [(tpl[0] + rng.normal(scale=1e-4, size=tpl.shape[1:]), 0.0) for _ in range(10)]
            out += [(p + rng.normal(scale=1e-3, size=p.shape), i / (len(tpl) - 1)) for i, p in enumerate(tpl)]
            out += [(tpl[-1] + rng.normal(scale=1e-4, size=tpl.shape[1:]), 1.0) for _ in range(10)]
        return out[:n]
