"""Canonical form: a uniform cubic B-spline per coordinate, resampled to the expert's rate.

The samples are the control points (the source design's Algorithm 1, sliding window of four
samples and its basis matrix ``M``).  Input timestamps, not frame counts, drive the resampling:
the spline parameter ``u`` runs 0, 1, 2, ... at the input timestamps and is linear in time
between them, so jittered or missing input frames only change where the outputs fall.  Output
``k`` is the curve at time ``t0 + k / rate_hz``.  At a knot the curve is the FIR
``[1, 4, 1] / 6`` of the samples (the curve approximates, it does not interpolate); the first
and last samples are repeated at the edges.

The stream (``BSplineResampler``) and the batch (``canonical_form``: ``scipy.signal.lfilter``
at the knots, ``scipy.interpolate.BSpline`` in between) are independent computations that agree
to rounding (checked to 1e-12 in the tests).  Latency: a knot value needs the next sample, a
value between knots ``i`` and ``i+1`` needs sample ``i+2``.

Channels carry a validity flag: an output channel is valid only when every control point with a
non-zero weight is, and invalid outputs hold NaN.  An input whose time does not increase (or
is not finite) is dropped and counted (``dropped``).  A gap in the input is bridged by the
curve; marking long gaps invalid is the caller's choice.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import BSpline
from scipy.signal import lfilter

from ..jit import kernel
from ..stage import Stage

#: The source design's basis matrix: ``Q(s) = [s³ s² s 1] · M · [P_{i-1} P_i P_{i+1} P_{i+2}]ᵀ``.
BASIS = np.array([[-1.0, 3.0, -3.0, 1.0],
                  [3.0, -6.0, 3.0, 0.0],
                  [-3.0, 0.0, 3.0, 0.0],
                  [1.0, 4.0, 1.0, 0.0]]) / 6.0

#: Fractional parameters this close to a knot are evaluated as the knot (timestamps that are
#: multiples of the period only up to rounding must not shift an output into the next segment).
KNOT_SNAP = 1e-6

#: The curve at a knot: this FIR of the samples before, at and after it.
KNOT_TAPS = np.array([1.0, 4.0, 1.0]) / 6.0


@kernel
def _slot(index: int, n: int) -> int:
    """Ring slot of control point ``index``, clamped to the samples 0..n−1 (edges repeated)."""
    return min(max(index, 0), n - 1) % 4


@kernel
def _push(tb: np.ndarray, xb: np.ndarray, vb: np.ndarray, slot: int, t: float, x: np.ndarray,
          valid: np.ndarray) -> None:
    """Store a sample in ring ``slot``: a channel is valid when flagged so and finite (invalid
    values are stored as 0 so that zero weights never meet NaN)."""
    tb[slot] = t
    for ch in range(len(x)):
        ok = valid[ch] and np.isfinite(x[ch])
        vb[slot, ch] = ok
        xb[slot, ch] = x[ch] if ok else 0.0


@kernel
def _emit(tb: np.ndarray, xb: np.ndarray, vb: np.ndarray, n: int, k: int, t0: float, rate_hz: float,
          last_knot: int, ys: np.ndarray, vs: np.ndarray) -> int:
    """Outputs ``k, k+1, ...`` (at times ``t0 + k / rate_hz``) up to parameter ``u = last_knot``
    (every control point they weight is present), at most ``len(ys)`` of them, into
    ``ys``/``vs``; returns how many.

    ``tb``/``xb``/``vb`` hold the last four samples in a ring (sample i in slot i % 4), ``n``
    samples accepted so far.  Control points past the buffered ones are clamped (the first and
    last samples repeated at the edges).
    """
    held = min(n, 4)
    first = n - held
    c = xb.shape[1]
    count = 0
    while count < len(ys):
        tk = t0 + (k + count) / rate_hz
        if n == 1:
            i, s = 0, (0.0 if k + count == 0 else np.inf)
        else:
            j = held - 2                              # last buffered segment start with t_j <= tk
            while j > 0 and tb[(first + j) % 4] > tk:
                j -= 1
            i = first + j
            s = (tk - tb[i % 4]) / (tb[(i + 1) % 4] - tb[i % 4])
        u = i + s
        if not np.isfinite(u):
            return count
        near = int(np.rint(u))
        if abs(u - near) <= KNOT_SNAP:                # the knot: FIR [1, 4, 1] / 6
            if near > last_knot:
                return count
            a, b, e = _slot(near - 1, n), _slot(near, n), _slot(near + 1, n)
            for ch in range(c):
                y = KNOT_TAPS[0] * xb[a, ch]
                y += KNOT_TAPS[1] * xb[b, ch]
                y += KNOT_TAPS[2] * xb[e, ch]
                ok = vb[a, ch] and vb[b, ch] and vb[e, ch]
                ys[count, ch] = y if ok else np.nan
                vs[count, ch] = ok
        else:
            seg = math.floor(u)
            if seg + 1 > last_knot:
                return count
            f = u - seg
            w = np.empty(4)                           # [f³ f² f 1] · BASIS
            for m in range(4):
                w[m] = f ** 3 * BASIS[0, m] + f ** 2 * BASIS[1, m] + f * BASIS[2, m] + BASIS[3, m]
            p0, p1, p2, p3 = _slot(seg - 1, n), _slot(seg, n), _slot(seg + 1, n), _slot(seg + 2, n)
            for ch in range(c):
                y = w[0] * xb[p0, ch] + w[1] * xb[p1, ch] + w[2] * xb[p2, ch] + w[3] * xb[p3, ch]
                ok = vb[p0, ch] and vb[p1, ch] and vb[p2, ch] and vb[p3, ch]
                ys[count, ch] = y if ok else np.nan
                vs[count, ch] = ok
        count += 1
    return count


@kernel
def push_emit(tb: np.ndarray, xb: np.ndarray, vb: np.ndarray, n: int, t: float, x: np.ndarray,
              valid: np.ndarray, k: int, t0: float, rate_hz: float, ys: np.ndarray, vs: np.ndarray) -> int:
    """:func:`_push` sample ``n`` (the ``n``-th accepted), then :func:`_emit` the outputs it
    completes (up to knot ``n − 1``): a stream's every sample in one compiled call (the
    arguments as :meth:`BSplineResampler.fused` gives them, the sample's values apart)."""
    _push(tb, xb, vb, n % 4, t, x, valid)
    return _emit(tb, xb, vb, n + 1, k, t0, rate_hz, n - 1, ys, vs)


#: The dtypes of the channel values and flags.
_VALUES, _FLAGS = np.dtype(np.float64), np.dtype(bool)


class BSplineResampler(Stage):
    """Uniform cubic B-spline (the source design's basis matrix) per channel, resampled to ``rate_hz``.

    ``update((t_s, x, valid))`` → list of ``(k, t_k, y, valid_k)`` for every output time that
    the new sample completes; ``finish()`` releases the tail (it needs the repeated last sample).
    When the input rate equals ``rate_hz`` and frames are regular, output ``k`` is the knot value
    of input ``k``.  State: the last four samples only.
    """

    #: Outputs one kernel call writes at most (a long input gap takes several calls).
    CHUNK = 16

    def __init__(self, rate_hz: float, n_channels: int):
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self.rate_hz = float(rate_hz)
        self.n_channels = int(n_channels)
        self._shape = (self.n_channels,)
        self._chunk_shape = (self.CHUNK, self.n_channels)
        self.reset()

    def reset(self) -> None:
        c = self.n_channels
        self._tb = np.zeros(4)                 # times of the last <= 4 samples (ring: sample i at i % 4)
        self._xb = np.zeros((4, c))            # values (NaN-free: invalid entries zeroed)
        self._vb = np.zeros((4, c), dtype=bool)    # validity
        self._n = 0                            # samples accepted so far
        self._t_last = -math.inf               # the time of the last one
        self._t0 = 0.0
        self._k = 0                            # next output index
        self.dropped = 0

    def _items(self, got: int, ys: np.ndarray, vs: np.ndarray) -> list[tuple[int, float, np.ndarray, np.ndarray]]:
        """The first ``got`` rows of a kernel call's outputs as ``(k, t_k, y, valid)``, numbered
        on; ``t_k`` as the kernel computes it (the same float operations)."""
        k, t0, rate = self._k, self._t0, self.rate_hz
        self._k = k + got
        return [(k + i, t0 + (k + i) / rate, ys[i], vs[i]) for i in range(got)]

    def _release(self, last_knot: int) -> list[tuple[int, float, np.ndarray, np.ndarray]]:
        out = []
        while True:
            # fresh output arrays for each call: the outputs are handed out as their rows
            ys, vs = np.empty(self._chunk_shape), np.empty(self._chunk_shape, dtype=bool)
            got = _emit(self._tb, self._xb, self._vb, self._n, self._k, self._t0, self.rate_hz, last_knot, ys, vs)
            out += self._items(got, ys, vs)
            if got < self.CHUNK:
                return out

    # -- Stage protocol ------------------------------------------------------------------
    def update(self, item: tuple[float, np.ndarray, np.ndarray]) -> list[tuple[int, float, np.ndarray, np.ndarray]]:
        """One sample: pushed and what it completes emitted in one compiled call.  Its every step
        runs per frame, so arrays of the right kind pass unconverted and the usual single
        output skips the general bookkeeping."""
        t, x, valid = item
        t = float(t)
        if not math.isfinite(t) or not t > self._t_last:
            self.dropped += 1
            return []
        shape = self._shape
        if not (type(x) is np.ndarray and x.dtype is _VALUES and x.shape == shape):
            x = np.asarray(x, dtype=np.float64).reshape(shape)
        if not (type(valid) is np.ndarray and valid.dtype is _FLAGS and valid.shape == shape):
            valid = np.asarray(valid, dtype=bool).reshape(shape)
        if self._n == 0:
            self._t0 = t
        ys, vs = np.empty(self._chunk_shape), np.empty(self._chunk_shape, dtype=bool)
        got = push_emit(self._tb, self._xb, self._vb, self._n, t, x, valid, self._k, self._t0, self.rate_hz, ys, vs)
        return self.pushed(t, got, ys, vs)

    def fused(self, t: float) -> tuple | None:
        """For a caller that pushes a sample at time ``t`` inside its own compiled call (the
        comparator's input step): :func:`push_emit`'s arguments but the sample's own (``t``,
        values, flags), ``(tb, xb, vb, n, k, t0, rate_hz, ys, vs)``; the caller then hands the
        count it returned, with ``ys`` and ``vs``, to :meth:`pushed`.  None when ``t`` must go
        through :meth:`update` (not after the last sample's time, or the stream's first)."""
        if not (self._n and t > self._t_last and t < math.inf):
            return None
        ys, vs = np.empty(self._chunk_shape), np.empty(self._chunk_shape, dtype=bool)
        return self._tb, self._xb, self._vb, self._n, self._k, self._t0, self.rate_hz, ys, vs

    def pushed(self, t: float, got: int, ys: np.ndarray,
               vs: np.ndarray) -> list[tuple[int, float, np.ndarray, np.ndarray]]:
        """After :func:`push_emit` took the sample at ``t`` and wrote ``got`` outputs into
        ``ys``/``vs``: the sample counted, and the outputs it completes as ``update`` returns them."""
        n, k = self._n, self._k
        self._n = n + 1
        self._t_last = t
        if got == 1:                           # the usual case: one output per sample
            self._k = k + 1
            return [(k, self._t0 + k / self.rate_hz, ys[0], vs[0])]
        out = self._items(got, ys, vs)
        if got == self.CHUNK:                  # a long gap: the rest of what the sample completes
            # with samples 0..n present: knot n-1 and every segment before it are complete
            out += self._release(n - 1)
        return out

    def finish(self) -> list[tuple[int, float, np.ndarray, np.ndarray]]:
        if self._n == 0:
            return []
        return self._release(self._n - 1)

    @classmethod
    def _unit_test_params(cls) -> list[dict]:
        return [{"rate_hz": 100.0, "n_channels": 3}, {"rate_hz": 240.0, "n_channels": 2},
                {"rate_hz": 60.0, "n_channels": 4}]

    @classmethod
    def _conformance_inputs(cls, params: dict, n: int, rng: np.random.Generator) -> list:
        d = params["n_channels"]
        dt = 1.0 / 100.0
        times = np.cumsum(dt * (1.0 + rng.uniform(-0.3, 0.3, n)))
        keep = rng.uniform(size=n) > 0.1                       # ~10 % missing frames
        x = np.cumsum(rng.normal(0.0, 0.01, (n, d)), axis=0)
        valid = rng.uniform(size=(n, d)) > 0.02
        return [(float(times[i]), x[i], valid[i]) for i in range(n) if keep[i]]

    def batch(self, items: list) -> list:
        if not items:
            return []
        times = np.array([float(t) for t, _, _ in items])
        keep = _increasing(times)
        if not keep.any():
            return []
        values = np.array([np.asarray(x, dtype=np.float64).reshape(self.n_channels) for _, x, _ in items])
        valid = np.array([np.asarray(v, dtype=bool).reshape(self.n_channels) for _, _, v in items])
        tk, yk, vk = _resample(times[keep], values[keep], valid[keep], self.rate_hz)
        return [(k, float(tk[k]), yk[k], vk[k]) for k in range(len(tk))]


def _increasing(times: np.ndarray) -> np.ndarray:
    """Which samples the stream accepts: finite times above every earlier accepted one."""
    keep = np.zeros(len(times), dtype=bool)
    last = -np.inf
    for i, t in enumerate(times):
        if np.isfinite(t) and t > last:
            keep[i], last = True, t
    return keep


def _resample(times: np.ndarray, values: np.ndarray, valid: np.ndarray,
              rate_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batch evaluation: knots by ``lfilter([1,4,1]/6)``, between knots by ``scipy BSpline``."""
    n, d = values.shape
    valid = valid & np.isfinite(values)
    x = np.where(valid, values, 0.0)
    n_max = int(np.floor((times[-1] - times[0]) * rate_hz)) + 2
    tk = times[0] + np.arange(n_max) / rate_hz
    if n == 1:
        u = np.where(np.arange(n_max) == 0, 0.0, np.inf)
    else:
        i = np.clip(np.searchsorted(times, tk, side="right") - 1, 0, n - 2)
        u = i + (tk - times[i]) / (times[i + 1] - times[i])
    keep = u <= (n - 1) + KNOT_SNAP
    tk, u = tk[keep], u[keep]
    n_out = len(tk)
    near = np.rint(u)
    on_knot = np.abs(u - near) <= KNOT_SNAP
    # padded control points P_{-1} = P_0, P_n = P_{n-1}
    padded = np.concatenate([x[:1], x, x[-1:]])
    padded_v = np.concatenate([valid[:1], valid, valid[-1:]])
    knot_vals = lfilter(KNOT_TAPS, [1.0], padded, axis=0)[2:]           # knot i at row i
    knot_valid = padded_v[:-2] & padded_v[1:-1] & padded_v[2:]
    y = np.empty((n_out, d))
    v = np.empty((n_out, d), dtype=bool)
    ki = near[on_knot].astype(np.int64)
    y[on_knot] = knot_vals[ki]
    v[on_knot] = knot_valid[ki]
    off = ~on_knot
    if off.any():
        knots = np.arange(n + 6, dtype=np.float64) - 3.0                 # B_m centred on sample m-1
        y[off] = BSpline(knots, padded, 3, extrapolate=False)(u[off])
        seg = np.floor(u[off]).astype(np.int64)                          # points seg-1 .. seg+2
        pv = padded_v
        v[off] = pv[seg] & pv[seg + 1] & pv[seg + 2] & pv[seg + 3]
    y[~v] = np.nan
    return tk, y, v


def canonical_form(times: np.ndarray, values: np.ndarray, rate_hz: float,
                   valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Batch canonical form of a whole signal set: ``(times_out (K,), values_out (K, d))``.

    ``values`` is (T, d) (or (T, J, 3), reshaped); NaN or ``valid == False`` marks missing
    samples, and outputs touching them are NaN.  Samples whose time does not increase are
    dropped, as the stream does.  Same numbers as :class:`BSplineResampler`.
    """
    times = np.asarray(times, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    shape = values.shape[1:]
    values = values.reshape(len(times), -1)
    if valid is None:
        valid = np.isfinite(values)
    else:
        valid = np.asarray(valid, dtype=bool).reshape(len(times), -1)
        if valid.shape != values.shape:            # per-joint flags (T, J) for (T, J, 3) values
            valid = np.repeat(valid, values.shape[1] // valid.shape[1], axis=1)
    keep = _increasing(times)
    if not keep.any():
        return np.empty(0), np.empty((0,) + shape)
    tk, y, _ = _resample(times[keep], values[keep], valid[keep], rate_hz)
    return tk, y.reshape((len(tk),) + shape)
