"""Feedback that stays true in ordinary use (issue 11, parts 0, 1 and 3), on real recordings:
experts cut out of a recording, a differently sized athlete, and the moment between repetitions.
The bundled CMU 02_05 runs on a fresh clone; the OpenCap squats and drop jumps come from ../shared."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from coach_live.engine.config import EngineConfig
from coach_live.engine.expert import Expert
from coach_live.engine.offline import run_compare
from coach_live.engine.placement import RepetitionPlacement
from coach_live.io import load_motion
from coach_live.normalize import yaw_matrix

SQUATS = "optical/opencap-subject4/{}.trc"
#: Pelvis minima of the five squats in each file (the shared data README's oracle).
MINIMA = {"squats1": (1.36, 3.93, 6.72, 9.39, 12.25), "squatsAsym1": (1.29, 4.02, 6.75, 9.43, 12.27)}


def _inside(feedback):
    """Frames compared inside a repetition (between repetitions a cue replaces the arrows)."""
    return [f for f in feedback if not f.cue]


@pytest.mark.parametrize("name,cut", [("squats1", (0.5, 2.3)),       # loose: standing, arms rising
                                      ("squats1", (0.9, 2.4)),       # starting mid-movement
                                      ("squats1", (6.0, 7.9)),       # another repetition, loose
                                      ("squatsAsym1", (0.4, 2.4)),
                                      ("squatsAsym1", (3.3, 5.2))])
def test_cut_expert_identical_frames_and_every_repetition(shared, name, cut):
    """An expert cut out of a recording, compared with the whole recording: on the very frames
    it was cut from the median largest arrow is under 2 mm and 99 % of them under 1 cm (the
    first frame or two after the restart, matched a frame off, reach 1-2 cm), all five squats
    are found, each one holding its own pelvis minimum, the cut one at the cut's boundaries."""
    motion = load_motion(shared(SQUATS.format(name)))
    expert = Expert.build(motion, "rep", start=cut[0], stop=cut[1])
    feedback, comp = run_compare(expert, motion)
    same = [f for f in _inside(feedback) if cut[0] + 0.05 <= f.time_s <= cut[1] - 0.05]
    assert len(same) >= 0.95 * (cut[1] - cut[0] - 0.1) * motion.rate_hz
    worst = np.array([float(np.nanmax(f.distance)) for f in same])
    assert worst.max() < 0.025 and np.percentile(worst, 99) < 0.01 and np.median(worst) < 0.002, \
        (worst.max(), np.percentile(worst, 99), np.median(worst))
    reps = comp.repetitions
    assert len(reps) == 5, [(r.start_s, r.end_s) for r in reps]
    for r, t_min in zip(reps, MINIMA[name]):
        assert r.start_s < t_min < r.end_s, (r.start_s, t_min, r.end_s)
    mine = [r for r in reps if r.start_s <= cut[1] and r.end_s >= cut[0]]
    assert len(mine) == 1
    # the start is where the learner leaves rest for it (up to 0.2 s before a cut made while
    # already moving) or the cut itself; the end is the cut's
    assert cut[0] - 0.2 <= mine[0].start_s <= cut[0] + 0.1 and abs(mine[0].end_s - cut[1]) <= 0.02
    # the other repetitions show the person's natural variation: a few cm, not tens
    others = np.array([float(np.nanmax(f.distance)) for f in _inside(feedback) if not cut[0] <= f.time_s <= cut[1]])
    assert np.median(others) < 0.1


TALLER = (1.15, 0.7, (2.0, 0.0, -1.0))
SHORTER = (0.85, -2.0, (-0.5, 0.2, 3.0))


@pytest.mark.parametrize("name,scale,yaw,move", [("cmu_02_05", *TALLER), ("cmu_02_05", *SHORTER),
                                                 ("opencap-subject4/DJ1.trc", *TALLER),
                                                 ("opencap-subject4/squats1.trc", *SHORTER)])
def test_scaled_turned_moved_copy_gives_no_arrows(shared, name, scale, yaw, move):
    """A taller or shorter athlete doing exactly the expert's motion (the recording scaled about
    a ground point, turned about +Y and moved, also up): every joint within 1 cm (which a yaw
    off by a degree would break at the hands); the body-size ratio found is 1 / scale.  The
    bundled CMU 02_05 both ways; the shared OpenCap trials one way each."""
    from _bundled import cmu_02_05

    motion = cmu_02_05() if name == "cmu_02_05" else load_motion(shared(f"optical/{name}"))
    expert = Expert.build(motion, "expert")
    ground = np.array([0.3, 0.0, -0.2])
    pos = ((motion.positions - ground) * scale + ground) @ yaw_matrix(yaw).T + np.array(move)
    feedback, comp = run_compare(expert, replace(motion, positions=pos))
    # the copy is one repetition; a learner standing at its end may begin the next (a restart)
    end = comp.segments[1].frame if len(comp.segments) > 1 else len(feedback)
    inside = [f for f in _inside(feedback) if f.frame < end]
    assert len(inside) >= 0.95 * len(feedback)
    assert max(float(np.nanmax(f.distance)) for f in inside) < 0.01
    # (the last repetition's own fit, a learner standing at the end paired with the start, may
    # turn the yaw by a degree or two; the size accumulates over every repetition's fit)
    assert comp.placement.scale == pytest.approx(1.0 / scale, rel=2e-3)


def test_the_same_copy_without_path_scaling_is_wrong():
    """The control for the test above: with the placement fitted once (bone lengths retargeted,
    the path not scaled) the same scaled copy of the bundled CMU 02_05 shows arrows of several
    centimetres."""
    from _bundled import cmu_02_05

    motion = cmu_02_05()
    expert = Expert.build(motion, "expert")
    pos = motion.positions * 1.15
    feedback, _ = run_compare(expert, replace(motion, positions=pos), EngineConfig(placement="once"))
    assert max(float(np.nanmax(f.distance)) for f in feedback) > 0.05


def test_shallower_squats_still_say_hips_lower(shared):
    """squatsAsym1's squats are 4-8 cm shallower than squats1's (README minima 0.72 vs 0.64-0.68 m):
    against an expert cut from squats1, the pelvis difference (expert − learner) at each of the
    five bottoms points down by about that much."""
    expert = Expert.build(load_motion(shared(SQUATS.format("squats1"))), "rep", start=0.5, stop=2.3)
    learner = load_motion(shared(SQUATS.format("squatsAsym1")))
    feedback, comp = run_compare(expert, learner)
    pelvis = comp.joints.index("pelvis")
    dys = []
    for t in MINIMA["squatsAsym1"]:
        f = min(feedback, key=lambda f: abs(f.time_s - t))
        assert not f.cue
        dys.append(f.diff[pelvis, 1])
    assert all(-0.11 < dy < -0.03 for dy in dys), dys


def _looped(motion, times=3):
    n = motion.n_frames
    return replace(motion, positions=np.concatenate([motion.positions] * times),
                   valid=np.concatenate([motion.valid] * times), times=np.arange(times * n) / motion.rate_hz)


@pytest.mark.parametrize("learner", ["DJ1", "DJAsym1"])
def test_looped_drop_jumps_have_no_flare_and_a_start_cue(shared, learner):
    """A drop jump ends on the floor 0.8 m ahead of where it starts on the box; looped, the stream
    jumps back.  Around each boundary no joint differs by more than the real difference (that of
    the same recording frame compared on its own, + 2 cm; 0 for the identical loop), the frames
    between carry a cue toward the start ('... m back and ... m higher to the start') with no
    arrow shown, the alignment restarts at the expert's start within a few frames of the jump
    back, and all three jumps are found."""
    expert = Expert.build(load_motion(shared(SQUATS.format("DJ1"))), "dj1")
    motion = load_motion(shared(SQUATS.format(learner)))
    single, _ = run_compare(expert, motion)
    real = {f.frame: float(np.nanmax(f.distance)) for f in _inside(single)}
    feedback, comp = run_compare(expert, _looped(motion))
    n = motion.n_frames
    slack = 0.001 if learner == "DJ1" else 0.02
    for boundary in (n, 2 * n):
        near = [f for f in feedback if abs(f.frame - boundary) <= 30]
        for f in _inside(near):
            assert float(np.nanmax(f.distance)) <= real[f.frame % n] + slack, (f.frame, boundary)
        cues = [f for f in near if f.cue]
        assert cues and all(not any(a.visible for a in f.arrows) for f in cues)
        assert all("back" in f.cue and "higher" in f.cue for f in cues if f.frame < boundary)
        start = min(s.frame for s in comp.segments if s.frame >= boundary - 2)
        assert start - boundary <= 3
        assert feedback[start].expert_frame <= expert.lead_in + 1
    assert len(comp.repetitions) == 3


@pytest.mark.parametrize("name", ["cmu_02_05", "squats1"])
def test_never_compared_against_a_frozen_expert(shared, name):
    """Once the match reaches the expert's last frame, no frame inside a repetition is compared
    with it for more than the few frames the lag holds: the learner moving on into the next
    repetition is between repetitions (a cue) or already aligned with the expert's start.  The
    expert: the first strike of the bundled CMU 02_05 (cut as the demo cuts it), or the first
    squat of the shared squats1."""
    if name == "cmu_02_05":
        from _bundled import cmu_02_05
        from coach_live.cli.demo import first_strike

        motion = cmu_02_05()
        start, stop = first_strike(motion.times, motion.joint("r_hand"), motion.rate_hz)
    else:
        motion, (start, stop) = load_motion(shared(SQUATS.format(name))), (0.5, 2.3)
    expert = Expert.build(motion, "rep", start=start, stop=stop)
    feedback, _ = run_compare(expert, motion)
    last = expert.n_frames - 1
    run = longest = 0
    for f in _inside(feedback):
        run = run + 1 if f.expert_frame == last else 0
        longest = max(longest, run)
    assert longest <= 5


def test_placement_fit_recovers_a_known_rigid_motion():
    """The fit on hand-made poses: a learner that is the expert turned by 30° about +Y, moved
    (1, 0.5, −2) and scaled by 1.25 about a floor point comes back onto the expert exactly."""
    rng = np.random.default_rng(4)
    joints = ("chest", "r_shoulder", "l_shoulder", "pelvis", "r_hip", "r_knee", "r_ankle", "l_hip",
              "l_knee", "l_ankle")
    expert = rng.normal(0.0, 0.3, (20, len(joints), 3)) + np.array([0.0, 1.0, 0.0])
    size = np.full(20, 0.8)
    pl = RepetitionPlacement(joints, expert, size, fit_frames=5)
    rot = yaw_matrix(np.radians(30.0))
    anchor = np.array([0.4, 0.0, 0.1])
    learner = ((expert - anchor) * 1.25 + anchor) @ rot.T + np.array([1.0, 0.5, -2.0])
    # the retargeted learner has the expert's shape at the learner's root: shape about the root
    q = learner[:, :1] + (expert - expert[:, :1]) @ rot.T
    valid = np.ones(len(joints), dtype=bool)
    pl.begin(np.eye(3), np.zeros(3), 1.0, np.full(3, np.nan))
    for i in range(5):
        pl.observe(q[i], valid, 0.8 * 1.25, i)
    assert pl.scale == pytest.approx(0.8, rel=1e-12)
    assert np.degrees(pl.theta) == pytest.approx(-30.0, abs=1e-9)
    for i in range(20):
        assert np.allclose(pl.apply(q[i]), expert[i], atol=1e-9)


def test_leg_length_is_hip_knee_ankle_averaged_over_the_legs_seen():
    """The body-size measure, batch and per-frame kernel alike, against hand-computed lengths:
    right leg 0.5 + 0.4 m, left 0.45 + 0.4 m → 0.875 m; the left knee missing → 0.9 m (right
    only); no leg seen → NaN."""
    from coach_live.model import JOINTS
    from coach_live.normalize import leg_chains, leg_length, leg_length_one

    pose = np.zeros((len(JOINTS), 3))
    for side, thigh in (("r", 0.5), ("l", 0.45)):
        pose[JOINTS.index(f"{side}_hip")] = (0.1 if side == "r" else -0.1, 1.0, 0.0)
        pose[JOINTS.index(f"{side}_knee")] = pose[JOINTS.index(f"{side}_hip")] - (0.0, thigh, 0.0)
        pose[JOINTS.index(f"{side}_ankle")] = pose[JOINTS.index(f"{side}_knee")] + (0.0, -0.24, 0.32)  # 0.4 m
    chains = leg_chains(JOINTS)
    valid = np.ones(len(JOINTS), dtype=bool)
    assert leg_length_one(pose, valid, chains) == pytest.approx(0.875) == float(leg_length(pose, valid, chains))
    valid[JOINTS.index("l_knee")] = False
    assert leg_length_one(pose, valid, chains) == pytest.approx(0.9) == float(leg_length(pose, valid, chains))
    valid[JOINTS.index("r_ankle")] = False
    assert np.isnan(leg_length_one(pose, valid, chains)) and np.isnan(leg_length(pose, valid, chains))
