"""Units and vertical-axis handling: everything leaves this module in metres, Y up, right-handed.

The conversion to Y up is a proper rotation (never a mirror): a cyclic permutation of the axes
that brings the vertical axis to Y ((x, y, z) -> (y, z, x) for Z up), then a half turn about X
when the vertical axis points down.  This is also the mapping OpenSim exports use, so a Z-up
C3D and the TRC derived from it agree without a further rotation.
"""

from __future__ import annotations

import warnings

import numpy as np

from ..errors import FormatError

#: Metres per unit for the unit strings found in files.
UNIT_SCALE: dict[str, float] = {"m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "metres": 1.0,
                                "cm": 0.01, "mm": 0.001, "millimeter": 0.001, "millimeters": 0.001}

_AXES = {"x": 0, "y": 1, "z": 2}


def parse_up(up: str) -> tuple[int, int]:
    """``'Z'``, ``'+z'``, ``'-Y'`` → (axis index, sign); FormatError for anything else."""
    s = str(up).strip().lower()
    sign = -1 if s.startswith("-") else 1
    s = s.lstrip("+-")
    if s not in _AXES:
        raise FormatError(f"unknown up axis {up!r}; use one of X, Y, Z, -X, -Y, -Z")
    return _AXES[s], sign


def up_name(axis: int, sign: int) -> str:
    """(2, 1) → ``'+Z'``."""
    return ("+" if sign > 0 else "-") + "XYZ"[axis]


def rotation_to_y_up(axis: int, sign: int) -> np.ndarray:
    """3×3 proper rotation R with R @ e_axis*sign = +Y."""
    perm = {1: (0, 1, 2), 2: (1, 2, 0), 0: (2, 0, 1)}[axis]  # new (x, y, z) taken from old axes
    r = np.zeros((3, 3))
    for new, old in enumerate(perm):
        r[new, old] = 1.0
    if sign < 0:
        r = np.diag([1.0, -1.0, -1.0]) @ r
    return r


def to_y_up(points: np.ndarray, axis: int, sign: int) -> np.ndarray:
    """Rotate (..., 3) points so that the given file axis becomes +Y."""
    return points @ rotation_to_y_up(axis, sign).T


def rotate_up(points: np.ndarray, up: str | None) -> np.ndarray:
    """``points`` rotated so that the axis ``up`` names (``'Z'``, ``'-Y'``...) becomes +Y; as they are for None.

    For joint-centre files (CSV, npz, BVH), which are Y up unless the user says otherwise.
    """
    return points if up is None else to_y_up(points, *parse_up(up))


def unit_scale(units: str | None, points: np.ndarray) -> tuple[float, str]:
    """Metres per file unit and the unit name; detected from the data when ``units`` is missing.

    Detection uses the median per-frame extent of the marker cloud: a person spans 0.3–3 m, so
    an extent above 350 is millimetres, above 5 centimetres, else metres.
    """
    u = (units or "").strip().lower()
    if u in UNIT_SCALE:
        return UNIT_SCALE[u], {"meter": "m", "meters": "m", "metre": "m", "metres": "m",
                               "millimeter": "mm", "millimeters": "mm"}.get(u, u)
    ext = cloud_extent(points)
    if not np.isfinite(ext):
        return 1.0, "m"
    if ext > 350:
        return 0.001, "mm"
    if ext > 5:
        return 0.01, "cm"
    return 1.0, "m"


def cloud_extent(points: np.ndarray) -> float:
    """Median over frames of the largest per-axis extent of the valid points (file units)."""
    if not np.isfinite(points).any():
        return float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ext = np.nanmax(points, axis=1) - np.nanmin(points, axis=1)  # (T, 3)
        return float(np.nanmedian(np.nanmax(ext, axis=1)))


def detect_up_by_spread(points: np.ndarray) -> tuple[int, int]:
    """Fallback when nothing better is known: the axis of largest median per-frame extent, pointing +.

    A standing or seated person is taller than wide, so the marker cloud's longest axis is
    usually vertical; the sign cannot be told from the cloud alone and is taken as positive.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ext = np.nanmax(points, axis=1) - np.nanmin(points, axis=1)
        med = np.nanmedian(ext, axis=0)
    if not np.isfinite(med).any():
        return 1, 1
    return int(np.nanargmax(med)), 1


def detect_up_from_vector(vec: np.ndarray) -> tuple[int, int] | None:
    """Vertical axis from (T, 3) samples of an anatomical 'up' vector (e.g. head minus feet).

    The axis must carry the largest component in most frames and keep one sign; None when the
    evidence is not consistent (e.g. a person lying down, or too few valid frames).
    """
    v = vec[np.isfinite(vec).all(axis=1)]
    if len(v) < 1:
        return None
    dominant = np.argmax(np.abs(v), axis=1)
    counts = np.bincount(dominant, minlength=3)
    axis = int(np.argmax(counts))
    if counts[axis] < 0.6 * len(v):
        return None
    comp = v[dominant == axis, axis]
    pos = float(np.mean(comp > 0))
    if pos >= 0.8:
        return axis, 1
    if pos <= 0.2:
        return axis, -1
    return None
