"""Directive text: which arrow is said (relevance, planted feet) and how (the body frame)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from coach_live.engine import directive as directive_module
from coach_live.engine.aggregate import Aggregator
from coach_live.engine.directive import Directive, pretty_name, relevance_weights, trunk_distance
from coach_live.model import JOINTS

SQUATS = "optical/opencap-subject4/{}.trc"


def _pose(yaw_deg: float) -> np.ndarray:
    """A standing pose facing +Z (left = +X), turned by ``yaw_deg`` about Y."""
    pose = np.zeros((len(JOINTS), 3))
    for side, x in (("l", 0.2), ("r", -0.2)):
        pose[JOINTS.index(f"{side}_shoulder")] = [x, 1.4, 0.0]
        pose[JOINTS.index(f"{side}_hip")] = [x * 0.6, 0.9, 0.0]
    a = np.radians(yaw_deg)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    return pose @ rot.T, rot


def test_body_axes_follow_the_athlete():
    for yaw in (0.0, 90.0, -135.0):
        pose, rot = _pose(yaw)
        axes = Directive(JOINTS).axes(pose)
        assert np.allclose(axes[0], rot @ [0, 0, 1], atol=1e-12)      # forward
        assert np.allclose(axes[1], rot @ [1, 0, 0], atol=1e-12)      # left
        assert np.allclose(axes[2], [0, 1, 0])


def _say(name: str, pose: np.ndarray, vector, min_m: float = 0.01) -> str:
    """The directive for one visible arrow ``vector`` of joint ``name`` on ``pose``."""
    vectors = np.asarray(vector, dtype=np.float64)[None]
    matrix = np.zeros((1, len(JOINTS)))
    matrix[0, JOINTS.index(name)] = 1.0
    return Directive(JOINTS).say(0.0, pose, np.zeros((len(JOINTS), 3)), matrix, [name], vectors,
                                 np.linalg.norm(vectors, axis=1), np.ones(1, bool), min_m=min_m)


def test_text_in_body_frame_largest_first():
    for yaw in (0.0, 70.0, 180.0):
        pose, rot = _pose(yaw)
        vec = rot @ np.array([-0.03, 0.08, 0.0304])       # 3 cm right, 8 cm up, 3 cm forward
        text = _say("r_wrist", pose, vec)
        assert text == "right wrist: 8 cm higher, 3 cm forward, 3 cm to the right"


def test_small_components_left_out_and_nothing_says_nothing():
    pose, _ = _pose(0.0)
    assert _say("l_knee", pose, [0.004, -0.05, -0.02]) == "left knee: 5 cm lower, 2 cm back"
    assert _say("l_knee", pose, [0.004, -0.05, -0.02], min_m=0.03) == "left knee: 5 cm lower"
    assert _say("l_knee", pose, [0.001, 0.002, 0.0]) == ""


def test_names():
    assert pretty_name("r_upper_arm") == "right upper arm"
    assert pretty_name("torso") == "torso"


def test_relevance_weights_by_distance_from_the_trunk():
    """Hand-written distances in bones from the trunk (chest, shoulders, pelvis, hips) and their
    weights 0.8 ** distance."""
    want = {"chest": 0, "r_shoulder": 0, "pelvis": 0, "l_hip": 0, "head": 1, "r_elbow": 1, "l_knee": 1,
            "l_wrist": 2, "r_ankle": 2, "r_hand": 3, "l_heel": 3, "r_toe": 3}
    assert {j: trunk_distance(j) for j in want} == want
    w = dict(zip(JOINTS, relevance_weights(JOINTS)))
    assert w["pelvis"] == 1.0 and w["head"] == pytest.approx(0.8)
    assert w["r_wrist"] == pytest.approx(0.64) and w["l_toe"] == pytest.approx(0.512)


def _frame(diffs: dict[str, list[float]], *, level: str = "joint", sensitivity: float = 0.0,
           enabled: dict | None = None) -> tuple:
    """(pose, diff, aggregator) with the given per-joint differences and zero elsewhere."""
    pose = _pose(0.0)[0]
    diff = np.zeros((len(JOINTS), 3))
    for name, d in diffs.items():
        diff[JOINTS.index(name)] = d
    return pose, diff, Aggregator(JOINTS, level=level, sensitivity_m=sensitivity, enabled=enabled)


def _said(pose, diff, agg, directive=None, time_s=0.0, expert_vel=None, min_m=0.01) -> str:
    origin, vector, visible, length = agg.arrays(pose, diff)
    d = directive or Directive(JOINTS)
    ev = np.zeros((len(JOINTS), 3)) if expert_vel is None else expert_vel
    return d.say(time_s, pose, ev, agg.matrix, agg.names, vector, length, visible, min_m=min_m)


def test_hips_before_a_slightly_larger_wrist_difference():
    """5 cm at the right hip (weight 1) against the right wrist (weight 0.64): the hip is named
    while the wrist is below 5 / 0.64 = 7.8 cm, the wrist from there on."""
    assert _said(*_frame({"r_hip": [0, 0.05, 0], "r_wrist": [0, -0.07, 0]})) == "right hip: 5 cm higher"
    assert _said(*_frame({"r_hip": [0, 0.05, 0], "r_wrist": [0, -0.08, 0]})) == "right wrist: 8 cm lower"
    # a toe (0.512) needs more than 9.8 cm to beat 5 cm at the hip
    assert _said(*_frame({"r_hip": [0, 0.05, 0], "r_toe": [0, 0.095, 0]})) == "right hip: 5 cm higher"


def test_groups_are_weighted_by_their_joints_and_named_at_the_level():
    """Segment level: hips (two trunk joints, weight 1) 4 cm against the right forearm (elbow 0.8 and
    wrist 0.64 → 0.72) 5 cm: 4 > 3.6, the hips are named; at 6 cm (4.32) the forearm."""
    hips = {"r_hip": [0.04, 0, 0], "l_hip": [0.04, 0, 0]}
    for cm, said in ((5, "hips: 4 cm to the left"), (6, "right forearm: 6 cm higher")):
        fore = {"r_elbow": [0, cm / 100, 0], "r_wrist": [0, cm / 100, 0]}
        assert _said(*_frame({**hips, **fore}, level="segment")) == said
    assert _said(*_frame({"r_elbow": [0, 0.12, 0]}, level="limb")) == "right arm: 3 cm higher"  # 12 cm / 4 joints


def test_only_arrows_drawn_are_said():
    """Sensitivity above every arrow: nothing; a hidden joint is never named, nor counted in its
    groups.  Left wrist 44 cm down, right knee 20 cm forward."""
    diffs = {"l_wrist": [0, -0.44, 0], "r_knee": [0, 0, 0.2]}
    assert _said(*_frame(diffs)) == "left wrist: 44 cm lower"
    assert _said(*_frame(diffs, sensitivity=0.5)) == ""
    assert _said(*_frame(diffs, sensitivity=0.3)) == "left wrist: 44 cm lower"
    assert _said(*_frame(diffs, enabled={"l_wrist": False})) == "right knee: 20 cm forward"
    # segments: left forearm 22 cm × 0.72 = 15.8 beats left hand 22 × 0.576 and right thigh 10 × 0.9
    assert _said(*_frame(diffs, level="segment")) == "left forearm: 22 cm lower"
    # wrist hidden: forearm and hand keep only their zero joints; right thigh (0.9) beats shank (0.72)
    assert _said(*_frame(diffs, level="segment", enabled={"l_wrist": False})) == "right thigh: 10 cm forward"
    assert _said(*_frame(diffs, level="segment", sensitivity=0.3)) == ""


def _feet_stream(n: int, learner_foot_speed: float, expert_foot_speed: float, rate: float = 100.0):
    """Frames of a standing learner whose left foot is turned out: heel and toe 20 cm off the
    expert's (the ankle not), and whose right wrist is 6 cm low; the foot joints (ankle, heel,
    toe) move at the given speeds along X."""
    pose0 = _pose(0.0)[0]
    foot = [JOINTS.index(f"l_{p}") for p in ("ankle", "heel", "toe")]
    for k in range(n):
        pose = pose0.copy()
        pose[foot, 0] += learner_foot_speed * k / rate
        diff = np.zeros((len(JOINTS), 3))
        diff[foot[1:]] = [0.2, 0.0, 0.0]
        diff[JOINTS.index("r_wrist")] = [0.0, 0.06, 0.0]
        ev = np.zeros((len(JOINTS), 3))
        ev[foot, 0] = expert_foot_speed
        yield k / rate, pose, diff, ev


def _stream_texts(level: str, learner_speed: float, expert_speed: float, n: int = 30,
                  sensitivity: float = 0.03) -> list[str]:
    agg = Aggregator(JOINTS, level=level, sensitivity_m=sensitivity)
    d = Directive(JOINTS)
    return [_said(pose, diff, agg, d, t, ev) for t, pose, diff, ev in _feet_stream(n, learner_speed, expert_speed)]


@pytest.mark.parametrize("level,foot,other", [
    ("joint", "left heel: 20 cm to the left", "right wrist: 6 cm higher"),     # 0.512·20 = 10.2 > 0.64·6
    ("segment", "left foot: 13 cm to the left", "right forearm: 3 cm higher")])  # 0.555·13.3 > 0.72·3
def test_a_planted_foot_offset_is_not_the_directive(level, foot, other):
    """Both feet still: the turned-out foot, though the most relevant arrow (it is named as soon
    as the expert's foot moves), is passed over — on the first frame too, where the learner has
    no speed yet, because the expert's foot is still."""
    assert _stream_texts(level, 0.0, 0.5) == [foot] * 30
    assert _stream_texts(level, 0.0, 0.0) == [other] * 30
    assert _stream_texts(level, 0.0, 0.0, sensitivity=0.07) == [""] * 30    # the only arrow left: still not said


@pytest.mark.parametrize("learner_speed,expert_speed,first", [
    (0.5, 0.0, "right wrist: 6 cm higher"), (0.2, 0.0, "right wrist: 6 cm higher"),
    (0.0, 0.5, "left heel: 20 cm to the left"), (0.0, 0.2, "left heel: 20 cm to the left")])
def test_a_foot_that_moves_in_either_is_a_correction(learner_speed, expert_speed, first):
    """0.5 and 0.2 m/s are above the 0.15 m/s of a planted foot; on the first frame only the
    expert's speed is known."""
    texts = _stream_texts("joint", learner_speed, expert_speed)
    assert texts == [first] + ["left heel: 20 cm to the left"] * 29


def test_a_leg_is_no_foot():
    """At limb level the leg arrow averages hip, knee and the foot: it is not passed over."""
    assert _stream_texts("limb", 0.0, 0.0) == ["left leg: 8 cm to the left"] * 30     # 2 of 5 joints × 20 cm


def _planted_reference(fbs: list) -> np.ndarray:
    """(T, J) planted flags of a stream of Feedback at constant 0.01 s steps, by scipy ``lfilter``:
    the exponential smoothing y_k = y_{k−1} + a (x_k − y_{k−1}), a = dt / (τ + dt), of the learner's
    backward-difference velocity (from frame 1, started at its first value) and of the expert's
    velocity (started at frame 0's); frame 0 has no learner speed: the expert's alone decides."""
    learner = np.array([f.learner for f in fbs])
    ev = np.array([f.expert_velocity for f in fbs])
    dt = 0.01
    assert np.allclose(np.diff([f.time_s for f in fbs]), dt)
    a = dt / (directive_module.STILL_SMOOTHING_S + dt)
    lv = np.diff(learner, axis=0) / dt
    lv_s = np.concatenate([lv[:1], lfilter([a], [1, a - 1], lv[1:], axis=0, zi=(1 - a) * lv[:1])[0]])
    ev_s = lfilter([a], [1, a - 1], ev[1:], axis=0, zi=(1 - a) * ev[:1])[0]
    thr = directive_module.PLANTED_SPEED_MPS
    still = (np.linalg.norm(lv_s, axis=2) < thr) & (np.linalg.norm(ev_s, axis=2) < thr)
    return np.concatenate([np.linalg.norm(ev[:1], axis=2) < thr, still])


@pytest.fixture(scope="module")
def squat_feedback():
    """squatsAsym1 (learner) against squats1 (expert), the whole stream through the Comparator."""
    from conftest import shared_file
    from coach_live.engine.expert import Expert
    from coach_live.engine.offline import compare_motion
    from coach_live.io import load_motion

    expert = Expert.build(load_motion(shared_file(SQUATS.format("squats1"))), "squats1")
    return compare_motion(expert, load_motion(shared_file(SQUATS.format("squatsAsym1"))))


def test_planted_flags_equal_an_exponential_filter_on_real_data(squat_feedback):
    """The still flags on a real squat (the learner's normalised joints, the expert's velocity at
    the aligned frame) equal the independent ``lfilter`` reference."""
    fbs = squat_feedback[:600]
    want = _planted_reference(fbs)
    d = Directive(fbs[0].joints)
    agg = Aggregator(fbs[0].joints)
    got = []
    for f in fbs:
        origin, vector, visible, length = agg.arrays(f.learner, f.diff)
        d.say(f.time_s, f.learner, f.expert_velocity, agg.matrix, agg.names, vector, length, visible)
        got.append(d.planted.copy())
    assert np.array_equal(np.array(got), want)
    feet = [i for i, j in enumerate(fbs[0].joints) if j.split("_", 1)[-1] in ("ankle", "heel", "toe")]
    assert want[:, feet].mean() > 0.8                                     # squatting: the feet stay put


def test_real_squats_name_the_movement_not_the_stance(squat_feedback):
    """squatsAsym1 against squats1: the learner's feet sit a few cm off the expert's all along.
    Of the arrows drawn (joint level), the longest is a foot joint in a third of the frames or
    more, and by relevance alone (hand-written weights, no planted-foot rule) in a tenth or more;
    the engine names a foot in under 5 % of them (where a foot moves)."""
    weight = {0: 1.0, 1: 0.8, 2: 0.64, 3: 0.512}
    fbs = [f for f in squat_feedback if f.directive or any(a.visible for a in f.arrows)]
    joints = fbs[0].joints
    w = np.array([weight[trunk_distance(j)] for j in joints])
    foot = {j for j in joints if j.split("_", 1)[-1] in ("ankle", "heel", "toe")}

    def share(names) -> float:
        return sum(n in foot for n in names) / len(fbs)

    longest = [joints[int(np.argmax(np.where(f.arrows.visible, f.distance, -1.0)))] for f in fbs]
    relevant = [joints[int(np.argmax(np.where(f.arrows.visible, f.distance * w, -1.0)))] for f in fbs]
    by_name = {pretty_name(j): j for j in joints}
    said = [by_name.get(f.directive.split(":")[0], "") for f in fbs]
    assert share(longest) > 0.33 and share(relevant) > 0.1
    assert share(said) < 0.05
    assert sum(bool(f.directive) for f in fbs) > 0.9 * len(fbs)
