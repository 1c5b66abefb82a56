"""OpenSim TRC marker files (tab-separated text): labels, rate, units, and marker rows.

Layout: ``PathFileType`` line; a line of header keys and one of their values (``DataRate``,
``Units``...); a ``Frame#  Time  <label>  <blank>  <blank> ...`` line; an ``X1 Y1 Z1 ...`` line;
then one row per frame.  An empty cell is a missing sample.  ``NumFrames`` is not trusted: the
rows are counted.  OpenSim files are Y up by convention, which is the reader's up hint.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..errors import FormatError
from .files import read_text
from .markers import MarkerData
from .rate import check_timing


def read_trc(path: str | Path) -> MarkerData:
    """Markers in the file's own units and axes (``meta['file_units']``, ``meta['up_hint']``)."""
    p = Path(path)
    lines = read_text(p, errors="replace").splitlines()  # a UTF-8 byte-order mark is dropped
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise FormatError(f"cannot read '{p}': not a TRC file (first line must start with 'PathFileType')")
    keys = lines[1].split("\t")
    vals = lines[2].split("\t")
    header = {k.strip(): v.strip() for k, v in zip(keys, vals)}
    try:
        rate = float(header.get("DataRate", header.get("CameraRate", "")))
    except ValueError:
        raise FormatError(f"cannot read '{p}': TRC header has no numeric DataRate") from None
    cols = lines[3].split("\t")
    labels = [c.strip() for c in cols[2::3]]
    while labels and not labels[-1]:
        labels.pop()
    if not labels or any(not s for s in labels):
        raise FormatError(f"cannot read '{p}': TRC marker-name line (line 4) is malformed")
    m = len(labels)
    data = _rows(lines, m, p)
    times = data[:, 0]
    check_timing(times, rate, str(p))
    points = data[:, 1:].reshape(len(data), m, 3)
    valid = np.isfinite(points).all(axis=2)
    points[~valid] = np.nan
    meta = {"format": "trc", "source": str(p), "file_units": header.get("Units") or None,
            "up_hint": "+Y", "header_frames": header.get("NumFrames")}
    return MarkerData(tuple(labels), times, points, valid, rate, meta)


def _rows(lines: list[str], m: int, p: Path) -> np.ndarray:
    """The data rows from line 6 on as ``(frames, 1 + 3m)`` floats: time, then X Y Z per marker.

    Blank lines are skipped; an empty cell is a missing sample (NaN).  A well-formed block is
    read by numpy's C parser (:func:`_rows_parsed`, about five times faster); anything else goes
    row by row (:func:`_rows_by_line`), which pads short rows and names a bad line.
    """
    data = _rows_parsed(lines, 1 + 3 * m)
    return data if data is not None else _rows_by_line(lines, 1 + 3 * m, p)


def _rows_parsed(lines: list[str], width: int) -> np.ndarray | None:
    """Every non-blank row's ``width`` cells after the frame number, in one numpy call; None when
    a row is short or a cell is neither a number nor empty (whitespace counts as neither)."""
    body = [line for line in lines[5:] if line.strip()]
    if not body:
        return None
    text = "\n".join(body).replace("\t\t", "\tnan\t").replace("\t\t", "\tnan\t")
    text = text.replace("\t\n", "\tnan\n") + ("nan" if text.endswith("\t") else "")
    try:
        return np.loadtxt(io.StringIO(text), dtype=np.float64, delimiter="\t", comments=None,
                          usecols=range(1, 1 + width), ndmin=2)
    except ValueError:
        return None


def _rows_by_line(lines: list[str], width: int, p: Path) -> np.ndarray:
    """:func:`_rows` one line at a time: short rows padded with missing cells, long rows cut, and
    the first line that holds no time column or a non-numeric value named in the error."""
    rows = []
    for lineno, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        cells = line.split("\t")
        if len(cells) < 2:
            raise FormatError(f"cannot read '{p}': line {lineno} has no time column; the file is corrupt")
        cells = cells[1:1 + width]
        cells += [""] * (width - len(cells))
        try:
            rows.append([float(c) if c.strip() else np.nan for c in cells])
        except ValueError:
            raise FormatError(f"cannot read '{p}': line {lineno} holds a non-numeric value; "
                              "the file is corrupt") from None
    if not rows:
        raise FormatError(f"cannot read '{p}': the TRC file has no data rows")
    return np.array(rows, dtype=np.float64)
