"""The feedback message's array blocks, laid out in one compiled call each.

A feedback message carries eight per-joint arrays and one record per arrow (``docs/protocol.md``).
Written with numpy, that is about twenty small calls per message (a conversion, a shape check
and a ``tobytes`` per array, a stack and two scatters for the arrows): 45 µs of the engine's
~210 µs per frame.  Compiled, each block is one call that writes the bytes in order.  The bytes
are those of numpy's ``tobytes`` of the arrays in the wire's little-endian order
(``tests/test_wire.py`` pins them against messages written by hand from the docs), so this
module refuses to load on a big-endian host rather than write the other byte order.

For :mod:`coach_live.wire` only, which checks and converts the arrays first; the kernels check
the shapes again (numba does not check bounds), so a wrong call is a ValueError, never a write
out of bounds.  Kept apart from the codec so that processes that only decode (drivers, viewer
sources, taps) never import numba for it: :func:`coach_live.wire.encode_feedback` imports it on
first use.
"""

from __future__ import annotations

import sys

import numpy as np

from .jit import kernel

if sys.byteorder != "little":  # the kernels write native floats; the wire format is little-endian
    raise ImportError("coach_live's feedback encoder writes little-endian floats natively; this host "
                      "is big-endian")

_FLOATS_PER_ARROW = 6


@kernel
def _put_rows(f: np.ndarray, at: int, rows: np.ndarray, n: int) -> None:
    """``rows`` ((n, 3), any layout) into ``f`` from ``at`` on, row by row."""
    if rows.shape[0] != n or rows.shape[1] != 3:
        raise ValueError("feedback arrays of different joint counts")
    for j in range(n):
        for c in range(3):
            f[at + 3 * j + c] = rows[j, c]


@kernel
def joint_rows(learner: np.ndarray, expert: np.ndarray, velocity: np.ndarray, diff: np.ndarray,
               distance: np.ndarray, tempo: np.ndarray, timing: np.ndarray, enabled: np.ndarray) -> np.ndarray:
    """The per-joint block of a feedback message: learner, expert, expert velocity and diff
    ((n, 3) float64 each, row by row), distance and tempo ((n,) float64), timing (int8) and
    enabled (u8 or bool, one byte each), as bytes.  Arrays of any strides are read the same."""
    n = distance.shape[0]
    if tempo.shape[0] != n or timing.shape[0] != n or enabled.shape[0] != n:
        raise ValueError("feedback arrays of different joint counts")
    floats = 14 * 8 * n
    out = np.empty(floats + 2 * n, np.uint8)
    f = out[:floats].view(np.float64)
    _put_rows(f, 0, learner, n)
    _put_rows(f, 3 * n, expert, n)
    _put_rows(f, 6 * n, velocity, n)
    _put_rows(f, 9 * n, diff, n)
    for j in range(n):
        f[12 * n + j] = distance[j]
        f[13 * n + j] = tempo[j]
    for j in range(n):
        out[floats + j] = np.uint8(timing[j])       # int8 two's complement: -1 is 255
        out[floats + n + j] = np.uint8(enabled[j])
    return out


@kernel
def arrow_rows(template: np.ndarray, starts: np.ndarray, origins: np.ndarray, vectors: np.ndarray,
               visible: np.ndarray) -> np.ndarray:
    """The arrows block: ``template`` (count, name lengths and names in place, see
    ``wire._arrow_layout``) with each arrow's origin and vector (6 float64 from byte ``starts[i]``
    on) and its visible byte (u8 or bool, right after them) filled in."""
    k = origins.shape[0]
    size = 8 * _FLOATS_PER_ARROW
    if origins.shape[1] != 3 or vectors.shape[0] != k or vectors.shape[1] != 3 or visible.shape[0] != k \
            or starts.shape[0] != k:
        raise ValueError("an arrows layout of another count of arrows")
    out = template.copy()
    values = np.empty(_FLOATS_PER_ARROW, np.float64)
    raw = values.view(np.uint8)
    for i in range(k):
        at = starts[i]
        if not (0 <= at and at + size < out.shape[0]):
            raise ValueError("an arrows layout beyond its template")
        for c in range(3):
            values[c] = origins[i, c]
            values[3 + c] = vectors[i, c]
        for b in range(size):
            out[at + b] = raw[b]
        out[at + size] = np.uint8(visible[i])
    return out
