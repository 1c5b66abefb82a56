"""B-spline canonical form: the source design's basis matrix, streamed == batch (lfilter + scipy BSpline)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from coach_live.engine.spline import BASIS, BSplineResampler, canonical_form


def _stream(times, values, rate, valid=None):
    d = values.shape[1]
    r = BSplineResampler(rate, d)
    out = []
    for i in range(len(times)):
        out += r.update((times[i], values[i], np.ones(d, bool) if valid is None else valid[i]))
    out += r.finish()
    return r, out


def _signal(rng, n, d):
    return np.cumsum(rng.normal(0.0, 0.01, (n, d)), axis=0)


def test_basis_matrix_weights():
    w = lambda s: np.array([s ** 3, s ** 2, s, 1.0]) @ BASIS  # noqa: E731
    assert np.allclose(w(0.0), [1 / 6, 4 / 6, 1 / 6, 0.0], atol=1e-15)
    assert np.allclose(w(0.5), np.array([1, 23, 23, 1]) / 48, atol=1e-15)
    assert np.allclose(w(1.0), [0.0, 1 / 6, 4 / 6, 1 / 6], atol=1e-15)


@pytest.mark.parametrize("case", ["regular", "jittered", "missing", "upsampled", "downsampled"])
def test_stream_equals_batch(case):
    rng = np.random.default_rng(hash(case) % 2 ** 32)
    n, d, rate = 400, 6, 100.0
    t = np.arange(n) / 100.0
    if case == "jittered":
        t = t + rng.uniform(-0.004, 0.004, n)
    keep = rng.uniform(size=n) > 0.25 if case == "missing" else np.ones(n, bool)
    rate = {"upsampled": 240.0, "downsampled": 60.0}.get(case, rate)
    t, x = t[keep], _signal(rng, n, d)[keep]
    _, out = _stream(t, x, rate)
    tk, y = canonical_form(t, x, rate)
    assert [o[0] for o in out] == list(range(len(tk)))
    assert np.abs(np.array([o[1] for o in out]) - tk).max() == 0.0
    assert np.abs(np.array([o[2] for o in out]) - y).max() <= 1e-12
    assert tk[-1] <= t[-1] + 1e-9 and tk[-1] > t[-1] - 1.0 / rate


def test_equal_rate_is_fir_141():
    rng = np.random.default_rng(1)
    x = _signal(rng, 200, 3)
    t = np.arange(200) / 100.0
    _, out = _stream(t, x, 100.0)
    padded = np.concatenate([x[:1], x, x[-1:]])
    fir = lfilter(np.array([1.0, 4.0, 1.0]) / 6.0, [1.0], padded, axis=0)[2:]
    assert len(out) == 200
    assert np.abs(np.array([o[2] for o in out]) - fir).max() <= 1e-15


def test_latency_one_sample_at_equal_rate():
    r = BSplineResampler(100.0, 1)
    counts = [len(r.update((i / 100.0, np.array([float(i)]), np.array([True])))) for i in range(10)]
    assert counts == [0] + [1] * 9          # knot k comes out with sample k+1
    assert len(r.finish()) == 1


def test_invalid_channels_propagate_to_touching_outputs():
    rng = np.random.default_rng(2)
    x = _signal(rng, 50, 2)
    valid = np.ones((50, 2), bool)
    valid[20, 0] = False
    x[20, 0] = np.nan
    _, out = _stream(np.arange(50) / 100.0, x, 100.0, valid)
    bad = [o[0] for o in out if not o[3][0]]
    assert bad == [19, 20, 21]
    assert all(o[3][1] for o in out)
    assert np.isnan(out[20][2][0]) and np.isfinite(out[20][2][1])
    _, y = canonical_form(np.arange(50) / 100.0, x, 100.0)
    assert np.flatnonzero(np.isnan(y[:, 0])).tolist() == [19, 20, 21]


def test_non_increasing_times_are_dropped_and_counted():
    r, out = _stream(np.array([0.0, 0.01, 0.01, 0.005, np.nan, 0.02, 0.03]), np.arange(7.0)[:, None], 100.0)
    assert r.dropped == 3
    assert len(out) == 4


def test_real_signal_stream_equals_batch_and_error_bound():
    """On the bundled CMU dribble-and-shoot (120 Hz, every joint coordinate)."""
    from _bundled import dribble_shoot
    m = dribble_shoot()
    x = m.positions.reshape(m.n_frames, -1)
    rng = np.random.default_rng(5)
    t = m.times - m.times[0] + rng.uniform(-0.002, 0.002, m.n_frames)
    _, out = _stream(t, x, 240.0)
    tk, y = canonical_form(t, x, 240.0)
    assert np.abs(np.array([o[2] for o in out]) - y).max() <= 1e-12
    # at the input rate the curve misses each sample by exactly (P[k-1] - 2P[k] + P[k+1]) / 6 (≈ h²a/6)
    tk, y = canonical_form(m.times, x, m.rate_hz)
    model = (x[:-2] - 2 * x[1:-1] + x[2:]) / 6.0
    assert np.abs((y - x)[1:-1] - model).max() <= 1e-12
