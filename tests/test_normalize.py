"""Normalisation: retarget onto the expert's bone lengths, yaw + root placement, stream == whole motion.

Every test runs on a bundled recording (the CMU basketball dribble-and-shoot, retargeted onto the
proportions of the package's CMU 02_05 subject); the tests marked ``BOTH`` run again on the shared
OpenCap drop jump DJ1 (retargeted onto the Hamner runner), which skips when ``../shared`` is absent."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from coach_live.model import Motion, Skeleton
from coach_live.normalize import (Calibration, ExpertReference, Normalizer, bone_lengths, expert_reference,
                                  leg_chains, leg_length, normalize_motion, normalize_one, retarget, yaw_matrix)
from coach_live.paths import bundled_data_dir
from conftest import shared_file

#: recording → the recording of another person whose proportions it is retargeted onto
BODIES = {
    "cmu-dribble": ("optical/cmu/cmu_dribble_shoot_basketball.c3d", "package:cmu_02_05.c3d"),
    "opencap-dj1": ("optical/opencap-subject4/DJ1.trc", "optical/hamner-subject04/run200.trc"),
}


def _load(rel: str) -> Motion:
    from coach_live.io import load_motion
    if rel.startswith("package:"):
        return load_motion(bundled_data_dir() / rel.removeprefix("package:"))
    return load_motion(shared_file(rel))


def _disguise(m: Motion, rng, yaw: float, shift) -> tuple[Motion, np.ndarray]:
    """``m`` with every bone scaled by a factor in 0.8–1.2 (root outward), yawed and moved."""
    parents = Skeleton(m.joints).parent_indices()
    f = rng.uniform(0.8, 1.2, len(parents))
    out = m.positions.copy()
    for c, p in enumerate(parents):
        if p >= 0:
            out[:, c] = out[:, p] + f[c] * (m.positions[:, c] - m.positions[:, p])
    out = out @ yaw_matrix(yaw).T + np.asarray(shift)
    return replace(m, positions=out, meta={}), f


def _stream(norm: Normalizer, m: Motion) -> list:
    out = []
    for fr in m.frames():
        out += norm.update(fr)
    return out + norm.finish()


#: run a test on every recording of BODIES, not only the bundled one
BOTH = pytest.mark.parametrize("body", list(BODIES), indirect=True)


@pytest.fixture(scope="module")
def body(request) -> str:
    return getattr(request, "param", "cmu-dribble")


@pytest.fixture(scope="module")
def rec(body) -> Motion:
    """The recording under test."""
    return _load(BODIES[body][0])


@pytest.fixture(scope="module")
def other(body) -> Motion:
    """Another person's recording of the same joints: a second set of proportions."""
    return _load(BODIES[body][1])


@BOTH
def test_expert_comes_back_exactly_whole_and_streamed(rec):
    canon = normalize_motion(rec, rec)
    lengths = bone_lengths(canon.positions, canon.valid, Skeleton(canon.joints).parent_indices())
    assert np.nanmax(np.abs(lengths - np.nanmedian(lengths, axis=0))) < 1e-12   # constant bones
    rng = np.random.default_rng(0)
    learner, _ = _disguise(canon, rng, np.radians(37.0), [1.5, 0.3, -2.0])
    assert np.abs(learner.positions - canon.positions).max() > 0.3
    back = normalize_motion(learner, rec)
    assert back.joints == canon.joints
    assert np.abs(back.positions - canon.positions).max() < 1e-9
    norm = Normalizer(expert_reference(canon, canon.joints))
    frames = _stream(norm, learner)
    assert len(frames) == canon.n_frames
    got = np.array([f.positions for f in frames])
    assert np.abs(got - canon.positions).max() < 1e-9
    assert np.abs(got - back.positions).max() <= 1e-12
    assert abs(np.degrees(np.arctan2(norm.calibration.rotation[0, 2], norm.calibration.rotation[0, 0])) + 37.0) < 1e-9


def test_expert_against_itself_is_identity(rec):
    canon = normalize_motion(rec, rec)
    again = normalize_motion(canon, canon)
    assert np.abs(again.positions - canon.positions).max() < 1e-12
    cal = again.meta["normalized"]
    assert np.allclose(cal["rotation"], np.eye(3), atol=1e-12) and np.allclose(cal["translation"], 0, atol=1e-12)


def test_per_frame_placement_matches_expert_treated_alike(rec):
    canon = normalize_motion(rec, rec)
    learner, _ = _disguise(canon, np.random.default_rng(1), -1.1, [0.2, -0.1, 3.0])
    expert_pf = normalize_motion(canon, canon, placement="per_frame")
    learner_pf = normalize_motion(learner, canon, placement="per_frame")
    assert np.abs(learner_pf.positions - expert_pf.positions).max() < 1e-9
    root = canon.joints.index("chest")
    assert np.ptp(learner_pf.positions[:, root], axis=0).max() < 1e-12        # root pinned every frame


def test_once_placement_keeps_whole_body_path(rec):
    """Fitted once, a learner who moves 10 cm lower (jumps lower, say) still shows it (per-frame centring hides it)."""
    canon = normalize_motion(rec, rec)
    lower = canon.positions.copy()
    late = canon.times > canon.times[0] + 1.0
    lower[late] -= [0.0, 0.10, 0.0]
    learner = replace(canon, positions=lower)
    once = normalize_motion(learner, canon)
    assert np.allclose(once.positions[late] - canon.positions[late], [0.0, -0.10, 0.0], atol=1e-9)
    pf = normalize_motion(learner, canon, placement="per_frame")
    ref = normalize_motion(canon, canon, placement="per_frame")
    assert np.abs(pf.positions - ref.positions).max() < 1e-9


@BOTH
def test_onto_other_proportions_keeps_segment_directions(rec, other):
    joints = Skeleton(rec.joints).intersection(Skeleton(other.joints)).joints
    assert len(joints) >= 15
    src = rec.select(joints)
    out = normalize_motion(src, other, placement="none")
    parents = Skeleton(joints).parent_indices()
    ref = expert_reference(other, joints)
    for b, (c, p) in enumerate((c, p) for c, p in enumerate(parents) if p >= 0):
        d_in = src.positions[:, c] - src.positions[:, p]
        d_out = out.positions[:, c] - out.positions[:, p]
        u_in = d_in / np.linalg.norm(d_in, axis=1, keepdims=True)
        u_out = d_out / np.linalg.norm(d_out, axis=1, keepdims=True)
        assert np.abs(u_in - u_out).max() < 1e-9, joints[c]
        assert np.abs(np.linalg.norm(d_out, axis=1) - ref.lengths[b]).max() < 1e-9
    # with the placement fitted, directions are the same up to the one yaw rotation
    placed = normalize_motion(src, other)
    rot = np.array(placed.meta["normalized"]["rotation"])
    for c, p in ((c, p) for c, p in enumerate(parents) if p >= 0):
        d_in = (src.positions[:, c] - src.positions[:, p]) @ rot.T
        d_out = placed.positions[:, c] - placed.positions[:, p]
        cos = np.sum(d_in * d_out, axis=1) / np.linalg.norm(d_in, axis=1) / np.linalg.norm(d_out, axis=1)
        assert np.abs(1.0 - cos).max() < 1e-12


def test_calibration_window_buffers_then_one_to_one(rec):
    canon = normalize_motion(rec, rec)
    norm = Normalizer(expert_reference(canon), calibration_s=0.3)
    counts = [len(norm.update(fr)) for fr in canon.frames()]
    n = int(np.argmax(canon.times - canon.times[0] >= 0.3))      # first frame 0.3 s in (30 at 100 Hz)
    assert n == round(0.3 * canon.rate_hz)
    assert counts[:n] == [0] * n and counts[n] == n + 1 and set(counts[n + 1:]) == {1}
    assert isinstance(norm.calibration, Calibration) and norm.calibration.lengths.shape == (len(canon.joints) - 1,)
    assert norm.finish() == []
    short = Normalizer(expert_reference(canon), calibration_s=10.0)
    head = canon.slice_time(stop=canon.times[0] + 0.1)
    assert head.n_frames == round(0.1 * canon.rate_hz) + 1                    # 0.1 s, ends included
    assert all(short.update(fr) == [] for fr in head.frames())
    assert len(short.finish()) == head.n_frames


def test_invalid_joints_are_skipped_and_propagate(rec):
    canon = normalize_motion(rec, rec)
    learner, _ = _disguise(canon, np.random.default_rng(3), 0.5, [0.1, 0.0, 0.4])
    rng = np.random.default_rng(4)
    valid = learner.valid.copy()
    valid[rng.uniform(size=valid.shape) < 0.05] = False
    pos = learner.positions.copy()
    pos[~valid] = np.nan
    broken = replace(learner, positions=pos, valid=valid)
    frames = _stream(Normalizer(expert_reference(canon)), broken)
    got = np.array([f.positions for f in frames])
    ok = np.array([f.valid for f in frames])
    parents = Skeleton(canon.joints).parent_indices()
    chain_ok = valid.copy()
    for c, p in enumerate(parents):
        if p >= 0:
            chain_ok[:, c] &= chain_ok[:, p]
    assert np.array_equal(ok, chain_ok)
    assert np.all(np.isnan(got[~ok]))
    # the placement is fitted around the gaps (means over what is valid): close, not exact
    assert np.abs(got[ok] - canon.positions[ok]).max() < 0.005
    # gaps only after the calibration window: exact again
    late = broken.times - broken.times[0] >= 0.5          # outside the window [t0, t0 + 0.5)
    pos2 = np.where(late[:, None, None], pos, learner.positions)
    valid2 = np.where(late[:, None], valid, True)
    frames = _stream(Normalizer(expert_reference(canon)), replace(learner, positions=pos2, valid=valid2))
    got = np.array([f.positions for f in frames])
    ok = np.array([f.valid for f in frames])
    assert np.abs(got[ok] - canon.positions[ok]).max() < 1e-9


@pytest.mark.parametrize("placement", ["once", "repetition"])
def test_an_occluded_frame_takes_the_compiled_call_with_retargets_numbers(rec, placement):
    """A frame with occluded joints (their coordinates garbage) goes through the compiled call,
    not the array path, with :func:`retarget`'s validity (an occluded joint takes its subtree
    with it) and its numbers, placed as the calibration says; a valid joint that is not finite,
    or a zero bone, is left to the full path."""
    canon = normalize_motion(rec, rec)
    learner, _ = _disguise(canon, np.random.default_rng(5), 0.4, [0.2, 0.0, -0.3])
    ref = expert_reference(canon)
    norm = Normalizer(ref, placement=placement)
    frames = list(learner.frames())
    calibrated = []
    for fr in frames:
        calibrated += norm.update(fr)
        if norm.calibration is not None:
            break
    cal = norm.calibration
    rng = np.random.default_rng(6)
    j = len(ref.joints)
    elbow = ref.joints.index("l_elbow")     # a mid-chain joint: its wrist has no chain to the root
    checked = 0
    for fr in frames[len(calibrated):len(calibrated) + 200]:
        valid = rng.uniform(size=j) > 0.15
        valid[elbow] = checked % 2 == 0
        pos = np.where(valid[:, None], fr.positions, rng.uniform(-1e3, 1e3, (j, 3)))
        args = norm.compiled_args(replace(fr, positions=pos, valid=valid))
        assert args is not None                              # the compiled call takes occluded frames
        out, ok = np.empty((j, 3)), np.empty(j, dtype=bool)
        done, size = normalize_one(*args, out, ok)
        assert done and size == pytest.approx(float(leg_length(pos, valid, leg_chains(ref.joints))), nan_ok=True)
        shaped, want_ok = retarget(pos[None], valid[None], ref.parents, ref.lengths)
        want = shaped[0] @ cal.rotation.T + cal.translation if placement == "once" else shaped[0]
        assert np.array_equal(ok, want_ok[0])
        assert not ok[ref.joints.index("l_wrist")] or valid[elbow]
        assert np.all(np.isnan(out[~ok]))
        np.testing.assert_allclose(out[ok], want[ok], rtol=0, atol=1e-12)
        checked += 1
    assert checked == 200
    fr = frames[len(calibrated)]
    bad = fr.positions.copy()
    bad[elbow, 1] = np.nan                                   # valid but not finite
    assert not normalize_one(*norm.compiled_args(replace(fr, positions=bad)), out, ok)[0]
    bad = fr.positions.copy()
    bad[elbow] = bad[ref.parents[elbow]]                     # a zero bone
    assert not normalize_one(*norm.compiled_args(replace(fr, positions=bad)), out, ok)[0]


def test_a_frame_in_another_joint_order_or_lacking_a_joint_takes_the_compiled_call(rec):
    """A driver whose joints come in another order, with one the expert lacks, or without one
    the expert has: gathered into the reference's order for the compiled call (not the array
    path), with the very numbers of the same pose in the reference's order (a lacking joint
    invalid, as if occluded)."""
    canon = normalize_motion(rec, rec)
    learner, _ = _disguise(canon, np.random.default_rng(7), -0.3, [0.0, 0.1, 0.5])
    norm = Normalizer(expert_reference(canon), placement="repetition")
    frames = list(learner.frames())
    k = 0
    while norm.calibration is None:
        norm.update(frames[k])
        k += 1
    rng = np.random.default_rng(8)
    j = len(canon.joints)
    wrist = canon.joints.index("l_wrist")
    for fr in frames[k:k + 50]:
        perm = rng.permutation(j)
        joints = tuple(canon.joints[i] for i in perm) + ("prop",)          # a joint the reference lacks
        shuffled = replace(fr, joints=joints, positions=np.vstack([fr.positions[perm], rng.normal(size=(1, 3))]),
                           valid=np.append(fr.valid[perm], True))
        keep = [i for i in range(j) if i != wrist]
        lacking = replace(fr, joints=tuple(canon.joints[i] for i in keep), positions=fr.positions[keep],
                          valid=fr.valid[keep])
        assert norm.compiled_args(shuffled) is not None and norm.compiled_args(lacking) is not None
        (want,) = norm.update(fr)
        (got,) = norm.update(shuffled)
        assert got.joints == canon.joints
        assert np.array_equal(got.positions, want.positions) and np.array_equal(got.valid, want.valid)
        occluded = fr.valid.copy()
        occluded[wrist] = False
        (want,) = norm.update(replace(fr, valid=occluded))
        (got,) = norm.update(lacking)
        assert not got.valid[wrist]
        assert np.array_equal(got.positions, want.positions, equal_nan=True) and np.array_equal(got.valid, want.valid)
    for n in range(100):          # a stream naming a new joint every frame: the orders remembered stay bounded
        norm.update(replace(fr, joints=fr.joints[:-1] + (f"prop{n}",)))
    assert len(norm._index_cache) <= 64


def test_frames_with_extra_and_reordered_joints(rec):
    canon = normalize_motion(rec, rec)
    ref = expert_reference(canon, [j for j in canon.joints if j != "l_toe"], calibration_s=0.0)
    fr = next(canon.frames())
    order = np.arange(len(canon.joints))[::-1]
    shuffled = replace(fr, joints=tuple(canon.joints[i] for i in order), positions=fr.positions[order],
                       valid=fr.valid[order])
    out = Normalizer(ref, calibration_s=0.0).update(shuffled)
    assert out[0].joints == ref.joints and out[0].positions.shape == (len(ref.joints), 3)
    assert np.abs(out[0].positions - canon.positions[0, :-1]).max() < 1e-9


def test_reference_round_trips_as_arrays(rec, tmp_path):
    ref = expert_reference(rec)
    np.savez(tmp_path / "r.npz", **ref.as_arrays())
    back = ExpertReference.from_arrays(np.load(tmp_path / "r.npz"))
    assert back.joints == ref.joints and np.array_equal(back.lengths, ref.lengths)
    assert np.array_equal(back.torso_template, ref.torso_template, equal_nan=True)


def test_unknown_placement_is_rejected(rec):
    with pytest.raises(ValueError, match="placement"):
        Normalizer(expert_reference(rec), placement="sideways")


def test_per_frame_without_root_marks_frame_invalid(rec):
    canon = normalize_motion(rec, rec)
    valid = canon.valid.copy()
    valid[10, canon.joints.index("chest")] = False
    pos = canon.positions.copy()
    pos[~valid] = np.nan
    for retarget in (True, False):
        out = normalize_motion(replace(canon, positions=pos, valid=valid), canon, placement="per_frame",
                               retarget=retarget)
        assert not out.valid[10].any() and np.isnan(out.positions[10]).all()
        assert out.valid[11].all()


def test_other_proportioned_copy_comes_back_to_the_expert(rec, other):
    joints = Skeleton(rec.joints).intersection(Skeleton(other.joints)).joints
    expert = rec.select(joints)
    copy = normalize_motion(expert, other, placement="none")        # another person's proportions
    canon = normalize_motion(expert, expert)
    assert np.abs(copy.positions - canon.positions).max() > 0.02
    back = normalize_motion(copy, expert)
    assert np.abs(back.positions - canon.positions).max() < 1e-9


@pytest.mark.parametrize("placement", ["once", "per_frame", "none"])
def test_held_and_blended_poses_raise_no_numpy_warnings(rec, placement):
    """Still poses (zero-speed holds, a bone squeezed to zero length, joints missing) and cosine
    blends between poses go through the stream and the batch without a RuntimeWarning."""
    import warnings

    p = rec.positions
    held = np.repeat(p[:1], 60, axis=0)
    ramp = (0.5 - 0.5 * np.cos(np.linspace(0, np.pi, 40)))[:, None, None]
    blended = p[:1] + ramp * (p[-1:] - p[:1])
    pos = np.concatenate([held, blended, held]).copy()
    c = rec.joints.index("r_wrist")
    pos[:, c] = pos[:, Skeleton(rec.joints).parent_indices()[c]]       # a zero-length bone throughout
    valid = np.ones(pos.shape[:2], bool)
    valid[70:90, rec.joints.index("l_knee")] = False
    pos[~valid] = np.nan
    learner = Motion(times=np.arange(len(pos)) / rec.rate_hz, positions=pos, valid=valid, joints=rec.joints,
                     rate_hz=rec.rate_hz)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        whole = normalize_motion(learner, rec, placement=placement)
        norm = Normalizer(expert_reference(rec), placement=placement)
        streamed = [f for fr in learner.frames() for f in norm.update(fr)] + norm.finish()
    assert len(streamed) == len(pos)
    np.testing.assert_array_equal(np.array([f.valid for f in streamed]), whole.valid)
    assert not whole.valid[:, c].any()                 # no direction for the squeezed bone
    assert whole.valid[:, rec.joints.index("r_elbow")].all()
