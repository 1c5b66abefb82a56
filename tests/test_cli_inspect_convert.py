"""``coach-live inspect`` and ``convert`` on real files, and every bad-input class: a one-line
message naming the problem, exit code 2, no traceback.

On bundled files (the package's CMU 02_05, the CMU dribble-and-shoot); the two bad inputs that
only test-only files of ``../shared`` provide (all data invalid, unnamed labels) skip without it."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from conftest import shared_file
from coach_live.cli import main
from coach_live.io import load_motion
from coach_live.paths import bundled_data_dir

CMU_02_05 = bundled_data_dir() / "cmu_02_05.c3d"      # byte-identical to shared optical/cmu/cmu_02_05.c3d
DRIBBLE = "optical/cmu/cmu_dribble_shoot_basketball.c3d"


def _run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_inspect_json(capsys):
    code, out, err = _run(capsys, "inspect", str(CMU_02_05), "--json")
    assert code == 0, err
    info = json.loads(out)
    assert info["rate_hz"] == 120.0 and info["frames"] == 1854
    assert info["duration_s"] == pytest.approx(1853 / 120)
    assert info["markerset"] == "cmu41" and info["units"] == "mm" and info["up"] == "+Z"
    assert len(info["joints"]) == 21 and info["marker_gaps_left"] == 3
    for key in ("gaps_filled", "gaps_left"):
        assert isinstance(info[key], int)


def test_inspect_text_and_overrides(capsys):
    path = shared_file(DRIBBLE)
    code, out, _ = _run(capsys, "inspect", str(path), "--markerset", "cmu41", "--up", "Z")
    assert code == 0
    assert "494 frames at 120 Hz" in out and "marker set: cmu41" in out and "up: +Z (given)" in out


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_convert_round_trip(capsys, tmp_path, suffix):
    path = shared_file(DRIBBLE)
    out_file = tmp_path / f"dribble{suffix}"
    code, out, err = _run(capsys, "convert", str(path), "-o", str(out_file))
    assert code == 0, err
    a, b = load_motion(path), load_motion(out_file)
    assert a.joints == b.joints and np.array_equal(a.positions, b.positions, equal_nan=True)
    assert np.array_equal(a.times, b.times)
    code, out, _ = _run(capsys, "inspect", str(out_file), "--json")
    assert code == 0 and json.loads(out)["frames"] == 494


def _bad_inputs(tmp_path):
    """(argv, text expected in the message) for each bad-input class."""
    trunc = tmp_path / "truncated.c3d"
    trunc.write_bytes(CMU_02_05.read_bytes()[:100_000])
    garbage = tmp_path / "garbage.c3d"
    garbage.write_bytes(bytes(range(256)) * 20)
    header_only = tmp_path / "cut.c3d"
    header_only.write_bytes(CMU_02_05.read_bytes()[:700])
    bad_trc = tmp_path / "bad.trc"                       # an OpenSim TRC: two good rows, then a bad one
    bad_trc.write_text("PathFileType\t4\t(X/Y/Z)\tbad.trc\n"
                       "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\t"
                       "OrigDataStartFrame\tOrigNumFrames\n100\t100\t3\t2\tm\t100\t0\t3\n"
                       "Frame#\tTime\tA\t\t\tB\t\t\n\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n\n"
                       "1\t0\t0\t1\t0\t0\t1.5\t0\n2\t0.01\t0\t1\t0\t0\t1.5\t0\n3\t0.02\tabc\n")
    unknown = tmp_path / "motion.foo"
    unknown.write_text("x")
    copy = tmp_path / "dribble.c3d"
    shutil.copy(shared_file(DRIBBLE), copy)
    return [
        (["inspect", str(unknown)], "unknown suffix '.foo'; use one of"),
        (["inspect", str(tmp_path / "missing.trc")], "no such file"),
        (["inspect", str(trunc)], "truncated"),
        (["inspect", str(header_only)], "truncated"),
        (["inspect", str(garbage)], "not a C3D file"),
        (["inspect", str(bad_trc)], "non-numeric"),
        (["inspect", str(copy), "--markerset", "opencap"], "missing labels"),
        (["inspect", str(copy), "--markerset", "nosuchset"], "unknown marker set"),
        (["inspect", str(copy), "--up", "W"], "unknown up axis"),
        (["convert", str(copy), "-o", str(tmp_path / "out.xyz")], "unknown suffix '.xyz'"),
    ]


def _shared_bad_inputs():
    """Bad inputs only test-only corpus files provide (skips without ``../shared``)."""
    return [
        (["inspect", str(shared_file("optical/formats/sample16_golf.c3d"))], "no usable frames"),
        (["inspect", str(shared_file("optical/formats/Optotrak.c3d"))], "unnamed"),
    ]


@pytest.mark.parametrize("inputs", ["bundled", "shared"])
def test_bad_inputs_exit_2_with_one_line(capsys, tmp_path, inputs):
    for argv, text in _bad_inputs(tmp_path) if inputs == "bundled" else _shared_bad_inputs():
        code, out, err = _run(capsys, *argv)
        assert code == 2, (argv, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and text in lines[0] and "Traceback" not in err, (argv, err)
