"""Reading and writing motion files: a suffix registry (readers and writers), marker loading.

``load_motion(path)`` dispatches on the suffix: marker files (C3D, TRC) go through
:func:`load_markers` and a marker set (auto-selected, or ``markerset=``); joint-centre files
(CSV, NPZ, BVH) are read directly.  Writers: CSV, NPZ, and TRC/C3D (:mod:`.export`).  Other parts add formats with :func:`register_reader` /
:func:`register_writer` (python-can's reader/writer registry is the model).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import FormatError, MarkerSetError
from ..markersets import load_markerset, select_markerset
from ..model import Motion
from .axes import (detect_up_by_spread, detect_up_from_vector, parse_up, to_y_up, unit_scale, up_name)
from .gaps import fill_gaps
from .markers import MarkerData

#: suffix → fn(path, markerset=None, up=None) -> Motion
READERS: dict[str, Callable[..., Motion]] = {}
#: suffix → fn(motion, path) -> None
WRITERS: dict[str, Callable[[Motion, Path], None]] = {}
#: suffix → fn(path) -> MarkerData in the file's own units and axes
MARKER_READERS: dict[str, Callable[[Path], MarkerData]] = {}

#: Gaps up to this long are filled by cubic interpolation (seconds).
DEFAULT_MAX_GAP_S = 0.1


def register_reader(suffix: str, fn: Callable[..., Motion]) -> None:
    """Make ``load_motion`` read files ending in ``suffix`` (e.g. ``".session"``) with ``fn``."""
    READERS[_suffix(suffix)] = fn


def register_writer(suffix: str, fn: Callable[[Motion, Path], None]) -> None:
    """Make ``save_motion`` write files ending in ``suffix`` with ``fn(motion, path)``."""
    WRITERS[_suffix(suffix)] = fn


def _suffix(s: str) -> str:
    s = s.lower()
    return s if s.startswith(".") else "." + s


def _lookup(table: dict, path: Path, verb: str):
    suffix = path.suffix.lower()
    if suffix not in table:
        raise FormatError(f"cannot {verb} '{path}': unknown suffix '{path.suffix}'; use one of "
                          f"{', '.join(sorted(table))}")
    return table[suffix]


def _existing_reader(table: dict, path: Path, verb: str):
    """``table``'s reader for ``path``'s suffix; FormatError for an unknown suffix or a missing file."""
    reader = _lookup(table, path, verb)
    if not path.exists():
        raise FormatError(f"cannot read '{path}': no such file; check the path")
    return reader


def load_motion(path: str | Path, markerset: str | Path | None = None, up: str | None = None) -> Motion:
    """Joint-centre motion (metres, Y up) from any supported file; FormatError/MarkerSetError if not.

    A suit recording (a folder of MT Manager exports or Xsens DOT CSVs, an OpenSim orientation
    ``.sto``: :func:`~coach_live.io.imu_files.is_imu_recording`) is solved to joint centres by
    the inertial calibration stage (:func:`coach_live.inertial.recording.load_imu_motion`, with
    the sensor mapping found beside it and the template body)."""
    p = Path(path)
    from .imu_files import is_imu_recording
    if is_imu_recording(p):
        if markerset is not None or up is not None:
            raise FormatError(f"cannot read '{p}' with a marker set or up axis: it is a suit recording "
                              "(sensor orientations, Z up by definition)")
        from ..inertial.recording import load_imu_motion  # the body model solves it
        return load_imu_motion(p)
    if p.is_dir():
        raise FormatError(f"cannot read '{p}': a folder is read only when it holds one trial's MT Manager "
                          "exports (.txt) or Xsens DOT CSVs; give a file or such a folder")
    return _existing_reader(READERS, p, "read")(p, markerset=markerset, up=up)


def save_motion(motion: Motion, path: str | Path) -> None:
    """Write ``motion`` in the format its suffix names (``.csv``, ``.npz``...)."""
    p = Path(path)
    _lookup(WRITERS, p, "write")(motion, p)


def _anatomical_up(compiled, data: MarkerData) -> tuple[int, int] | None:
    """Vertical axis from the pose: head (or chest/shoulders) minus the lowest leg joints, per frame.

    Only for sets with leg or hip joints: upper-body poses (a racing wheelchair athlete lies
    nearly flat) do not tell the vertical reliably.
    """
    pos, ok = compiled.apply(data.points, data.valid)
    joints = compiled.joints

    def mean_of(names: tuple[str, ...]) -> np.ndarray | None:
        idx = [joints.index(n) for n in names if n in joints]
        if not idx or not ok[:, idx].any():
            return None
        return np.nanmean(np.where(ok[:, idx, None], pos[:, idx], np.nan), axis=1)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        top = next((v for g in (("head",), ("chest", "r_shoulder", "l_shoulder"))
                    if (v := mean_of(g)) is not None), None)
        bottom = next((v for g in (("r_ankle", "l_ankle", "r_heel", "l_heel", "r_toe", "l_toe"),
                                   ("r_knee", "l_knee"), ("pelvis", "r_hip", "l_hip"))
                       if (v := mean_of(g)) is not None), None)
    if top is None or bottom is None:
        return None
    return detect_up_from_vector(top - bottom)


def _try_markerset(data: MarkerData, markerset: str | Path | None):
    """(set, compiled) for up detection, or (None, None) when no set fits the labels."""
    try:
        ms = load_markerset(markerset) if markerset is not None else select_markerset(data.labels)
        return ms, ms.compile(data.labels)
    except MarkerSetError:
        return None, None


def load_markers(path: str | Path, up: str | None = None, max_gap_s: float = DEFAULT_MAX_GAP_S,
                 markerset: str | Path | None = None) -> MarkerData:
    """Markers of a C3D/TRC file in metres, Y up, short gaps filled (see ``meta``).

    Vertical axis (``meta['up']`` in file axes, ``meta['up_source']`` says how): ``up`` if given;
    else from the pose when a full-body marker set fits (``markerset``, or auto-selected); else
    the file's own statement (TRC: Y; C3D: ``POINT:Y_SCREEN``); else the marker set's ``up``;
    else the longest axis of the marker cloud.  ``POINT:Y_SCREEN`` is a display setting and can be
    wrong (the Qualisys sample says -Z), which is why the pose comes first.
    """
    p = Path(path)
    data = _existing_reader(MARKER_READERS, p, "read markers from")(p)
    meta = dict(data.meta)
    if not data.valid.any():
        raise FormatError(f"cannot read '{p}': no usable frames (all {data.valid.size} marker samples are "
                          "marked invalid); re-export it with reconstructed markers")
    scale, units = unit_scale(meta.get("file_units"), data.points)
    pts = data.points * scale
    raw = MarkerData(data.labels, data.times, pts, data.valid, data.rate_hz, meta)
    ms, compiled = _try_markerset(raw, markerset) if up is None else (None, None)
    if up is not None:
        axis, sign = parse_up(up)
        how = "given"
    elif compiled is not None and (found := _anatomical_up(compiled, raw)) is not None:
        (axis, sign), how = found, "anatomy"
    elif meta.get("up_hint"):
        (axis, sign), how = parse_up(meta["up_hint"]), "file"
    elif ms is not None and ms.up:
        (axis, sign), how = parse_up(ms.up), "markerset"
    else:
        (axis, sign), how = detect_up_by_spread(pts), "spread"
    pts = to_y_up(pts, axis, sign)
    max_frames = int(round(max_gap_s * data.rate_hz)) if max_gap_s > 0 else 0
    pts, valid, filled = fill_gaps(pts, data.valid, max_frames)
    meta.update(units=units, up=up_name(axis, sign), up_source=how, filled=filled,
                gaps_filled=int(filled.sum()), gaps_left=int((~valid).sum()), max_gap_s=max_gap_s)
    return MarkerData(data.labels, data.times, pts, valid, data.rate_hz, meta)


def motion_from_markers(data: MarkerData, markerset: str | Path | None = None) -> Motion:
    """Apply a marker set (given, or auto-selected from the labels) to loaded markers.  When the
    set names an implement whose markers the file has, ``meta["implement"]`` holds its ``name``
    and its ends by time: ``times`` (T,), ``points`` (T, 2, 3) grip and tip, ``valid`` (T, 2)."""
    ms = load_markerset(markerset) if markerset is not None else select_markerset(data.labels)
    compiled = ms.compile(data.labels)
    pos, ok = compiled.apply(data.points, data.valid)
    filled_m = data.meta.get("filled")
    meta = {k: v for k, v in data.meta.items() if k not in ("filled", "rotations")}
    if filled_m is not None:
        meta["filled"] = (filled_m.astype(np.int64) @ compiled.depends.T.astype(np.int64) > 0) & ok
    if not ok.any():
        raise FormatError(f"cannot read '{meta.get('source', '?')}': no usable frames (no joint centre "
                          f"of marker set '{ms.name}' is ever valid)")
    meta.update(markerset=ms.name, performer_id=meta.get("performer_id", "p1"),
                joint_gaps_left=int((~ok).sum()))
    implement = ms.implement_track(data.labels, data.points, data.valid)
    if implement is not None:  # the set's held implement, by time (a slice of the motion keeps it whole)
        meta["implement"] = {"name": implement[0], "times": data.times, "points": implement[1],
                             "valid": implement[2]}
    return Motion(times=data.times, positions=pos, valid=ok, joints=compiled.joints,
                  rate_hz=data.rate_hz, meta=meta)


def _marker_file_reader(path: Path, markerset: str | Path | None = None, up: str | None = None) -> Motion:
    return motion_from_markers(load_markers(path, up=up, markerset=markerset), markerset)


def _register_builtin() -> None:
    from . import bvh, joints_csv, npz
    from .c3d import read_c3d
    from .trc import read_trc
    MARKER_READERS[".c3d"] = read_c3d
    MARKER_READERS[".trc"] = read_trc
    register_reader(".c3d", _marker_file_reader)
    register_reader(".trc", _marker_file_reader)
    register_reader(".bvh", bvh.read_bvh)
    register_reader(".csv", joints_csv.read_csv)
    register_writer(".csv", joints_csv.write_csv)
    register_reader(".npz", npz.read_npz)
    register_writer(".npz", npz.write_npz)
    from . import session  # noqa: F401  (registers .session, the runtime's recorded-session file)
    from . import export  # noqa: F401  (registers the .trc and .c3d writers)


__all__ = ["READERS", "WRITERS", "MarkerData", "load_markers", "load_motion", "motion_from_markers",
           "register_reader", "register_writer", "save_motion"]

_register_builtin()
