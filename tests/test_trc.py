"""TRC data rows: hand-written files with the values they must give, on both of the reader's paths
(numpy's parser for a well-formed block, the row-by-row pass for anything else), and the two paths
agreeing on mutated real files."""

from __future__ import annotations

import random

import numpy as np
import pytest

from coach_live.errors import FormatError
from coach_live.io import trc
from coach_live.io.trc import read_trc

NAN = np.nan
HEAD = ["PathFileType\t4\t(X/Y/Z)\tx.trc", "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits",
        "50\t50\t3\t2\tmm", "Frame#\tTime\tknee\t\t\tankle", "\t\tX1\tY1\tZ1\tX2\tY2\tZ2"]


def _write(tmp_path, rows: list[str]):
    p = tmp_path / "t.trc"
    p.write_text("\n".join(HEAD + rows) + "\n", encoding="utf-8")
    return p


# (rows as written, the points they must give (frames, 2 markers, 3), which path reads them)
CASES = {
    "plain": (["1\t0\t1\t2\t3\t4\t5\t6", "2\t0.02\t1.5\t2.5\t3.5\t-4\t-5e-1\t6e2", "3\t0.04\t0\t0\t0\t7\t8\t9"],
              [[[1, 2, 3], [4, 5, 6]], [[1.5, 2.5, 3.5], [-4, -0.5, 600]], [[0, 0, 0], [7, 8, 9]]], "numpy"),
    "empty cells and an extra column": (
        ["1\t0\t\t\t\t4\t5\t6", "2\t0.02\t1\t2\t3\t\t\t", "3\t0.04\t1\t\t3\t7\t8\t9\textra"],
        [[[NAN] * 3, [4, 5, 6]], [[1, 2, 3], [NAN] * 3], [[NAN] * 3, [7, 8, 9]]], "numpy"),
    "a short row, a blank line and a '#' frame number": (
        ["1\t0\t1\t2\t3", "", "#\t0.02\t1\t2\t3\t4\t5\t6", "3\t0.04\t1\t2\t3\t4\t5\t6"],
        [[[1, 2, 3], [NAN] * 3], [[1, 2, 3], [4, 5, 6]], [[1, 2, 3], [4, 5, 6]]], "rows"),
    "a whitespace cell": (
        ["1\t0\t1\t2\t3\t4\t5\t6", "2\t0.02\t1\t \t3\t4\t5\t6", "3\t0.04\t1\t2\t3\t4\t5\t6"],
        [[[1, 2, 3], [4, 5, 6]], [[NAN] * 3, [4, 5, 6]], [[1, 2, 3], [4, 5, 6]]], "rows"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_rows_give_the_hand_written_points(tmp_path, monkeypatch, case):
    rows, expected, path = CASES[case]
    by_line = []
    monkeypatch.setattr(trc, "_rows_by_line", lambda *a: by_line.append(1) or ROWS_BY_LINE(*a))
    d = read_trc(_write(tmp_path, rows))
    assert d.labels == ("knee", "ankle") and d.rate_hz == 50.0 and d.meta["file_units"] == "mm"
    np.testing.assert_array_equal(d.times, [0, 0.02, 0.04])
    np.testing.assert_array_equal(d.points, np.array(expected, dtype=float))
    np.testing.assert_array_equal(d.valid, np.isfinite(np.array(expected, dtype=float)).all(axis=2))
    assert bool(by_line) == (path == "rows")


ROWS_BY_LINE = trc._rows_by_line


@pytest.mark.parametrize("bad, line", [("1\t0.02\t1\tx\t3\t4\t5\t6", 7), ("1\t0.02\t1\t\u0661,5\t3\t4\t5\t6", 7),
                                       ("no-tab-here", 7)])
def test_a_bad_row_is_named_by_line(tmp_path, bad, line):
    p = _write(tmp_path, ["1\t0\t1\t2\t3\t4\t5\t6", bad, "3\t0.04\t1\t2\t3\t4\t5\t6"])
    with pytest.raises(FormatError, match=f"line {line} "):
        read_trc(p)


def test_python_only_numbers_still_read(tmp_path):
    """A cell numpy's parser refuses but Python's float reads (an Arabic-Indic digit) is read
    row by row, as before the fast path."""
    d = read_trc(_write(tmp_path, ["1\t0\t\u0661\t2\t3\t4\t5\t6", "2\t0.02\t1\t2\t3\t4\t5\t6", "3\t0.04\t1\t2\t3\t4\t5\t6"]))
    assert d.points[0, 0, 0] == 1.0


def test_both_paths_agree_on_mutated_real_files(shared, tmp_path):
    """On mutated TRCs of the shared corpus, wherever numpy's parser accepts the rows it gives
    exactly what the row-by-row pass gives."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).parent))
    from _fuzz_util import mutate_text

    source = shared("optical/hamner-subject04/run500.trc")
    width = 1 + 3 * len(read_trc(source).labels)
    text, rng, p, compared = source.read_text(encoding="utf-8"), random.Random(7), tmp_path / "m.trc", 0
    for _ in range(150):
        _, mutated = mutate_text(text, rng)
        lines = mutated.splitlines()
        parsed = trc._rows_parsed(lines, width)
        if parsed is None:
            continue
        np.testing.assert_array_equal(parsed, ROWS_BY_LINE(lines, width, p))
        compared += 1
    assert compared > 50


def test_a_huge_coordinate_next_to_a_gap_leaves_the_gap_unfilled(tmp_path):
    """The 100,000-input fuzz found it: a cell of 1e308 beside a short gap made the gap filler's
    spline raise (its slopes overflow); the gap now stays a missing sample and the file reads."""
    from coach_live.io.gaps import fill_gaps

    rows = [f"{k + 1}\t{k / 50}\t{1e308 if k == 1 else 0.001 * k}\t0\t0\t0.1\t0.2\t0.3" for k in range(6)]
    rows[3] = "4\t0.06\t\t\t\t0.1\t0.2\t0.3"                     # a one-frame gap of the knee
    d = read_trc(_write(tmp_path, rows))
    pts, ok, filled = fill_gaps(d.points, d.valid, max_frames=5)
    assert not ok[3, 0] and not filled.any() and ok[:, 1].all()
    np.testing.assert_array_equal(pts[[0, 2, 4, 5], 0, 0], [0.0, 0.002, 0.004, 0.005])
