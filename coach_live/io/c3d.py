"""C3D files via ezc3d: labelled markers, or segment poses (``ROTATION`` group, Theia exports).

Untrusted C3D never reaches ezc3d unchecked.  ezc3d (C++) segfaults, aborts or loops on some
one-byte corruptions, so reading is two steps:

1. :func:`coach_live.io.c3d_check.check_c3d` validates the header, every parameter record and
   the data block's extent in pure Python (precise messages; bounds what ezc3d can allocate);
2. ezc3d parses the validated bytes in a child process (:mod:`coach_live.io.isolated`), so a
   crash the check did not foresee is a one-line FormatError, not the death of the engine.

The check alone was not enough: it cannot model every group and combination ezc3d acts on,
and the fuzzer (``benchmarks/fuzz.py --target c3d``) counts how often step 2 still catches one.
The header's last-frame field is not trusted: a data block of whole frames shorter than the
header announces is read as it is (Optotrak files announce 1149 frames and hold 29); a data
block that ends inside a frame is a truncated file.

Invalid samples: a negative residual, a NaN coordinate, or a sample exactly at (0, 0, 0), which
some exporters write for a gap without flagging it (the sprinter C3D has one).  Segment poses
become one "marker" per segment at the segment's origin, labelled by segment name
(``r_thigh``...), so a marker set can map them to joints like any other marker.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import FormatError
from .c3d_check import check_c3d
from .files import read_bytes
from .isolated import call_isolated
from .markers import MarkerData
from .rate import check_rate

#: Seconds the child process may take to parse one file before it is killed.
PARSE_TIMEOUT_S = 120.0

_WANTED = {"POINT": ("UNITS", "Y_SCREEN", "RATE", "LABELS"), "MANUFACTURER": ("COMPANY",),
           "ROTATION": ("RATE", "LABELS")}


def parse_validated(buf: bytes) -> dict:
    """ezc3d's reading of ``buf`` as plain data (runs in the child process; see the module doc)."""
    import tempfile

    import ezc3d

    with tempfile.NamedTemporaryFile(suffix=".c3d") as tmp:
        tmp.write(buf)
        tmp.flush()
        c = ezc3d.c3d(tmp.name)
    params = {g: {n: {"value": c["parameters"][g][n]["value"]} for n in names if n in c["parameters"].get(g, {})}
              for g, names in _WANTED.items() if g in c["parameters"]}
    data = c["data"]
    return {"parameters": params, "first_frame": int(c["header"]["points"]["first_frame"]),
            "frame_rate": float(c["header"]["points"]["frame_rate"]), "points": data["points"],
            "residuals": data["meta_points"]["residuals"], "rotations": data.get("rotations")}


def _value(params: dict, group: str, name: str, default=None):
    try:
        return params[group][name]["value"]
    except KeyError:
        return default


def read_c3d(path: str | Path) -> MarkerData:
    """Markers (or segment origins) in the file's own units and axes; hints in ``meta``."""
    p = Path(path)
    buf = read_bytes(p)
    layout = check_c3d(buf, str(p))
    c = call_isolated("coach_live.io.c3d", "parse_validated", (buf,), PARSE_TIMEOUT_S, f"cannot read '{p}'")
    params = c["parameters"]
    units = _value(params, "POINT", "UNITS", [])
    units = str(units[0]).strip() if len(units) else None
    yscreen = _value(params, "POINT", "Y_SCREEN", [])
    up_hint = str(yscreen[0]).strip().upper() if len(yscreen) else None
    meta = {"format": "c3d", "source": str(p), "file_units": units or None,
            "up_hint": up_hint if up_hint in ("+X", "+Y", "+Z", "-X", "-Y", "-Z") else None,
            "processor": layout.processor, "storage": "float" if layout.float_storage else "int16",
            "announced_frames": layout.announced_frames, "header_first_frame": c["first_frame"]}
    manufacturer = _value(params, "MANUFACTURER", "COMPANY", [])
    if len(manufacturer):
        meta["manufacturer"] = str(manufacturer[0]).strip()
    pts = c["points"]
    rot = c["rotations"]
    if pts.shape[1] == 0 and rot is not None and np.size(rot) > 0:
        return _rotations(p, c, meta)
    rate = _rate(params, "POINT", c["frame_rate"])
    labels = _labels(params, "POINT", pts.shape[1], "")
    if pts.shape[2] < layout.frames_in_file:
        raise FormatError(f"cannot read '{p}': C3D holds {pts.shape[2]} of the {layout.frames_in_file} "
                          "frames its header announces; the file is truncated")
    xyz = np.transpose(pts[:3], (2, 1, 0)).astype(np.float64)  # (T, M, 3)
    res = c["residuals"][0].T  # (T, M)
    valid = np.isfinite(xyz).all(axis=2) & (res >= 0) & ~(xyz == 0).all(axis=2)
    xyz[~valid] = np.nan
    check_rate(rate, str(p))
    first = meta["header_first_frame"]
    times = (first + np.arange(xyz.shape[0])) / rate
    meta["first_frame"] = first
    return MarkerData(labels, times, xyz, valid, rate, meta)


def _rate(params: dict, group: str, default: float) -> float:
    """``group:RATE`` (else ``default``) as a float; :func:`check_timing` refuses a bad one."""
    value = _value(params, group, "RATE", [default])
    try:
        return float(value[0]) if len(value) else float(default)
    except (TypeError, ValueError):
        return float("nan")


def _labels(params: dict, group: str, n: int, suffix: str) -> tuple[str, ...]:
    """``n`` labels from ``group:LABELS`` (suffix removed), unnamed ones as ``*<index>``."""
    labels = tuple(str(s).strip().removesuffix(suffix) for s in _value(params, group, "LABELS", []))[:n]
    return labels + tuple(f"*{i + 1}" for i in range(len(labels), n))


def _rotations(p: Path, c: dict, meta: dict) -> MarkerData:
    params = c["parameters"]
    rot = c["rotations"]  # (4, 4, N, T)
    rate = _rate(params, "ROTATION", 0.0) or _rate(params, "POINT", 0.0)
    labels = _labels(params, "ROTATION", rot.shape[2], "_4X4")
    xyz = np.transpose(rot[:3, 3], (2, 1, 0)).astype(np.float64)  # segment origins (T, N, 3)
    valid = np.isfinite(rot).all(axis=(0, 1)).T & np.isfinite(xyz).all(axis=2)
    xyz[~valid] = np.nan
    meta.update(kind="rotations", first_frame=0)
    meta["rotations"] = np.transpose(rot[:3, :3], (3, 2, 0, 1)).astype(np.float64)  # (T, N, 3, 3)
    check_rate(rate, str(p))
    return MarkerData(labels, np.arange(xyz.shape[0]) / rate, xyz, valid, rate, meta)
