"""``coach-live inspect`` and ``convert`` on real files, and every bad-input class: a one-line
message naming the problem, exit code 2, no traceback."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from conftest import shared_file
from coach_live.cli import main
from coach_live.io import load_motion


def _run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_inspect_json(capsys):
    path = shared_file("optical/cmu/cmu_02_05.c3d")
    code, out, err = _run(capsys, "inspect", str(path), "--json")
    assert code == 0, err
    info = json.loads(out)
    assert info["rate_hz"] == 120.0 and info["frames"] == 1854
    assert info["duration_s"] == pytest.approx(1853 / 120)
    assert info["markerset"] == "cmu41" and info["units"] == "mm" and info["up"] == "+Z"
    assert len(info["joints"]) == 21 and info["marker_gaps_left"] == 3
    for key in ("gaps_filled", "gaps_left"):
        assert isinstance(info[key], int)


def test_inspect_text_and_overrides(capsys):
    path = shared_file("optical/sprinter-ja1/JA1Gait35.c3d")
    code, out, _ = _run(capsys, "inspect", str(path), "--markerset", "sprinter", "--up", "Z")
    assert code == 0
    assert "324 frames at 250 Hz" in out and "marker set: sprinter" in out and "up: +Z (given)" in out


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_convert_round_trip(capsys, tmp_path, suffix):
    path = shared_file("optical/opencap-subject4/DJ1.trc")
    out_file = tmp_path / f"dj1{suffix}"
    code, out, err = _run(capsys, "convert", str(path), "-o", str(out_file))
    assert code == 0, err
    a, b = load_motion(path), load_motion(out_file)
    assert a.joints == b.joints and np.array_equal(a.positions, b.positions, equal_nan=True)
    assert np.array_equal(a.times, b.times)
    code, out, _ = _run(capsys, "inspect", str(out_file), "--json")
    assert code == 0 and json.loads(out)["frames"] == 269


def _bad_inputs(tmp_path):
    """(argv, text expected in the message) for each bad-input class."""
    trunc = tmp_path / "truncated.c3d"
    trunc.write_bytes(shared_file("optical/cmu/cmu_02_05.c3d").read_bytes()[:100_000])
    garbage = tmp_path / "garbage.c3d"
    garbage.write_bytes(bytes(range(256)) * 20)
    header_only = tmp_path / "cut.c3d"
    header_only.write_bytes(shared_file("optical/cmu/cmu_02_05.c3d").read_bytes()[:700])
    bad_trc = tmp_path / "bad.trc"
    text = shared_file("optical/opencap-subject4/DJ2.trc").read_text().splitlines()
    bad_trc.write_text("\n".join(text[:8] + ["1\t0.0\tabc"]) + "\n")
    unknown = tmp_path / "motion.foo"
    unknown.write_text("x")
    copy = tmp_path / "DJ1.trc"
    shutil.copy(shared_file("optical/opencap-subject4/DJ1.trc"), copy)
    return [
        (["inspect", str(unknown)], "unknown suffix '.foo'; use one of"),
        (["inspect", str(tmp_path / "missing.trc")], "no such file"),
        (["inspect", str(trunc)], "truncated"),
        (["inspect", str(header_only)], "truncated"),
        (["inspect", str(garbage)], "not a C3D file"),
        (["inspect", str(bad_trc)], "non-numeric"),
        (["inspect", str(copy), "--markerset", "cmu41"], "missing labels"),
        (["inspect", str(copy), "--markerset", "nosuchset"], "unknown marker set"),
        (["inspect", str(copy), "--up", "W"], "unknown up axis"),
        (["inspect", str(shared_file("optical/formats/sample16_golf.c3d"))], "no usable frames"),
        (["inspect", str(shared_file("optical/formats/Optotrak.c3d"))], "unnamed"),
        (["convert", str(copy), "-o", str(tmp_path / "out.xyz")], "unknown suffix '.xyz'"),
    ]


def test_bad_inputs_exit_2_with_one_line(capsys, tmp_path):
    for argv, text in _bad_inputs(tmp_path):
        code, out, err = _run(capsys, *argv)
        assert code == 2, (argv, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and text in lines[0] and "Traceback" not in err, (argv, err)
