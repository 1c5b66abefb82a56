"""Damaged, odd and hostile recording files: one-line FormatError at the reader and at the CLI.

Each case also runs ``coach-live inspect FILE`` in a subprocess, so a segfault or hang of the
old code fails the test instead of killing the test runner.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from coach_live.errors import FormatError
from coach_live.io.files import MAX_FILE_BYTES
from coach_live.io.joints_csv import read_csv
from coach_live.io.trc import read_trc
from coach_live.io.c3d import read_c3d

#: Generous guard against a hang (a FIFO read by old code); not a performance threshold.
HANG_GUARD_S = 120


def _python(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=HANG_GUARD_S, cwd=cwd)


def _inspect(path: Path) -> subprocess.CompletedProcess:
    return _python("-m", "coach_live", "inspect", str(path), cwd=path.parent)


def assert_cli_refuses(path: Path, words: str) -> None:
    """``inspect`` exits 2 with one line on stderr naming ``words``, and no traceback."""
    r = _inspect(path)
    assert r.returncode == 2, (r.returncode, r.stderr[-800:])
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr[-800:]
    assert words in lines[0], lines[0]


def _trc(rows: list[str], rate: str = "100", bom: bool = False) -> str:
    head = ["PathFileType\t4\t(X/Y/Z)\tx.trc", "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits",
            f"{rate}\t{rate}\t{len(rows)}\t1\tm", "Frame#\tTime\ta", "\t\tX1\tY1\tZ1"]
    return ("\ufeff" if bom else "") + "\n".join(head + rows) + "\n"


def _rows(times: list[str]) -> list[str]:
    return [f"{k + 1}\t{t}\t0.1\t{0.2 + k * 0.01}\t0.3" for k, t in enumerate(times)]


GOOD_TIMES = [str(k / 100) for k in range(5)]


def test_corrupt_c3d_parameter_byte_is_a_format_error_not_a_segfault(shared, tmp_path):
    """One byte of Optotrak.c3d's parameter section set to 0x80 made ezc3d segfault."""
    buf = bytearray(shared("optical/formats/Optotrak.c3d").read_bytes())
    assert (buf[0] - 1) * 512 < 2801 < (buf[0] - 1 + buf[(buf[0] - 1) * 512 + 2]) * 512  # parameter section
    buf[2801] = 0x80
    bad = tmp_path / "flipped.c3d"
    bad.write_bytes(bytes(buf))
    assert_cli_refuses(bad, "flipped.c3d")
    r = _python("-c", "import sys\nfrom coach_live.errors import FormatError\nfrom coach_live.io.c3d import read_c3d\n"
                f"try:\n    read_c3d({str(bad)!r})\nexcept FormatError:\n    sys.exit(3)", cwd=tmp_path)
    assert r.returncode == 3, (r.returncode, r.stderr[-800:])  # the reader raised FormatError and we survived


@pytest.mark.parametrize("rate", ["0", "-100", "nan"])
def test_trc_rate_not_positive_refused(tmp_path, rate):
    p = tmp_path / "rate.trc"
    p.write_text(_trc(_rows(GOOD_TIMES), rate=rate))
    with pytest.raises(FormatError, match="sample rate"):
        read_trc(p)
    assert_cli_refuses(p, "sample rate")


@pytest.mark.parametrize("times, words", [(GOOD_TIMES[::-1], "does not increase at frame 2"),
                                          (["0", "0.01", "0.01", "0.03"], "does not increase at frame 3"),
                                          (["", "", "", ""], "every time is missing")])
def test_trc_bad_time_column_refused(tmp_path, times, words):
    p = tmp_path / "times.trc"
    p.write_text(_trc(_rows(times)))
    with pytest.raises(FormatError, match=words):
        read_trc(p)
    assert_cli_refuses(p, words)


@pytest.mark.parametrize("rate_line, times, words", [
    ("# rate_hz=0", GOOD_TIMES, "sample rate"), ("# rate_hz=-1", GOOD_TIMES, "sample rate"),
    ("", GOOD_TIMES[::-1], "does not increase"), ("", ["0", "0", "0.02"], "does not increase"),
    ("", ["nan", "nan", "nan"], "every time is missing")])
def test_csv_bad_rate_or_times_refused(tmp_path, rate_line, times, words):
    p = tmp_path / "j.csv"
    rows = [f"{t},0.1,{0.9 + k * 0.01},0.2" for k, t in enumerate(times)]
    p.write_text("\n".join([rate_line, "time,pelvis_x,pelvis_y,pelvis_z"] + rows) + "\n")
    with pytest.raises(FormatError, match=words):
        read_csv(p)
    assert_cli_refuses(p, words)


def test_trc_with_byte_order_mark_accepted(tmp_path):
    p = tmp_path / "bom.trc"
    p.write_text(_trc(_rows(GOOD_TIMES), bom=True), encoding="utf-8")
    d = read_trc(p)
    assert d.labels == ("a",) and d.rate_hz == 100 and np.allclose(d.times, [0, 0.01, 0.02, 0.03, 0.04])


def test_fifo_refused_without_blocking(tmp_path):
    fifo = tmp_path / "pipe.trc"
    os.mkfifo(fifo)
    assert_cli_refuses(fifo, "FIFO")
    with pytest.raises(FormatError, match="not a regular file"):
        read_c3d(fifo.rename(tmp_path / "pipe.c3d"))


def test_device_and_directory_refused(tmp_path):
    with pytest.raises(FormatError, match="not a regular file"):
        read_trc(Path("/dev/null"))
    folder = tmp_path / "folder.csv"
    folder.mkdir()
    with pytest.raises(FormatError, match="directory"):
        read_csv(folder)


@pytest.mark.parametrize("suffix", [".trc", ".c3d", ".csv"])
def test_oversized_file_refused_before_reading(tmp_path, suffix):
    big = tmp_path / f"big{suffix}"
    with open(big, "wb") as fh:
        fh.truncate(MAX_FILE_BYTES + 1)  # sparse: no disk space used
    with pytest.raises(FormatError, match="MB a recording may have"):
        {".trc": read_trc, ".c3d": read_c3d, ".csv": read_csv}[suffix](big)
    assert_cli_refuses(big, "MB a recording may have")
