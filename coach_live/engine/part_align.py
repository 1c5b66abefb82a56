"""Per-part alignment: each body part's own motion, relative to its parent, matched in time.

The frame-level aligner matches the whole body, so a limb that runs late while the rest of the
body keeps time hardly moves the match, and every tempo measured on that one path reads the
same.  Here every joint j other than a root has a *part signal*, its bone vector
``x_j − x_parent(j)``: the joint's motion with its parent's removed.  A root keeps the body's
match: its own position alone (the chest) would also carry every placement error, and near a
still pose a 7 mm offset let its match wander by half a second (squats1, leg warped).  Each
part gets its own open-end DTW against the expert's bone vectors, one column per learner frame:

- asymmetric steps, as the body aligner (the part's expert frame advances 0, 1 or 2 per learner
  frame; ``D_t[i] = min_s D_{t−1}[i − s] + w_s · c[i]``), with the same step weights, so a part
  whose bone does not move (a flat cost) keeps pace instead of stalling or racing;
- local cost ``c[i]`` = squared distance of the learner's bone vector to the expert's at frame i;
- a band of ±``reach`` expert frames (0.1 s) around the part's previous match, itself kept
  within ±``half`` (0.4 s) of the whole-body match ``b``: a part can lead or lag the body by a
  fraction of a second, not by a repetition of a periodic motion, so a limb cannot lock onto
  another repetition; and within its narrow band a part's match cannot leap to a distant
  frame that happens to fit one bone (DJ2 against DJ1: with the whole ±0.4 s searched 63 % of
  all joint-frames read ok, with the band 75 %, over a quarter of the cells);
- the part's live match is the argmin of its column (open end), a new column is seeded from
  its costs when the band has left every reachable cell, and columns are rebased (their
  minimum subtracted) so long streams keep full precision.

A bone's own timing and a spatial difference can look alike: a knee that bends less than the
expert's, or an arm held 12° to the side, never reaches the expert's bone vector, and its own
path stalls where the body's keeps going.  So each part also keeps *evidence*: exponential
averages of its local cost along its own match and along the body's.  The temporal analyser
trusts a part's own path only where it explains the bone much better than the body's timing
does (own cost below a fraction of the body-timing cost); otherwise the part moves in time with
its parent.  A limb that truly runs late misses the body's timing by its whole lag and passes
easily; a limb that is only shaped differently misses both by about as much.

:func:`part_columns` is the compiled frame step (the temporal analyser's frame kernel calls
it); :func:`bone_planes` prepares the expert's side once.
"""

from __future__ import annotations

import numpy as np

from ..jit import kernel

_INF = np.inf


def bone_planes(positions: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """The expert's bone vectors ``x_j − x_parent(j)`` as (J, 3, N) coordinate planes (the
    kernel runs over contiguous expert frames); a root's row is zero and never read."""
    pos = np.nan_to_num(np.asarray(positions, dtype=np.float64))
    parents = np.asarray(parents, dtype=np.int64)
    bones = np.zeros_like(pos)
    child = parents >= 0
    bones[:, child] = pos[:, child] - pos[:, parents[child]]
    return np.ascontiguousarray(bones.transpose(1, 2, 0))


@kernel
def first_min(a: np.ndarray) -> int:
    """Index of the first smallest element of ``a`` (not empty)."""
    best = 0
    for k in range(1, len(a)):
        if a[k] < a[best]:
            best = k
    return best


@kernel
def part_columns(x: np.ndarray, parts: np.ndarray, parents: np.ndarray, planes: np.ndarray, d: np.ndarray,
                 band: np.ndarray, started: bool, body: int, half: int, reach: int, w0: float, w1: float,
                 w2: float, match: np.ndarray, evidence: np.ndarray, alpha: float) -> None:
    """One learner frame of the DTW of every joint in ``parts`` (none a root), in place; each
    part's live expert frame into ``match`` (which holds its previous one).

    ``x`` is the learner pose (J·3, joint-major), ``planes`` the expert's :func:`bone_planes`,
    ``d`` (J, N + 2) each part's previous column over all expert frames (two cells of padding in
    front, inf outside its band), ``band`` (2, J) each part's band [lo, hi): ±``reach`` around
    its previous match, within ±``half`` of the body's; ``started``: not the first frame.
    ``evidence`` (2, J) holds each part's exponential averages (weight ``alpha`` for the new
    frame) of the squared bone distance at its own match (row 0) and at the body's (row 1).
    Each new column goes to scratch first (the previous one is read whole), then back rebased;
    the first column of an alignment is the costs.
    """
    n = planes.shape[2]
    blo, bhi = min(max(body - half, 0), n - 1), min(body + half + 1, n)
    at = min(max(body, 0), n - 1)
    cost, new = np.empty(2 * reach + 1), np.empty(2 * reach + 1)
    for j in parts:
        centre = min(max(match[j], blo), bhi - 1) if started else at
        lo, hi = max(centre - reach, blo), min(centre + reach + 1, bhi)
        m = hi - lo
        p = parents[j]
        bx, by, bz = x[3 * j] - x[3 * p], x[3 * j + 1] - x[3 * p + 1], x[3 * j + 2] - x[3 * p + 2]
        ex, ey, ez = planes[j, 0, lo:hi], planes[j, 1, lo:hi], planes[j, 2, lo:hi]
        col = d[j]
        for k in range(m):                     # the costs, and the new column from the previous one
            dx, dy, dz = ex[k] - bx, ey[k] - by, ez[k] - bz
            c = dx * dx + dy * dy + dz * dz
            cost[k] = c
            q0, q1, q2 = col[lo + k + 2] + w0 * c, col[lo + k + 1] + w1 * c, col[lo + k] + w2 * c
            v = q1 if q1 < q0 else q0
            new[k] = q2 if q2 < v else v
        if not started:
            new[:m] = cost[:m]
        best = first_min(new[:m])
        if new[best] == _INF:                  # nothing reachable: seed from the costs
            new[:m] = cost[:m]
            best = first_min(new[:m])
        mn = new[best]
        col[band[0, j] + 2:band[1, j] + 2] = _INF       # the previous band
        for k in range(m):                     # rebased (algorithms.md §2.6)
            col[lo + k + 2] = new[k] - mn
        band[0, j], band[1, j] = lo, hi
        match[j] = lo + best
        along = (planes[j, 0, at] - bx) ** 2 + (planes[j, 1, at] - by) ** 2 + (planes[j, 2, at] - bz) ** 2
        evidence[0, j] += alpha * (cost[best] - evidence[0, j])
        evidence[1, j] += alpha * (along - evidence[1, j])
