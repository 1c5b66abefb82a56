"""Stored experts: build from a real recording, save/load round trip, versions, names, resolution.

On bundled recordings: the CMU basketball dribble-and-shoot (494 frames at 120 Hz) as the expert,
the package's CMU 02_05 (1854 frames) as "any recording"."""

from __future__ import annotations

import numpy as np
import pytest

from coach_live.engine import expert as ex
from coach_live.engine.expert import EXPERT_VERSION, Expert, resolve_expert
from coach_live.errors import ExpertError


@pytest.fixture(scope="module")
def rec():
    from conftest import shared_file
    from coach_live.io import load_motion

    return load_motion(shared_file("optical/cmu/cmu_dribble_shoot_basketball.c3d"))


def test_build_holds_the_canonical_form_and_profile(rec):
    e = Expert.build(rec, "dribble")
    assert e.rate_hz == rec.rate_hz and e.joints == rec.joints and e.n_frames == rec.n_frames
    assert e.positions.shape == (rec.n_frames, len(rec.joints), 3)
    assert np.isfinite(e.positions).all()
    # normalised onto itself (median bone lengths, placement "once"), then smoothed: it stays close
    # to where the recording put it (joint-centre bone lengths jitter by centimetres)
    assert np.abs(e.positions - rec.positions).max() < 0.1
    assert e.velocity.shape == e.positions.shape
    assert np.abs(e.velocity).max() > 1.0
    assert len(e.profile) > 0 and 0 <= e.lead_in < e.rate_hz          # under a second


def test_save_load_round_trip(rec, tmp_path):
    # cut between frames (0.204 s = frame 24.48, 2.004 s = frame 240.48 at 120 Hz): frames 25..240
    e = Expert.build(rec, "dribble", start=0.204, stop=2.004)
    assert e.n_frames == 216
    p = e.save(tmp_path / "x" / "dribble.npz")
    back = Expert.load(p)
    assert back.name == "dribble" and back.joints == e.joints and back.lead_in == e.lead_in
    assert np.array_equal(back.positions, e.positions) and np.array_equal(back.velocity, e.velocity)
    assert np.array_equal(back.reference.lengths, e.reference.lengths)
    assert set(back.profile) == set(e.profile)
    for k in e.profile:
        assert np.array_equal(back.profile[k], e.profile[k])
    assert back.meta["from_s"] == 0.204 and back.describe()["frames"] == 216
    assert back.describe()["profile_signals"] == 3 * len(back.joints)   # x, y, z of every joint


def test_bad_files_are_clear_errors(rec, tmp_path):
    with pytest.raises(ExpertError, match="does not exist"):
        Expert.load(tmp_path / "missing.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file at all")
    with pytest.raises(ExpertError, match="corrupt"):
        Expert.load(junk)
    with pytest.raises(ExpertError, match="corrupt"):
        resolve_expert(junk)
    torn = tmp_path / "torn.npz"
    torn.write_bytes(b"PK\x03\x04" + b"truncated zip" * 3)       # a zip cut short: BadZipFile
    for read in (Expert.load, resolve_expert):
        with pytest.raises(ExpertError, match="corrupt"):
            read(torn)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(ExpertError, match="not a coach_live expert"):
        Expert.load(other)
    e = Expert.build(rec, "dribble")
    p = e.save(tmp_path / "v.npz")
    with np.load(p) as z:
        data = {k: z[k] for k in z.files}
    data["expert_version"] = np.array(EXPERT_VERSION + 1)
    np.savez(p, **data)
    with pytest.raises(ExpertError, match="version"):
        Expert.load(p)
    with pytest.raises(ExpertError, match="frames"):
        Expert.build(rec, "short", start=1.0, stop=1.02)


def test_store_list_resolve_remove(rec, tmp_path):
    from coach_live.paths import bundled_data_dir

    e = Expert.build(rec, "dribble")
    ex.store(e)
    assert ex.list_experts() == ["dribble"]
    with pytest.raises(ExpertError, match="already exists"):
        ex.store(e)
    assert resolve_expert("dribble").n_frames == e.n_frames
    assert resolve_expert(str(ex.stored_path("dribble"))).name == "dribble"
    built = resolve_expert(bundled_data_dir() / "cmu_02_05.c3d")               # any recording
    assert built.name == "cmu_02_05" and built.n_frames == 1854
    with pytest.raises(ExpertError, match="no stored expert named 'nope'"):
        resolve_expert("nope")
    with pytest.raises(ExpertError, match="invalid expert name"):
        ex.check_name("../evil")
    ex.remove("dribble")
    assert ex.list_experts() == []
    with pytest.raises(ExpertError, match="no stored expert"):
        ex.remove("dribble")


def test_gaps_in_the_expert_are_bridged(rec):
    from dataclasses import replace

    pos, valid = rec.positions.copy(), rec.valid.copy()
    wr = rec.joints.index("r_wrist")
    pos[100:110, wr] = np.nan
    valid[100:110, wr] = False
    e = Expert.build(replace(rec, positions=pos, valid=valid), "gappy")
    assert np.isfinite(e.positions).all() and np.isfinite(e.velocity).all()
    assert not e.motion.valid[101:109, wr].any() and e.motion.valid[:98, wr].all()
    full = Expert.build(rec, "full")
    assert np.abs(e.positions[100:110, wr] - full.positions[100:110, wr]).max() < 0.1
