"""The feedback message's array blocks, laid out in one compiled call each.

A feedback message carries eight per-joint arrays and one record per arrow (``docs/protocol.md``).
Written with numpy, that is about twenty small calls per message (a conversion, a shape check
and a ``tobytes`` per array, a stack and two scatters for the arrows): 35-80 µs of the engine's
time per output frame, a fifth of all it spends on a frame.  Compiled, each block is one call
that writes the bytes in order.  The bytes are the same as numpy's ``tobytes`` of the arrays in
little-endian order (``tests/test_wire.py`` and ``tests/test_wire_golden.py`` pin them), so this
module refuses to load on a big-endian host rather than write the other byte order.

Kept apart from :mod:`coach_live.wire` so that processes that only decode (drivers, viewer
sources, taps) never import numba: :func:`coach_live.wire.encode_feedback` imports it on first use.
"""

from __future__ import annotations

import sys

import numpy as np

from .jit import kernel

if sys.byteorder != "little":  # the kernels write native floats; the wire format is little-endian
    raise ImportError("coach_live's feedback encoder writes little-endian floats natively; this host "
                      "is big-endian")


@kernel
def _put_rows(f: np.ndarray, at: int, rows: np.ndarray) -> None:
    """``rows`` ((n, 3), any layout) into ``f`` from ``at`` on, row by row."""
    for j in range(rows.shape[0]):
        for c in range(3):
            f[at + 3 * j + c] = rows[j, c]


@kernel
def joint_rows(learner: np.ndarray, expert: np.ndarray, velocity: np.ndarray, diff: np.ndarray,
               distance: np.ndarray, tempo: np.ndarray, timing: np.ndarray, enabled: np.ndarray) -> np.ndarray:
    """The per-joint block of a feedback message: learner, expert, expert velocity and diff
    ((n, 3) float64 each, row by row), distance and tempo ((n,) float64), timing (int8) and
    enabled (one byte, 0 or 1), as bytes.  Arrays of other layouts or strides are read the same."""
    n = distance.shape[0]
    floats = 14 * 8 * n
    out = np.empty(floats + 2 * n, np.uint8)
    f = out[:floats].view(np.float64)
    _put_rows(f, 0, learner)
    _put_rows(f, 3 * n, expert)
    _put_rows(f, 6 * n, velocity)
    _put_rows(f, 9 * n, diff)
    for j in range(n):
        f[12 * n + j] = distance[j]
        f[13 * n + j] = tempo[j]
    for j in range(n):
        out[floats + j] = np.uint8(np.int8(timing[j]))
        out[floats + n + j] = np.uint8(enabled[j])
    return out


@kernel
def arrow_rows(template: np.ndarray, floats_at: np.ndarray, visible_at: np.ndarray, origins: np.ndarray,
               vectors: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """The arrows block: ``template`` (count, name lengths and names in place, see
    ``wire._arrow_layout``) with each arrow's origin and vector (6 float64, at ``floats_at``, 48
    offsets per arrow) and its visible byte (at ``visible_at``) filled in."""
    out = template.copy()
    values = np.empty(6 * origins.shape[0], np.float64)
    for i in range(origins.shape[0]):
        for c in range(3):
            values[6 * i + c] = origins[i, c]
            values[6 * i + 3 + c] = vectors[i, c]
    raw = values.view(np.uint8)
    for b in range(floats_at.shape[0]):
        out[floats_at[b]] = raw[b]
    for i in range(visible_at.shape[0]):
        out[visible_at[i]] = 1 if visible[i] else 0
    return out
