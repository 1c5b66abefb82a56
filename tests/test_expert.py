"""Stored experts: build from a real recording, save/load round trip, versions, names, resolution."""

from __future__ import annotations

import numpy as np
import pytest

from coach_live.engine import expert as ex
from coach_live.engine.expert import EXPERT_VERSION, Expert, resolve_expert
from coach_live.errors import ExpertError


@pytest.fixture(scope="module")
def dj1():
    from conftest import shared_file
    from coach_live.io import load_motion

    return load_motion(shared_file("optical/opencap-subject4/DJ1.trc"))


def test_build_holds_the_canonical_form_and_profile(dj1):
    e = Expert.build(dj1, "dj1")
    assert e.rate_hz == dj1.rate_hz and e.joints == dj1.joints and e.n_frames == dj1.n_frames
    assert e.positions.shape == (dj1.n_frames, len(dj1.joints), 3)
    assert np.isfinite(e.positions).all()
    # normalised onto itself (median bone lengths, placement "once"), then smoothed: it stays close
    # to where the recording put it (joint-centre bone lengths jitter by centimetres)
    assert np.abs(e.positions - dj1.positions).max() < 0.1
    assert e.velocity.shape == e.positions.shape
    assert np.abs(e.velocity).max() > 1.0
    assert len(e.profile) > 0 and 0 <= e.lead_in < 100


def test_save_load_round_trip(dj1, tmp_path):
    e = Expert.build(dj1, "dj1", start=0.2, stop=2.0)
    assert e.n_frames == 181
    p = e.save(tmp_path / "x" / "dj1.npz")
    back = Expert.load(p)
    assert back.name == "dj1" and back.joints == e.joints and back.lead_in == e.lead_in
    assert np.array_equal(back.positions, e.positions) and np.array_equal(back.velocity, e.velocity)
    assert np.array_equal(back.reference.lengths, e.reference.lengths)
    assert set(back.profile) == set(e.profile)
    for k in e.profile:
        assert np.array_equal(back.profile[k], e.profile[k])
    assert back.meta["from_s"] == 0.2 and back.describe()["frames"] == 181
    assert back.describe()["profile_signals"] == 3 * len(back.joints)   # x, y, z of every joint


def test_bad_files_are_clear_errors(dj1, tmp_path):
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
    e = Expert.build(dj1, "dj1")
    p = e.save(tmp_path / "v.npz")
    with np.load(p) as z:
        data = {k: z[k] for k in z.files}
    data["expert_version"] = np.array(EXPERT_VERSION + 1)
    np.savez(p, **data)
    with pytest.raises(ExpertError, match="version"):
        Expert.load(p)
    with pytest.raises(ExpertError, match="frames"):
        Expert.build(dj1, "short", start=1.0, stop=1.02)


def test_store_list_resolve_remove(dj1, tmp_path):
    from conftest import shared_file

    e = Expert.build(dj1, "dj1")
    ex.store(e)
    assert ex.list_experts() == ["dj1"]
    with pytest.raises(ExpertError, match="already exists"):
        ex.store(e)
    assert resolve_expert("dj1").n_frames == e.n_frames
    assert resolve_expert(str(ex.stored_path("dj1"))).name == "dj1"
    built = resolve_expert(shared_file("optical/opencap-subject4/DJ2.trc"))      # any recording
    assert built.name == "DJ2" and built.n_frames == 271
    with pytest.raises(ExpertError, match="no stored expert named 'nope'"):
        resolve_expert("nope")
    with pytest.raises(ExpertError, match="invalid expert name"):
        ex.check_name("../evil")
    ex.remove("dj1")
    assert ex.list_experts() == []
    with pytest.raises(ExpertError, match="no stored expert"):
        ex.remove("dj1")


def test_gaps_in_the_expert_are_bridged(dj1):
    from dataclasses import replace

    pos, valid = dj1.positions.copy(), dj1.valid.copy()
    wr = dj1.joints.index("r_wrist")
    pos[100:110, wr] = np.nan
    valid[100:110, wr] = False
    e = Expert.build(replace(dj1, positions=pos, valid=valid), "gappy")
    assert np.isfinite(e.positions).all() and np.isfinite(e.velocity).all()
    assert not e.motion.valid[101:109, wr].any() and e.motion.valid[:98, wr].all()
    full = Expert.build(dj1, "full")
    assert np.abs(e.positions[100:110, wr] - full.positions[100:110, wr]).max() < 0.1
