"""The NatNet driver's joint mapping in one compiled call.

A linear marker set's joints from one frame's labelled markers, as numpy, is about fifteen
small calls (occlusion and finiteness masks, two matrix products, two selects).  Each call
costs a microsecond warm but four to five right after a datagram wakes the driver, when
caches are cold: 96 µs of the 260 µs a frame spent between ``recvfrom`` and its ZeroMQ publish
(``benchmarks/natnet_bench.py``).  Compiled, it is one call that reads each marker a joint
weighs once.

Imported on first use (:func:`.labels.load_linear_joints`), so that only a driver that may map
labelled markers loads numba: the import and :func:`warm_up` take about 0.5 s, which the NatNet
driver spends when it is created, before the stream starts, not when MODELDEF arrives (drivers
of skeletons and other devices stay without numba).
"""

from __future__ import annotations

import numpy as np

from coach_live.jit import kernel

from . import protocol as P


@kernel
def linear_joints(pos: np.ndarray, params: np.ndarray, rows: np.ndarray, weights: np.ndarray,
                  missing: np.ndarray, occluded: int, out: np.ndarray, valid: np.ndarray) -> None:
    """Fill ``out`` (J, 3) and ``valid`` (J,) from one frame's markers.

    ``pos`` (N, 3) and ``params`` (N,) are the frame's labelled-marker fields (any strides,
    read-only views into the packet included); ``weights`` (J, K) weighs the frame records
    ``rows`` (K,); ``missing`` (J,) marks joints that weigh a label the frame does not stream.
    A joint is valid when it is not missing and every record it weighs is not ``occluded``
    (that params bit) and has finite coordinates; an invalid joint holds NaN.  Its position
    is the weighted sum in record order (to rounding what ``weights @ positions`` gives).
    """
    n_joints, n_rows = weights.shape
    for j in range(n_joints):
        good = not missing[j]
        x = y = z = 0.0
        for k in range(n_rows if good else 0):
            c = weights[j, k]
            if c == 0.0:
                continue
            r = rows[k]
            px, py, pz = np.float64(pos[r, 0]), np.float64(pos[r, 1]), np.float64(pos[r, 2])
            if (params[r] & occluded) != 0 or not (np.isfinite(px) and np.isfinite(py) and np.isfinite(pz)):
                good = False
                break
            x += c * px
            y += c * py
            z += c * pz
        valid[j] = good
        if good:
            out[j, 0], out[j, 1], out[j, 2] = x, y, z
        else:
            out[j, 0] = out[j, 1] = out[j, 2] = np.nan


_warm = False


def warm_up() -> None:
    """Load (or, on a machine's first run, compile) :func:`linear_joints` for both kinds of field
    it meets: read-only views into a packet (bitstream 3.0 and later) and writable arrays
    (earlier bitstreams, copies).  Later calls return at once."""
    global _warm
    if _warm:
        return
    packet = np.frombuffer(bytes(P.MARKER_DTYPE.itemsize), P.MARKER_DTYPE)
    for labeled in (packet, packet.copy()):
        linear_joints(labeled["pos"], labeled["params"], np.zeros(1, np.int64), np.zeros((0, 1)),
                      np.zeros(0, bool), P.MARKER_OCCLUDED, np.empty((0, 3)), np.empty(0, bool))
    _warm = True
