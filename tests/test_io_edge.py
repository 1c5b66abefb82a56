"""Edge cases of the real files (README oracles), gap filling, and lossless CSV/npz round trips.

Most tests read bundled files (the package's CMU 02_05, the CMU dribble-and-shoot and the
kineticstoolkit trials); those pinning a test-only file of ``../shared`` (the Xsens MVN and
Optotrak exports, the sprinter, OpenCap DJ1) skip without it."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from _formats_util import markers, motion
from coach_live.io import load_markers, load_motion, save_motion
from coach_live.io.gaps import fill_gaps
from coach_live.io.rate import rate_from_times
from coach_live.markersets import load_markerset
from coach_live.paths import bundled_data_dir

CMU_02_05 = bundled_data_dir() / "cmu_02_05.c3d"      # byte-identical to shared optical/cmu/cmu_02_05.c3d


@functools.lru_cache(maxsize=None)
def _cmu_markers():
    return load_markers(CMU_02_05)


@functools.lru_cache(maxsize=None)
def _cmu_motion():
    return load_motion(CMU_02_05)


def _runs(invalid: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of each run of True in a 1-D mask."""
    edges = np.diff(np.concatenate([[0], invalid.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)))


@pytest.mark.parametrize("rel,proc,storage,missing", [
    ("kineticstoolkit/walkingOptiTrack.c3d", "dec", "int16", 2996),
    ("cmu/cmu_dribble_shoot_basketball.c3d", "dec", "int16", 0),
    ("formats/sample34_Xsens_Basketball.c3d", "intel", "int16", 0),   # test-only: skips without ../shared
])
def test_int16_storage(rel, proc, storage, missing):
    d = markers(rel)
    assert (d.meta["processor"], d.meta["storage"]) == (proc, storage)
    assert d.meta["gaps_filled"] + d.meta["gaps_left"] == missing


def test_dec_floats_decoded_right():
    """DEC floats decoded right: a person in metres, not garbage."""
    m = motion("cmu/cmu_dribble_shoot_basketball.c3d")
    travel = m.joint("pelvis")[-1] - m.joint("pelvis")[0]
    assert np.linalg.norm(travel[[0, 2]]) == pytest.approx(4.3, abs=0.4)  # README: ~4.3 m along +X


def test_nan_coded_gaps_are_invalid():
    d = markers("kineticstoolkit/racing_full.c3d", max_gap_s=0.0)
    assert int((~d.valid).sum()) == 6384
    probes = [d.labels.index(f"Probe{i}") for i in range(1, 7)]
    assert not d.valid[:, probes].any() and np.isnan(d.points[:, probes]).all()


def test_lying_header_frame_count():
    d = markers("formats/Optotrak.c3d")
    assert d.n_frames == 29 and d.meta["announced_frames"] == 1149


def test_subject_prefix_labels_match():
    d = _cmu_markers()
    assert all(s.startswith("CMU_subj_02:") for s in d.labels)
    assert _cmu_motion().meta["markerset"] == "cmu41"
    renamed = tuple("Subject:" + s.split(":")[1] for s in d.labels)
    c = load_markerset("cmu41").compile(renamed)
    pos, ok = c.apply(d.points, d.valid)
    ref = _cmu_motion()
    assert c.joints == ref.joints
    assert np.array_equal(pos[ok], ref.positions[ok])


def test_sprinter_trc_equals_c3d_after_axis_conversion():
    """README: row k of run0900cms.trc == C3D frame 833+k; TRC (X,Y,Z) = C3D (Y,Z,X); xNN = *NN."""
    trc = markers("sprinter-ja1/run0900cms.trc", max_gap_s=0.0)
    c3d = markers("sprinter-ja1/JA1Gait35.c3d", max_gap_s=0.0)
    assert c3d.meta["first_frame"] == 832  # 0-based: header frame 833
    names = [s.replace("x", "*", 1) if s.startswith("x") else s for s in trc.labels]
    idx = [c3d.labels.index(n) for n in names]
    a = trc.points
    b = c3d.points[1:, idx]
    ok = trc.valid & c3d.valid[1:, idx]
    assert ok.sum() == ok.size - 1  # the one unflagged all-zero C3D sample (RTOE, last frame) is invalid
    rtoe = c3d.labels.index("RTOE")
    assert not c3d.valid[-1, rtoe] and trc.valid[-1, trc.labels.index("RTOE")]
    assert np.max(np.abs(a[ok] - b[ok])) < 2e-9  # metres: <= 1e-6 mm in the files, plus rounding


def test_short_gaps_filled_long_gaps_left():
    t = np.arange(100) / 100.0
    pts = np.stack([np.sin(t), t ** 3, np.cos(2 * t)], axis=1)[:, None, :]
    valid = np.ones((100, 1), dtype=bool)
    valid[10:15] = False      # 5 frames: filled
    valid[40:70] = False      # 30 frames: left
    valid[:3] = False         # leading: nothing to interpolate from
    holey = np.where(valid[..., None], pts, np.nan)
    out, ok, filled = fill_gaps(holey, valid, max_frames=10)
    assert filled[10:15].all() and filled.sum() == 5
    assert not ok[40:70].any() and np.isnan(out[40:70]).all() and not ok[:3].any()
    assert np.max(np.abs(out[10:15] - pts[10:15])) < 1e-5  # cubic interpolation of a smooth path


def test_real_gaps_short_interior_filled_the_rest_left():
    """racing_full.c3d stores its gaps as NaN: of the raw gaps, exactly the interior runs of at
    most round(0.1 s x 70 Hz) = 7 frames are filled by default, every other sample stays invalid."""
    raw = markers("kineticstoolkit/racing_full.c3d", max_gap_s=0.0)
    d = markers("kineticstoolkit/racing_full.c3d")
    assert raw.meta["gaps_filled"] == 0 and raw.meta["gaps_left"] == int((~raw.valid).sum())
    expect = np.zeros_like(raw.valid)
    n = len(raw.times)
    for m in range(raw.valid.shape[1]):
        for a, b in _runs(~raw.valid[:, m]):
            if a > 0 and b < n and b - a <= 7:
                expect[a:b, m] = True
    assert 0 < expect.sum() < (~raw.valid).sum()                 # both kinds occur in this file
    assert d.meta["gaps_filled"] == int(expect.sum())
    assert d.meta["gaps_left"] == int((~raw.valid).sum() - expect.sum())
    assert np.array_equal(d.valid, raw.valid | expect)
    assert np.array_equal(d.points[raw.valid], raw.points[raw.valid])   # measured samples untouched
    assert np.isfinite(d.points[expect]).all()
    # a leading gap has nothing to interpolate from: CMU 02_05's only missing samples (README: 3,
    # one marker) are RSHN's first three frames, and they stay missing
    cmu = _cmu_markers()
    assert cmu.meta["gaps_filled"] == 0 and cmu.meta["gaps_left"] == 3
    assert np.flatnonzero(~cmu.valid.all(axis=0)).tolist() == [cmu.labels.index("CMU_subj_02:RSHN")]
    assert np.flatnonzero(~cmu.valid.all(axis=1)).tolist() == [0, 1, 2]


def test_opencap_gaps_filled_and_flagged():
    d = markers("opencap-subject4/DJ1.trc")
    assert d.meta["gaps_filled"] == 4 and d.meta["gaps_left"] == 0  # README: r_5meta x3, r_toe x1
    m = motion("opencap-subject4/DJ1.trc")
    assert m.meta["filled"].shape == m.valid.shape
    assert m.meta["filled"][:, m.joints.index("r_toe")].sum() == 1


def _assert_same(a, b):
    assert a.joints == b.joints and a.rate_hz == b.rate_hz
    assert np.array_equal(a.times, b.times) and np.array_equal(a.valid, b.valid)
    assert np.array_equal(a.positions, b.positions, equal_nan=True)


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_round_trip_lossless(tmp_path, suffix):
    m = motion("kineticstoolkit/sprintbasket.c3d")  # gaps, subset of joints, non-trivial floats
    out = tmp_path / f"m{suffix}"
    save_motion(m, out)
    back = load_motion(out)
    _assert_same(m, back)
    if suffix == ".npz":
        assert np.array_equal(back.meta["filled"], m.meta["filled"])
        assert back.meta["markerset"] == "ktk_sprintbasket"


def test_csv_written_by_another_tool(tmp_path):
    p = tmp_path / "other.csv"
    p.write_text("time,r_knee_x,r_knee_y,r_knee_z,head_x,head_y,head_z\n"
                 "0.0,0.1,0.5,0.0,0.0,1.7,0.0\n0.01,0.1,0.51,0.0,,,\n")
    m = load_motion(p)
    assert m.joints == ("head", "r_knee") and m.rate_hz == pytest.approx(100.0)
    assert m.valid.tolist() == [[True, True], [False, True]]
    assert m.joint("r_knee")[1].tolist() == [0.1, 0.51, 0.0]


def test_rotation_to_y_up_is_proper_for_every_axis():
    from coach_live.io.axes import rotation_to_y_up
    for axis in range(3):
        for sign in (1, -1):
            r = rotation_to_y_up(axis, sign)
            e = np.zeros(3)
            e[axis] = sign
            assert np.allclose(r @ e, [0, 1, 0]) and np.isclose(np.linalg.det(r), 1.0)
            assert np.allclose(r @ r.T, np.eye(3))


def test_up_given_overrides_detection():
    auto = _cmu_markers()
    forced = load_markers(CMU_02_05, up="-Z")
    assert forced.meta["up"] == "-Z" and forced.meta["up_source"] == "given"
    assert np.allclose(forced.points[..., 1], -auto.points[..., 1], equal_nan=True)


def test_spread_fallback_without_anatomy_or_hint(tmp_path):
    """A file with no marker set and no stated axis: the marker cloud's long axis is taken as up."""
    from coach_live.io.axes import detect_up_by_spread
    rng = np.random.default_rng(1)
    cloud = rng.normal(size=(50, 20, 3)) * [0.2, 0.1, 0.8]
    assert detect_up_by_spread(cloud) == (2, 1)


def test_register_reader_adds_a_format(tmp_path):
    from coach_live.io import READERS, register_reader
    from coach_live.model import Motion
    calls = []

    def reader(path, markerset=None, up=None):
        calls.append(path)
        return Motion(np.zeros(1), np.zeros((1, 1, 3)), np.ones((1, 1), bool), ("head",), 1.0)

    register_reader("h1test", reader)
    try:
        p = tmp_path / "x.h1test"
        p.write_text("")
        assert load_motion(p).joints == ("head",) and calls == [p]
    finally:
        READERS.pop(".h1test")


def test_rate_from_times_of_a_real_recording_with_dropped_frames():
    """A file without a stated rate gets 1 / the median step: a few dropped frames don't move it."""
    d = _cmu_markers()                                   # README: 120 Hz
    keep = np.ones(len(d.times), bool)
    keep[10:200:17] = False                              # 12 frames lost along the way
    assert rate_from_times(d.times[keep]) == pytest.approx(d.rate_hz, rel=1e-9)
    assert d.rate_hz == pytest.approx(120.0)
    assert rate_from_times(d.times[:1]) == 0.0 and rate_from_times(d.times[:1], default=120.0) == 120.0
    assert rate_from_times(d.times[::-1]) == 0.0         # times that do not increase: no rate
