"""The Comparator on real recordings with planted, known differences (OpenCap drop jumps, Hamner runs)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from coach_live.engine.config import EngineConfig
from coach_live.engine.expert import Expert
from coach_live.engine.offline import run_compare
from coach_live.engine.report import path_agreement
from coach_live.model import TIMING_FAST, TIMING_OK, TIMING_SLOW, Feedback

DJ = "optical/opencap-subject4/{}.trc"
HAMNER = "optical/hamner-subject04/{}.trc"


@pytest.fixture(scope="module")
def dj1():
    from conftest import shared_file
    from coach_live.io import load_motion

    return load_motion(shared_file(DJ.format("DJ1")))


@pytest.fixture(scope="module")
def dj1_expert(dj1):
    return Expert.build(dj1, "dj1")


def test_identity_gives_zero_difference_and_the_same_frame(dj1, dj1_expert):
    feedback, comp = run_compare(dj1_expert, dj1)
    assert len(feedback) == dj1.n_frames
    assert [f.frame for f in feedback] == list(range(dj1.n_frames))
    assert all(f.expert_frame == f.frame for f in feedback)
    assert max(float(np.max(f.distance)) for f in feedback) < 1e-9
    assert all((f.timing == TIMING_OK).all() for f in feedback)
    assert all(not a.visible for f in feedback for a in f.arrows)
    assert all(f.directive == "" for f in feedback)


def test_feedback_is_filled_completely(dj1, dj1_expert):
    learner = replace(dj1, positions=dj1.positions + np.array([0.0, 0.0, 0.0]))
    feedback, _ = run_compare(dj1_expert, learner)
    f: Feedback = feedback[150]
    j = len(dj1_expert.joints)
    for name in ("learner", "expert", "expert_velocity", "diff"):
        assert getattr(f, name).shape == (j, 3)
    for name in ("distance", "tempo", "timing", "enabled"):
        assert getattr(f, name).shape == (j,)
    assert f.time_s == pytest.approx(1.5)
    assert 0.0 <= f.progress <= 1.0 and f.rep_id == 0 and 0 <= f.score <= 100
    assert np.allclose(f.expert, dj1_expert.positions[f.expert_frame])
    assert np.allclose(f.expert_velocity, dj1_expert.velocity[f.expert_frame])
    assert f.level == "joint" and len(f.arrows) == j
    assert np.linalg.norm(f.expert_velocity, axis=1).max() > 0.5     # mid-jump


def test_rotated_forearm_arrows_equal_the_known_displacement(dj1, dj1_expert):
    """Right forearm rotated 40° about the elbow over frames 100–180 (bone length kept): in that
    interval the wrist arrow is the known displacement (±5 mm) and every other joint stays < 5 mm."""
    from _engine_util import descendants, rotate_limb, rotation

    j = dj1.joints
    el, wr = j.index("r_elbow"), j.index("r_wrist")
    rot = rotation(np.cross(dj1.positions[100, wr] - dj1.positions[100, el], [0.0, 1.0, 0.0]), np.radians(40))
    moved = ["r_wrist"] + descendants(j, "r_wrist")
    learner = rotate_limb(dj1, "r_elbow", moved, rot, slice(100, 180))
    feedback, _ = run_compare(dj1_expert, learner)
    e = dj1_expert.positions
    moved_idx = [j.index(n) for n in moved]
    others = [i for i in range(len(j)) if i not in moved_idx]
    for k in range(102, 178):                      # the spline mixes one frame at each edge
        f = feedback[k]
        assert f.expert_frame == k
        for mi in moved_idx:
            rel = e[k, mi] - e[k, el]              # expert forearm (normalised, canonical)
            want = rel - rel @ rot.T               # expert − learner
            assert np.abs(f.diff[mi] - want).max() < 0.005
            assert np.linalg.norm(want) > 0.10
        assert f.distance[others].max() < 0.005
        arrow = {a.name: a for a in f.arrows}["r_wrist"]
        assert arrow.visible and np.allclose(arrow.vector, f.diff[wr])
        assert f.directive.startswith("right wrist:")
    assert all(f.distance.max() < 0.005 for f in feedback[:98])


def _moving_fractions(feedback, sel):
    timing = np.array([f.timing for f in feedback])[sel]
    speed = np.linalg.norm(np.array([f.expert_velocity for f in feedback]), axis=2)[sel]
    moving = speed > 0.2
    return {c: float((timing[moving] == c).mean()) for c in (TIMING_SLOW, TIMING_FAST, TIMING_OK)}


@pytest.mark.parametrize("speed,state", [(0.8, TIMING_SLOW), (1.25, TIMING_FAST)])
def test_time_stretched_learner_is_slow_or_fast(dj1, dj1_expert, speed, state):
    from _engine_util import time_warp

    learner = time_warp(dj1, np.arange(0.0, dj1.duration, speed / dj1.rate_hz))
    feedback, _ = run_compare(dj1_expert, learner)
    assert _moving_fractions(feedback, slice(None))[state] >= 0.9


def test_slow_first_half_fast_second_half(dj1, dj1_expert):
    from _engine_util import time_warp

    half, src = dj1.duration / 2, [0.0]
    while src[-1] < dj1.duration:
        src.append(src[-1] + (0.8 if src[-1] < half else 1.25) / dj1.rate_hz)
    src = np.array(src[:-1])
    feedback, _ = run_compare(dj1_expert, time_warp(dj1, src))
    at = np.array([src[min(f.frame, len(src) - 1)] for f in feedback])
    margin = 0.15 * dj1.duration                   # tempo is per segment: allow the switch to show
    assert _moving_fractions(feedback, at < half)[TIMING_SLOW] >= 0.9
    assert _moving_fractions(feedback, at > half + margin)[TIMING_FAST] >= 0.9


def test_different_proportions_vanish_after_normalisation(dj1, dj1_expert):
    """DJ1 retargeted onto the Hamner runner's bone lengths (its path unchanged), turned 30° and
    moved 2 m: < 1 mm with the placement fitted once (bone lengths alone; the default placement
    also scales the path by leg length, see test_placement.py)."""
    from conftest import shared_file
    from coach_live.io import load_motion
    from coach_live.normalize import expert_reference, retarget, yaw_matrix

    hamner = load_motion(shared_file(HAMNER.format("run200")))
    joints = [x for x in dj1.joints if x in hamner.joints]
    base = dj1.select(joints)
    ref = expert_reference(hamner, tuple(joints))
    pos, ok = retarget(base.positions, base.valid, ref.parents, ref.lengths)
    ratio = ref.lengths / expert_reference(base, tuple(joints)).lengths
    assert ratio.max() / ratio.min() > 1.1                       # really another build
    pos = pos @ yaw_matrix(np.radians(30)).T + np.array([2.0, 0.0, -1.0])
    learner = replace(base, positions=pos, valid=ok)
    feedback, _ = run_compare(dj1_expert, learner, EngineConfig(placement="once"))
    assert max(float(np.nanmax(f.distance)) for f in feedback) < 0.001


@pytest.mark.parametrize("expert_name,learner_name,fmt", [("DJ1", "DJ2", DJ), ("run200", "run300", HAMNER)])
def test_online_alignment_follows_the_offline_optimal_path(expert_name, learner_name, fmt):
    from conftest import shared_file
    from coach_live.io import load_motion

    cfg = EngineConfig(placement="once")            # the default fixed lag (3 frames), as live runs use
    assert cfg.lag == 3
    expert = Expert.build(load_motion(shared_file(fmt.format(expert_name))), expert_name, config=cfg)
    learner = load_motion(shared_file(fmt.format(learner_name)))
    feedback, comp = run_compare(expert, learner, cfg)
    agree = path_agreement(feedback, comp)
    assert agree["mean_frames"] <= 1.0 and agree["p95_frames"] <= 2.0, agree
    # with the default placement (refitted on aligned frames) the poses differ a little where the
    # expert stands still (DJ1's lead-in), and the lag-smoothed path may lead the optimum there
    feedback, comp = run_compare(expert, learner, EngineConfig())
    agree = path_agreement(feedback, comp)
    assert agree["mean_frames"] <= 1.0 and agree["p95_frames"] <= 4.0, agree


def test_run_time_controls(dj1, dj1_expert):
    from _engine_util import time_warp

    learner = time_warp(dj1, np.arange(0.0, dj1.duration, 1.25 / dj1.rate_hz))
    from coach_live.engine.comparator import Comparator

    comp = Comparator(dj1_expert, EngineConfig(sensitivity_m=0.002))  # the warp leaves ~3-8 mm
    frames = list(learner.frames())
    out = []
    for fr in frames[:120]:
        out += comp.update(fr)
    assert any(a.visible for a in out[-1].arrows)     # arrows shown before the controls change
    comp.set_sensitivity(10.0)
    comp.set_level("limb")
    comp.set_joint_enabled("r_wrist", False)
    comp.set_tolerance(5.0)
    later = []
    for fr in frames[120:]:
        later += comp.update(fr)
    later += comp.finish()
    f = later[-1]
    assert f.level == "limb" and f.sensitivity == 10.0
    assert {a.name for a in f.arrows} >= {"r_arm", "l_leg", "torso"}
    assert not any(a.visible for g in later for a in g.arrows) and all(g.directive == "" for g in later)
    assert not f.enabled[dj1_expert.joints.index("r_wrist")]
    assert all((g.timing == TIMING_OK).all() for g in later[20:])
    with pytest.raises(ValueError):
        comp.set_level("organ")
    with pytest.raises(ValueError):
        comp.set_joint_enabled("tail", True)
    stats = comp.stats()
    assert stats["frames_in"] == len(frames) and stats["frames_out"] == len(out) + len(later)


def test_missing_joints_and_jitter_do_not_break_the_stream(dj1, dj1_expert):
    rng = np.random.default_rng(0)
    pos = dj1.positions.copy()
    valid = dj1.valid.copy()
    gone = rng.uniform(size=valid.shape) < 0.05
    pos[gone] = np.nan
    valid[gone] = False
    times = dj1.times + rng.uniform(-0.002, 0.002, size=len(dj1.times))
    learner = replace(dj1, positions=pos, valid=valid, times=times)
    feedback, comp = run_compare(dj1_expert, learner)
    assert len(feedback) >= dj1.n_frames - 2
    inside = [f for f in feedback if not f.cue]          # between repetitions nothing is aligned
    assert len(inside) >= dj1.n_frames - 10
    for seg, k1 in zip(comp.segments, [s.frame for s in comp.segments[1:]] + [len(feedback)]):
        k0 = seg.frame
        ef = np.array([f.expert_frame for f in inside if k0 <= f.frame < k1])
        assert np.all(np.diff(ef) >= 0)                  # monotonic within each alignment
    ef = np.array([f.expert_frame for f in inside])
    k = np.array([f.frame for f in inside])
    assert np.abs(ef - k).mean() < 2.0


def test_malformed_frames_are_counted_not_raised(dj1, dj1_expert):
    from coach_live.engine.comparator import Comparator
    from coach_live.model import Frame

    comp = Comparator(dj1_expert)
    frames = list(dj1.frames())
    out = []
    for k, fr in enumerate(frames):
        if k == 80:
            out += comp.update(Frame("p1", 999, 0.8, 0, fr.joints, np.zeros((3, 3)), fr.valid))
            out += comp.update(Frame("p1", 999, float("nan"), 0, fr.joints, fr.positions, fr.valid))
        out += comp.update(fr)
    out += comp.finish()
    assert comp.stats()["bad_frames"] == 2
    assert len(out) == dj1.n_frames and all(f.expert_frame == f.frame for f in out)


@pytest.mark.parametrize("table, message", [({"band": "abc"}, "check the value types"),
                                            ({"tolerance": "x"}, "check the value types"),
                                            ({"bnad": 3}, "did you mean 'band'"),
                                            ({"band": 2}, "at least 3 expert frames")])
def test_bad_engine_settings_are_one_line_config_errors(table, message):
    from coach_live.errors import ConfigError

    with pytest.raises(ConfigError, match=message):
        EngineConfig.from_dict(table)


def test_reset_repetition_restarts_alignment(dj1, dj1_expert):
    from coach_live.engine.comparator import Comparator

    comp = Comparator(dj1_expert, EngineConfig(lag=4))
    frames = list(dj1.frames())
    out = []
    for fr in frames[:150]:
        out += comp.update(fr)
    comp.reset_repetition()
    for fr in frames[:120]:                       # the same jump again, from its start
        fr.time_s += 1.5
        out += comp.update(fr)
    out += comp.finish()
    assert [f.frame for f in out] == list(range(len(out)))       # nothing lost in the lag
    assert any(ev.kind == "start" for f in out for ev in f.events)
    again = [f for f in out if f.frame >= 150 + 60]
    assert np.mean([abs(f.expert_frame - (f.frame - 150)) for f in again]) < 2.0


def test_learner_at_another_rate_is_resampled_to_the_expert_rate(dj1, dj1_expert):
    """DJ1 sampled at 240 Hz: outputs at the expert's 100 Hz, aligned frame for frame."""
    from coach_live.model import Motion

    t = np.arange(0.0, dj1.duration, 1 / 240.0)
    flat = dj1.positions.reshape(dj1.n_frames, -1)
    pos = np.stack([np.interp(t, dj1.times, flat[:, c]) for c in range(flat.shape[1])], axis=1)
    learner = Motion(times=t, positions=pos.reshape(len(t), -1, 3), valid=np.ones((len(t), len(dj1.joints)), bool),
                     joints=dj1.joints, rate_hz=240.0)
    feedback, _ = run_compare(dj1_expert, learner)
    assert abs(len(feedback) - dj1.n_frames) <= 1
    assert [f.time_s for f in feedback[:3]] == pytest.approx([0.0, 0.01, 0.02])
    ef = np.array([f.expert_frame for f in feedback])
    assert np.abs(ef - np.arange(len(ef))).max() <= 1
    assert np.median([np.nanmax(f.distance) for f in feedback]) < 0.005


@pytest.mark.parametrize("speed,code", [(0.8, TIMING_SLOW), (1.25, TIMING_FAST)])
def test_whole_body_summary_reads_a_whole_body_time_warp(dj1, dj1_expert, speed, code):
    """DJ1 played at 0.8x (1.25x) its speed: the feedback's whole-body summary reads tempo about
    0.8 (1.25), i.e. slow (fast), on most frames once the jump moves (README: DJ1 is 2.68 s)."""
    from _engine_util import time_warp
    from coach_live.model import TIMING_NAMES

    learner = time_warp(dj1, np.arange(0.0, dj1.duration, speed / dj1.rate_hz))
    feedback, _ = run_compare(dj1_expert, learner)
    moving = [f for f in feedback if not f.cue and 0.6 <= f.time_s * speed <= 2.4]   # the source's time
    assert len(moving) > 100
    codes = np.array([f.body_timing for f in moving])
    assert (codes == code).mean() > 0.8, {TIMING_NAMES[c]: int((codes == c).sum()) for c in TIMING_NAMES}
    assert np.median([f.body_tempo for f in moving]) == pytest.approx(speed, rel=0.1)
