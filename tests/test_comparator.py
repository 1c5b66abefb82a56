"""The Comparator on real recordings with planted, known differences.

Most tests use the bundled CMU 02_05 (a 5 s cut of its right-arm strikes, ``CUT_S``); OpenCap
drop jumps (DJ1, DJ2) and Hamner runs from ``../shared`` add breadth and other builds where
present."""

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
#: the bundled recording most tests use: CMU 02_05 from 1.0 s to 6.0 s (right-arm strikes, 601
#: frames at 120 Hz); it ends mid-strike, far from its start pose
CUT_S = (1.0, 6.0)


@pytest.fixture(scope="module")
def rec():
    from _bundled import cmu_02_05

    return cmu_02_05().slice_time(*CUT_S)


@pytest.fixture(scope="module")
def rec_expert(rec):
    return Expert.build(rec, "cmu")


def _dj1():
    from conftest import shared_file
    from coach_live.io import load_motion

    return load_motion(shared_file(DJ.format("DJ1")))


@pytest.mark.parametrize("case", [
    "dj1",            # ../shared: OpenCap DJ1, the default placement
    "cmu-once",       # the bundled cut with the placement fitted once
    pytest.param("cmu", marks=pytest.mark.xfail(strict=True, reason=(
        "known: with the default placement the bundled cut's frame 0 is a cue before the first "
        "repetition (found at frame 1) and differs by up to 0.2 mm (every joint); reported"))),
])
def test_identity_gives_zero_difference_and_the_same_frame(rec, rec_expert, case):
    motion, expert = (rec, rec_expert) if case != "dj1" else (_dj1(), None)
    expert = expert or Expert.build(motion, "dj1")
    cfg = EngineConfig(placement="once") if case == "cmu-once" else EngineConfig()
    feedback, comp = run_compare(expert, motion, cfg)
    assert len(feedback) == motion.n_frames
    assert [f.frame for f in feedback] == list(range(motion.n_frames))
    assert all(f.expert_frame == f.frame for f in feedback)
    assert max(float(np.max(f.distance)) for f in feedback) < 1e-9
    assert all((f.timing == TIMING_OK).all() for f in feedback)
    assert all(not a.visible for f in feedback for a in f.arrows)
    assert all(f.directive == "" for f in feedback)


def test_feedback_is_filled_completely(rec, rec_expert):
    learner = replace(rec, positions=rec.positions + np.array([0.0, 0.0, 0.0]))
    feedback, _ = run_compare(rec_expert, learner)
    f: Feedback = feedback[120]
    j = len(rec_expert.joints)
    for name in ("learner", "expert", "expert_velocity", "diff"):
        assert getattr(f, name).shape == (j, 3)
    for name in ("distance", "tempo", "timing", "enabled"):
        assert getattr(f, name).shape == (j,)
    assert f.time_s == pytest.approx(120 / 120.0)
    assert 0.0 <= f.progress <= 1.0 and f.rep_id == 0 and 0 <= f.score <= 100
    assert np.allclose(f.expert, rec_expert.positions[f.expert_frame])
    assert np.allclose(f.expert_velocity, rec_expert.velocity[f.expert_frame])
    assert f.level == "joint" and len(f.arrows) == j
    hand = rec.joints.index("r_hand")
    raw_speed = np.linalg.norm(rec.positions[121, hand] - rec.positions[119, hand]) * rec.rate_hz / 2
    assert raw_speed > 1.0                                            # mid-strike, in the recording
    assert np.linalg.norm(f.expert_velocity, axis=1).max() > 0.5


def test_rotated_forearm_arrows_equal_the_known_displacement(rec, rec_expert):
    """Right forearm and hand rotated 40° about the elbow over frames 420–499 (bone lengths kept):
    in that interval the wrist and hand arrows are the known displacement (±5 mm) and every
    other joint stays < 5 mm; the directive names the one of them a coach corrects first
    (length × 0.8 per bone from the trunk: the wrist is 2 bones out, the hand 3)."""
    from _engine_util import descendants, rotate_limb, rotation

    first, stop = 420, 500
    j = rec.joints
    el, wr = j.index("r_elbow"), j.index("r_wrist")
    rot = rotation(np.cross(rec.positions[first, wr] - rec.positions[first, el], [0.0, 1.0, 0.0]), np.radians(40))
    moved = ["r_wrist"] + descendants(j, "r_wrist")
    assert moved == ["r_wrist", "r_hand"]
    learner = rotate_limb(rec, "r_elbow", moved, rot, slice(first, stop))
    feedback, _ = run_compare(rec_expert, learner)
    e = rec_expert.positions
    moved_idx = [j.index(n) for n in moved]
    others = [i for i in range(len(j)) if i not in moved_idx]
    for k in range(first + 2, stop - 2):           # the spline mixes one frame at each edge
        f = feedback[k]
        assert f.expert_frame == k
        relevance = {}
        for name, mi in zip(moved, moved_idx):
            rel = e[k, mi] - e[k, el]              # expert forearm (normalised, canonical)
            want = rel - rel @ rot.T               # expert − learner
            assert np.abs(f.diff[mi] - want).max() < 0.005
            assert np.linalg.norm(want) > 0.10
            relevance[name] = np.linalg.norm(want) * 0.8 ** {"r_wrist": 2, "r_hand": 3}[name]
        assert f.distance[others].max() < 0.005
        arrow = {a.name: a for a in f.arrows}["r_wrist"]
        assert arrow.visible and np.allclose(arrow.vector, f.diff[wr])
        first_named = max(relevance, key=relevance.get).replace("r_", "right ")
        assert f.directive.startswith(first_named + ":"), (k, f.directive, relevance)
    assert all(f.distance.max() < 0.005 for f in feedback[:first - 2])


def _moving_fractions(feedback, sel):
    timing = np.array([f.timing for f in feedback])[sel]
    speed = np.linalg.norm(np.array([f.expert_velocity for f in feedback]), axis=2)[sel]
    moving = speed > 0.2
    return {c: float((timing[moving] == c).mean()) for c in (TIMING_SLOW, TIMING_FAST, TIMING_OK)}


@pytest.mark.parametrize("speed,state", [(0.8, TIMING_SLOW), (1.25, TIMING_FAST)])
def test_time_stretched_learner_is_slow_or_fast(rec, rec_expert, speed, state):
    from _engine_util import time_warp

    learner = time_warp(rec, np.arange(0.0, rec.duration, speed / rec.rate_hz))
    feedback, _ = run_compare(rec_expert, learner)
    assert _moving_fractions(feedback, slice(None))[state] >= 0.9


def test_slow_first_half_fast_second_half(rec, rec_expert):
    from _engine_util import time_warp

    half, src = rec.duration / 2, [0.0]
    while src[-1] < rec.duration:
        src.append(src[-1] + (0.8 if src[-1] < half else 1.25) / rec.rate_hz)
    src = np.array(src[:-1])
    feedback, _ = run_compare(rec_expert, time_warp(rec, src))
    at = np.array([src[min(f.frame, len(src) - 1)] for f in feedback])
    margin = 0.15 * rec.duration                   # tempo is per segment: allow the switch to show
    assert _moving_fractions(feedback, at < half)[TIMING_SLOW] >= 0.9
    assert _moving_fractions(feedback, at > half + margin)[TIMING_FAST] >= 0.9


def _hamner_run200():
    from conftest import shared_file
    from coach_live.io import load_motion

    return load_motion(shared_file(HAMNER.format("run200")))


def _dribble_shoot():
    from _bundled import dribble_shoot

    return dribble_shoot()


@pytest.mark.parametrize("build", [_dribble_shoot, _hamner_run200], ids=["dribble-shoot", "hamner-run200"])
def test_different_proportions_vanish_after_normalisation(rec, rec_expert, build):
    """The bundled cut retargeted onto another person's bone lengths (the CMU dribble-and-shoot
    player's; the Hamner runner's from ``../shared``), its path unchanged, turned 30° and moved
    2 m: < 1 mm with the placement fitted once (bone lengths alone; the default placement also
    scales the path by leg length, see test_placement.py)."""
    from coach_live.normalize import expert_reference, retarget, yaw_matrix

    other = build()
    joints = [x for x in rec.joints if x in other.joints]
    base = rec.select(joints)
    ref = expert_reference(other, tuple(joints))
    pos, ok = retarget(base.positions, base.valid, ref.parents, ref.lengths)
    ratio = ref.lengths / expert_reference(base, tuple(joints)).lengths
    assert ratio.max() / ratio.min() > 1.1                       # really another build
    pos = pos @ yaw_matrix(np.radians(30)).T + np.array([2.0, 0.0, -1.0])
    learner = replace(base, positions=pos, valid=ok)
    feedback, _ = run_compare(rec_expert, learner, EngineConfig(placement="once"))
    assert max(float(np.nanmax(f.distance)) for f in feedback) < 0.001


def _cmu_cut(start: float, stop: float):
    from _bundled import cmu_02_05

    return cmu_02_05().slice_time(start, stop)


def _shared_motion(relative: str):
    from conftest import shared_file
    from coach_live.io import load_motion

    return load_motion(shared_file(relative))


def _speed_varied(motion, amplitude: float = 0.2, period_s: float = 2.0):
    """``motion`` replayed at a speed varying smoothly by ±``amplitude`` (sine of ``period_s``)."""
    from _engine_util import time_warp

    src = [0.0]
    while src[-1] < motion.duration:
        src.append(src[-1] + (1 + amplitude * np.sin(2 * np.pi * src[-1] / period_s)) / motion.rate_hz)
    return time_warp(motion, np.array(src[:-1]))


#: pairs (expert, learner): the bundled cut against itself replayed at a varying speed;
#: OpenCap DJ1/DJ2 and Hamner run200/run300 from ``../shared`` (two real performances)
PAIRS = {"cmu-speed-varied": (lambda: _cmu_cut(*CUT_S), lambda: _speed_varied(_cmu_cut(*CUT_S))),
         "DJ1-DJ2": (lambda: _shared_motion(DJ.format("DJ1")), lambda: _shared_motion(DJ.format("DJ2"))),
         "run200-run300": (lambda: _shared_motion(HAMNER.format("run200")), lambda: _shared_motion(HAMNER.format("run300")))}


@pytest.mark.parametrize("pair", list(PAIRS))
def test_online_alignment_follows_the_offline_optimal_path(pair):
    expert_of, learner_of = PAIRS[pair]
    cfg = EngineConfig(placement="once")            # the default fixed lag (3 frames), as live runs use
    assert cfg.lag == 3
    expert = Expert.build(expert_of(), pair, config=cfg)
    learner = learner_of()
    feedback, comp = run_compare(expert, learner, cfg)
    agree = path_agreement(feedback, comp)
    assert agree["mean_frames"] <= 1.0 and agree["p95_frames"] <= 2.0, agree
    # with the default placement (refitted on aligned frames) the poses differ a little where the
    # expert stands still (DJ1's lead-in), and the lag-smoothed path may lead the optimum there
    feedback, comp = run_compare(expert, learner, EngineConfig())
    agree = path_agreement(feedback, comp)
    assert agree["mean_frames"] <= 1.0 and agree["p95_frames"] <= 4.0, agree


def test_run_time_controls(rec, rec_expert):
    from _engine_util import time_warp

    learner = time_warp(rec, np.arange(0.0, rec.duration, 1.25 / rec.rate_hz))
    from coach_live.engine.comparator import Comparator

    comp = Comparator(rec_expert, EngineConfig(sensitivity_m=0.002))  # the warp leaves ~3-8 mm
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
    assert not f.enabled[rec_expert.joints.index("r_wrist")]
    assert all((g.timing == TIMING_OK).all() for g in later[20:])
    with pytest.raises(ValueError):
        comp.set_level("organ")
    with pytest.raises(ValueError):
        comp.set_joint_enabled("tail", True)
    stats = comp.stats()
    assert stats["frames_in"] == len(frames) and stats["frames_out"] == len(out) + len(later)


def test_missing_joints_and_jitter_do_not_break_the_stream():
    """CMU 02_05's first 12 s (the module's cut ends its repetition about 50 frames early with
    joints missing: reported), 5 % of the joint samples missing and ±2 ms jitter in the times."""
    rec = _cmu_cut(0.0, 12.0)
    rec_expert = Expert.build(rec, "cmu")
    rng = np.random.default_rng(0)
    pos = rec.positions.copy()
    valid = rec.valid.copy()
    gone = rng.uniform(size=valid.shape) < 0.05
    pos[gone] = np.nan
    valid[gone] = False
    times = rec.times + rng.uniform(-0.002, 0.002, size=len(rec.times))
    learner = replace(rec, positions=pos, valid=valid, times=times)
    feedback, comp = run_compare(rec_expert, learner)
    assert len(feedback) >= rec.n_frames - 2
    inside = [f for f in feedback if not f.cue]          # between repetitions nothing is aligned
    assert len(inside) >= rec.n_frames - 10
    for seg, k1 in zip(comp.segments, [s.frame for s in comp.segments[1:]] + [len(feedback)]):
        k0 = seg.frame
        ef = np.array([f.expert_frame for f in inside if k0 <= f.frame < k1])
        assert np.all(np.diff(ef) >= 0)                  # monotonic within each alignment
    ef = np.array([f.expert_frame for f in inside])
    k = np.array([f.frame for f in inside])
    assert np.abs(ef - k).mean() < 2.0


def test_malformed_frames_are_counted_not_raised(rec, rec_expert):
    from coach_live.engine.comparator import Comparator
    from coach_live.model import Frame

    comp = Comparator(rec_expert)
    frames = list(rec.frames())
    out = []
    for k, fr in enumerate(frames):
        if k == 80:
            out += comp.update(Frame("p1", 999, 0.8, 0, fr.joints, np.zeros((3, 3)), fr.valid))
            out += comp.update(Frame("p1", 999, float("nan"), 0, fr.joints, fr.positions, fr.valid))
        out += comp.update(fr)
    out += comp.finish()
    assert comp.stats()["bad_frames"] == 2
    assert len(out) == rec.n_frames and all(f.expert_frame == f.frame for f in out)


@pytest.mark.parametrize("table, message", [({"band": "abc"}, "check the value types"),
                                            ({"tolerance": "x"}, "check the value types"),
                                            ({"bnad": 3}, "did you mean 'band'"),
                                            ({"band": 2}, "at least 3 expert frames")])
def test_bad_engine_settings_are_one_line_config_errors(table, message):
    from coach_live.errors import ConfigError

    with pytest.raises(ConfigError, match=message):
        EngineConfig.from_dict(table)


def test_reset_repetition_restarts_alignment(rec, rec_expert):
    from coach_live.engine.comparator import Comparator

    comp = Comparator(rec_expert, EngineConfig(lag=4))
    frames = list(rec.frames())
    out = []
    for fr in frames[:150]:
        out += comp.update(fr)
    comp.reset_repetition()
    for fr in frames[:120]:                       # the same strikes again, from the start
        fr.time_s += 150 / rec.rate_hz
        out += comp.update(fr)
    out += comp.finish()
    assert [f.frame for f in out] == list(range(len(out)))       # nothing lost in the lag
    assert any(ev.kind == "start" for f in out for ev in f.events)
    again = [f for f in out if f.frame >= 150 + 60]
    assert np.mean([abs(f.expert_frame - (f.frame - 150)) for f in again]) < 2.0


def test_learner_at_another_rate_is_resampled_to_the_expert_rate(rec, rec_expert):
    """The cut sampled at 240 Hz: outputs at the expert's 120 Hz, aligned frame for frame."""
    from coach_live.model import Motion

    t = np.arange(0.0, rec.duration, 1 / 240.0)
    flat = rec.positions.reshape(rec.n_frames, -1)
    pos = np.stack([np.interp(t, rec.times - rec.times[0], flat[:, c]) for c in range(flat.shape[1])], axis=1)
    learner = Motion(times=t, positions=pos.reshape(len(t), -1, 3), valid=np.ones((len(t), len(rec.joints)), bool),
                     joints=rec.joints, rate_hz=240.0)
    feedback, _ = run_compare(rec_expert, learner)
    assert abs(len(feedback) - rec.n_frames) <= 1
    assert [f.time_s for f in feedback[:3]] == pytest.approx([0.0, 1 / 120, 2 / 120])
    ef = np.array([f.expert_frame for f in feedback])
    assert np.abs(ef - np.arange(len(ef))).max() <= 1
    assert np.median([np.nanmax(f.distance) for f in feedback]) < 0.005


@pytest.mark.parametrize("speed,code", [(0.8, TIMING_SLOW), (1.25, TIMING_FAST)])
def test_whole_body_summary_reads_a_whole_body_time_warp(rec, rec_expert, speed, code):
    """The cut played at 0.8x (1.25x) its speed: the feedback's whole-body summary reads tempo
    about 0.8 (1.25), i.e. slow (fast), on most frames away from its ends (the cut is 5 s,
    moving throughout)."""
    from _engine_util import time_warp
    from coach_live.model import TIMING_NAMES

    learner = time_warp(rec, np.arange(0.0, rec.duration, speed / rec.rate_hz))
    feedback, _ = run_compare(rec_expert, learner)
    moving = [f for f in feedback if not f.cue and 0.3 <= f.time_s * speed <= 4.7]   # the source's time
    assert len(moving) > 100
    codes = np.array([f.body_timing for f in moving])
    assert (codes == code).mean() > 0.8, {TIMING_NAMES[c]: int((codes == c).sum()) for c in TIMING_NAMES}
    assert np.median([f.body_tempo for f in moving]) == pytest.approx(speed, rel=0.1)


@pytest.mark.parametrize("config", [
    EngineConfig(),                                     # placement per repetition (the default)
    EngineConfig(placement="once", calibration_s=0.2),
    EngineConfig(placement="none", lag=0),              # the compiled step never applies
    EngineConfig(retarget=False),                       # the compiled step never applies
], ids=["repetition", "once", "none-lag0", "no-retarget"])
def test_the_compiled_input_step_gives_what_the_stages_give_one_by_one(config, monkeypatch):
    """The comparator's compiled input step (a calibrated stream's usual frame normalised,
    packed and pushed into the spline in one call) against the same stages called one by one
    (the step turned off), on the bundled CMU 02_05 cut with occluded and non-finite joints,
    runs of frames in another joint order or without two joints, a repeated and a backward
    time, a 0.4 s gap (several spline chunks at once) and a repetition reset: the same feedback
    byte for byte and the same counters; and the step does take most frames when it applies."""
    from coach_live import wire
    from coach_live.engine import comparator as module
    from coach_live.model import Frame

    rec = _cmu_cut(0.0, 8.0)
    expert = Expert.build(rec, "cmu")
    rng = np.random.default_rng(11)
    n_joints = len(rec.joints)
    order = rng.permutation(n_joints)
    frames = []
    for i in range(rec.n_frames):
        t, pos, valid = float(rec.times[i]), rec.positions[i].copy(), rec.valid[i].copy()
        joints = rec.joints
        if rng.uniform() < 0.08:
            valid[rng.integers(n_joints)] = False
        if rng.uniform() < 0.03:
            pos[rng.integers(n_joints), 1] = np.nan
        if 200 <= i < 240:                                  # another joint order
            joints, pos, valid = tuple(rec.joints[j] for j in order), pos[order], valid[order]
        elif 300 <= i < 320:                                # two joints missing
            joints, pos, valid = rec.joints[:-2], pos[:-2], valid[:-2]
        t += 0.4 if i >= 600 else 0.0                       # a gap
        if i in (400, 401):
            t = float(rec.times[399])                       # the same time again
        if i == 500:
            t -= 0.05                                       # back in time
        frames.append(Frame("p1", i, t, 1000 + i, joints, pos, valid, "optical",
                            rng.uniform(size=len(joints)) < 0.05))

    calls = {"step": 0}
    step = module._input_step

    def counted(*args):
        calls["step"] += 1
        return step(*args)

    monkeypatch.setattr(module, "_input_step", counted)

    def run(compiled: bool) -> tuple[list[bytes], dict, int]:
        comp = module.Comparator(expert, config)
        if not compiled:
            comp._compiled_input = lambda frame, norm_args: None
        calls["step"] = 0
        out = []
        for i, frame in enumerate(frames):
            out += comp.update(frame)
            if i == 700:
                comp.reset_repetition()
        out += comp.finish()
        return [wire.encode_feedback(fb, send_ns=1) for fb in out], comp.stats(), calls["step"]

    fused, fused_stats, fused_calls = run(True)
    stepwise, stepwise_stats, stepwise_calls = run(False)
    assert stepwise_calls == 0
    assert len(fused) == len(stepwise) >= len(frames) - 60
    assert fused == stepwise
    assert fused_stats == stepwise_stats
    applies = config.retarget and config.placement in ("once", "repetition")   # _Kernel.compiled
    if not applies:
        assert fused_calls == 0
    else:
        assert fused_calls >= 0.7 * len(frames), fused_calls
