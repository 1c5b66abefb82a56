"""Calibration for real people: still-period detection, heading from knee flexion, the offline
solver and the live Xbus driver on one code path.

The suit tests synthesise sensors from the bundled CMU basketball dribble-and-shoot (120 Hz; the
player crouches to dribble and jumps to shoot, so both knees bend twice past 60°) with every
sensor, the pelvis's included, strapped on at a random orientation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import shared_file
from coach_live.errors import ConfigError
from coach_live.inertial.body import Body, template_offsets
from coach_live.inertial.calibration import (FINAL, PROVISIONAL, WAITING, NoStillPeriodError, StillDetector,
                                             SuitCalibrator, angular_speed, find_still_window, solve_recording)
from coach_live.inertial.rotations import (ENU_TO_YUP, matrix_to_quat, quat_mul, rot_y, rotvec_to_matrix)
from coach_live.inertial.suit import parse_suit
from coach_live.io import load_motion
from simulators.imu_synth import LOWER_BODY_8, random_mounts, synthesize

RATE = 120.0                                  # the CMU recording's rate
IDS = {s: s for s in LOWER_BODY_8}


@pytest.fixture(scope="module")
def rec():
    return load_motion(shared_file("optical/cmu/cmu_dribble_shoot_basketball.c3d"))


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def _knee_flexion_deg(motion, side: str) -> np.ndarray:
    hip, knee, ankle = (motion.joint(f"{side}_{j}") for j in ("hip", "knee", "ankle"))
    u, v = hip - knee, ankle - knee
    cos = np.sum(u * v, 1) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)
    return 180.0 - np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _pelvis_relative_error(motion, body: Body, target) -> np.ndarray:
    """(T, measured joints) distance between ``motion`` and ``target``, both taken from the pelvis."""
    idx = [target.joints.index(j) for j in body.joints]
    a, b = motion.positions, target.positions[:, idx]
    p = body.joints.index("pelvis")
    return np.linalg.norm((a - a[:, [p]]) - (b - b[:, [p]]), axis=-1)[:, ~body.estimated]


def _quats(syn) -> dict[str, np.ndarray]:
    return {s: syn.recordings[s].quat for s in LOWER_BODY_8}


# ------------------------------------------------------------------ the must-show test

def test_the_recording_bends_both_knees(rec):
    """The premise of the suit tests: the bundled recording flexes each knee twice past 60°."""
    for side in "rl":
        flex = _knee_flexion_deg(rec, side)
        assert flex.max() > 60.0
        above = flex > 45.0
        assert np.count_nonzero(above[1:] & ~above[:-1]) >= 2      # two separate bends


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_randomly_mounted_suit_gives_the_true_chain_within_1cm(rec, seed):
    mounts = random_mounts(LOWER_BODY_8, seed)
    syn = synthesize(rec, mounts=mounts)
    body = Body(syn.offsets, IDS)
    motion, report = solve_recording(syn.recordings["pelvis"].times, _quats(syn), body)
    assert report["phase"] == FINAL and report["heading_source"] == "movement"
    assert report["still_window"] == {"start_index": 0, "end_index": 240, "start_s": 0.0, "end_s": 2.0}
    # measured 1.14° off the N-pose's true heading (177.73°): the CMU knees are no perfect hinges
    assert abs(_wrap_deg(report["heading_deg"] - math.degrees(syn.heading))) < 2.0
    assert report["evidence"]["bends"] >= 4
    # with hindsight every frame has the final heading: within 1 cm of the noise-free chain
    # (the rigid body moved by the recording's own segment frames, true mountings, true heading)
    err = _pelvis_relative_error(motion, body, syn.rigid)
    assert err.shape[0] == len(syn.rigid.times) and motion.valid.all()
    assert err.max() < 0.01
    # and it can fail: the pelvis mounting rule on the same randomly mounted sensors
    wrong, rep = solve_recording(syn.recordings["pelvis"].times, _quats(syn), body, heading="pelvis")
    assert rep["heading_source"] == "pelvis"
    assert _pelvis_relative_error(wrong, body, syn.rigid).max() > 0.03


def test_mountings_do_not_change_the_solution(rec):
    """The heading and the joint centres depend on the motion only, not on how the sensors sit."""
    out = []
    for seed in (5, 6):
        syn = synthesize(rec, mounts=random_mounts(LOWER_BODY_8, seed))
        out.append(solve_recording(syn.recordings["pelvis"].times, _quats(syn), Body(syn.offsets, IDS)))
    (m0, r0), (m1, r1) = out
    assert r0["heading_deg"] == pytest.approx(r1["heading_deg"], abs=1e-6)
    assert np.abs(m0.positions - m1.positions).max() < 1e-9


# ------------------------------------------------------------------ heading sign, by hand

def _hinge_leg(heading_deg: float, flexes_backwards: bool, sides: str = "r", bends: int = 4,
               rate: float = 100.0, peak_deg: float = 60.0):
    """Pelvis and thighs still, each shank flexing about the performer's right: 2.5 s still, then
    ``bends`` knee bends of ``peak_deg`` (2 s each).  Sensors sit at random mountings.  Returns (times,
    segment→(T,4) ENU quaternions)."""
    h = rot_y(math.radians(heading_deg))
    right, backwards = h @ [1.0, 0.0, 0.0], h @ [0.0, 0.0, 1.0]
    t = np.arange(round((2.5 + 2.0 * bends) * rate) + 1) / rate
    flex = np.where(t < 2.5, 0.0, math.radians(peak_deg / 2.0) * (1.0 - np.cos(np.pi * (t - 2.5))))
    sign = -1.0 if flexes_backwards else 1.0
    shank = np.array([h @ rotvec_to_matrix(np.array([sign * f, 0.0, 0.0])) for f in flex])
    # the sign pinned by geometry, not by the code under test: where does the ankle go?
    ankle = np.einsum("tij,j->ti", shank, [0.0, -0.42, 0.0])
    bent = int(np.argmax(flex))
    assert abs(ankle[bent] @ right) < 1e-12
    assert (ankle[bent] @ backwards > 0.4 * math.sin(math.radians(peak_deg))) == flexes_backwards
    mounts = random_mounts(("pelvis", "thigh", "shank"), 99)
    still = lambda m: matrix_to_quat(np.tile(ENU_TO_YUP.T @ h @ m, (len(t), 1, 1)))  # noqa: E731
    quats = {"pelvis": still(mounts["pelvis"])}
    for sd in sides:
        quats[f"{sd}_thigh"] = still(mounts["thigh"])
        quats[f"{sd}_shank"] = matrix_to_quat(ENU_TO_YUP.T @ shank @ mounts["shank"])
    return t, quats


def _leg_body(sides: str = "r") -> Body:
    segs = ["pelvis"] + [f"{sd}_{p}" for sd in sides for p in ("thigh", "shank")]
    return Body(template_offsets(), {s: s for s in segs})


def _frame(quats: dict[str, np.ndarray], k: int) -> dict[str, np.ndarray]:
    return {s: q[k] for s, q in quats.items()}


@pytest.mark.parametrize("heading_deg", [30.0, -120.0])
def test_heading_from_a_hand_built_knee_bending_backwards(heading_deg):
    t, quats = _hinge_leg(heading_deg, flexes_backwards=True)
    _, report = solve_recording(t, quats, _leg_body())
    assert report["heading_source"] == "movement" and report["phase"] == FINAL
    assert abs(_wrap_deg(report["heading_deg"] - heading_deg)) < 1.0
    knee = report["evidence"]["knees"]["r_knee"]
    assert knee["bends"] == 4 and knee["peak_deg"] == pytest.approx(60.0, abs=0.01)
    assert knee["spread_deg"] < 0.01                   # a perfect hinge: one axis


def test_a_knee_bending_forwards_gives_the_opposite_heading():
    t, quats = _hinge_leg(30.0, flexes_backwards=False)
    _, report = solve_recording(t, quats, _leg_body())
    assert abs(_wrap_deg(report["heading_deg"] - 30.0)) > 179.0


def test_both_knees_flex_with_the_same_sign():
    t, quats = _hinge_leg(30.0, flexes_backwards=True, sides="rl")
    _, report = solve_recording(t, quats, _leg_body("rl"))
    knees = report["evidence"]["knees"]
    assert knees["r_knee"]["heading_deg"] == pytest.approx(30.0, abs=1e-6)
    assert knees["l_knee"]["heading_deg"] == pytest.approx(30.0, abs=1e-6)
    assert report["evidence"]["bends"] == 4 and knees["r_knee"]["bends"] == 2     # two knee bends suffice


def test_the_heading_waits_for_four_bends():
    t, quats = _hinge_leg(30.0, flexes_backwards=True)
    stage = SuitCalibrator(_leg_body())
    phases = [stage.update(float(tk), _frame(quats, k)) for k, tk in enumerate(t)]
    assert t[phases.index(PROVISIONAL)] == pytest.approx(2.0)       # 2 s still from the first sample
    final = phases.index(FINAL)
    # the fourth bend is complete when the knee straightens below 15° (1 − cos φ < ½, 5/3 s in)
    assert t[final] == pytest.approx(2.5 + 3 * 2.0 + 5.0 / 3.0, abs=0.011)
    assert phases[final - 1] == PROVISIONAL
    # three bends are not enough: the heading stays provisional and says what to do
    t3, quats3 = _hinge_leg(30.0, flexes_backwards=True, bends=3)
    stage = SuitCalibrator(_leg_body())
    for k, tk in enumerate(t3):
        stage.update(float(tk), _frame(quats3, k))
    st = stage.status()
    assert st["phase"] == PROVISIONAL and st["heading_source"] == "pelvis"
    assert "walk a few steps or do two knee bends (3 of 4 bends)" in st["note"]


def test_status_before_any_knee_flexion_reports_no_heading_yet():
    """The live drivers report the stage's status every second, also while the performer still
    stands after the pose: no flexion yet, no evidence angles (once a crash: the heading of an
    empty sum)."""
    t, quats = _hinge_leg(30.0, flexes_backwards=True)
    stage = SuitCalibrator(_leg_body("r"))
    for k in range(int(2.4 * 100)):                  # the still pose and a little more, no bend yet
        stage.update(float(t[k]), _frame(quats, k))
    st = stage.status()
    assert st["phase"] == PROVISIONAL and st["evidence"]["bends"] == 0
    assert st["evidence"]["heading_deg"] is None and st["evidence"]["knee_disagreement_deg"] is None


def test_knees_that_bend_opposite_ways_give_no_heading():
    """Right knee flexing backwards, left forwards (e.g. one leg's sensors swapped): each knee is
    a perfect hinge, but no one heading fits both; the stage stays provisional and says why."""
    t, right = _hinge_leg(30.0, flexes_backwards=True, sides="r")
    _, left = _hinge_leg(30.0, flexes_backwards=False, sides="l")
    quats = {**right, "l_thigh": left["l_thigh"], "l_shank": left["l_shank"]}
    _, report = solve_recording(t, quats, _leg_body("rl"))
    assert report["phase"] == PROVISIONAL and report["heading_source"] == "pelvis"
    assert report["evidence"]["bends"] == 8
    assert report["evidence"]["knee_disagreement_deg"] == pytest.approx(180.0, abs=0.01)
    assert "180 deg apart" in report["note"] and "mapped" in report["note"]


def test_a_knee_that_never_completes_a_bend_does_not_steer_the_heading():
    """The right knee bends four times facing 30°; the left only flexes to 12° about another axis
    (never a bend): the heading is the right knee's, not halfway to the left's."""
    t, right = _hinge_leg(30.0, flexes_backwards=True, sides="r")
    _, left = _hinge_leg(80.0, flexes_backwards=True, sides="l", peak_deg=12.0)
    quats = {**right, "l_thigh": left["l_thigh"], "l_shank": left["l_shank"]}
    _, report = solve_recording(t, quats, _leg_body("rl"))
    assert report["phase"] == FINAL and report["evidence"]["knees"]["l_knee"]["bends"] == 0
    assert abs(_wrap_deg(report["heading_deg"] - 30.0)) < 1.0


# ------------------------------------------------------------------ still detection

def _turning(t: np.ndarray, moving: np.ndarray, rate_rad_s: float, n: int = 3) -> np.ndarray:
    """(T,n,4) sensors each turning at ``rate_rad_s`` about its own axis while ``moving``."""
    dt = np.diff(t, prepend=t[0])
    angle = np.cumsum(np.where(moving, rate_rad_s, 0.0) * dt)
    axes = np.eye(3)[:n] + 0.2
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return np.stack([matrix_to_quat(rotvec_to_matrix(angle[:, None] * a)) for a in axes], axis=1)


def test_a_still_period_after_motion_is_found_where_it_starts():
    k = np.arange(500)
    t = k / 100.0
    q = _turning(t, k <= 150, 1.3)                    # turns until 1.5 s, then still
    w = find_still_window(t, q, 2.0)
    # the frame 0.01 s before the stop is within 0.2 rad/s × 0.1 s of the still orientation
    assert w.start_s == pytest.approx(1.49, abs=1e-9) and w.start_index == 149
    assert w.end_s == pytest.approx(3.49, abs=1e-9) and w.end_index == 349
    assert w.duration_s == pytest.approx(2.0)


def test_no_still_period_is_a_one_line_error_with_the_longest_stretch():
    k = np.arange(1000)
    t = k / 100.0
    q = _turning(t, ~((k % 200 > 100) & (k % 200 <= 180)), 1.3)       # 0.8 s pauses
    with pytest.raises(NoStillPeriodError) as exc:
        find_still_window(t, q, 2.0)
    msg = str(exc.value)
    assert "\n" not in msg and isinstance(exc.value, ConfigError)
    assert "lasted 0.82 s" in msg and "stand still in the N-pose for 2 s" in msg
    # the offline solver says the same
    body = Body(template_offsets(), {"pelvis": "a", "r_thigh": "b", "r_shank": "c"})
    with pytest.raises(NoStillPeriodError, match="lasted 0.82 s"):
        solve_recording(t, dict(zip(("pelvis", "r_thigh", "r_shank"), np.moveaxis(q, 1, 0))), body)


def _standing(t: np.ndarray, n: int, jitter_rad: float, seed: int = 3) -> np.ndarray:
    """(T,n,4) sensors of a person standing: 0.5° sway at 0.2–0.4 Hz plus white orientation noise."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        f, ax = rng.uniform(0.2, 0.4), rng.normal(size=3)
        sway = math.radians(0.5) * np.sin(2 * np.pi * f * t)[:, None] * ax / np.linalg.norm(ax)
        base = rotvec_to_matrix(rng.normal(size=3))
        out.append(matrix_to_quat(base @ rotvec_to_matrix(sway + rng.normal(0, jitter_rad, (len(t), 3)))))
    return np.stack(out, axis=1)


def test_realistic_jitter_does_not_break_detection():
    t = np.arange(300) / 100.0
    q = _standing(t, 8, math.radians(0.1))
    # speeds over the 0.1 s baseline are of the size real standing shows (0.01–0.05 rad/s; the
    # bundled-corpus MTw recording's standing seconds read at most 0.005–0.06 per sensor)
    speed = angular_speed(q[:-10], q[10:], 0.1)
    assert 0.01 < np.median(speed) < 0.05 and 0.1 < speed.max() < 0.15
    w = find_still_window(t, q, 2.0)
    assert (w.start_s, w.end_s) == (0.0, pytest.approx(2.0))
    # what the baseline buys: successive samples (0.01 s) read the same jitter as motion
    det = StillDetector(2.0, lag_s=0.01)
    assert all(det.update(float(tk), qk) is None for tk, qk in zip(t, q))
    assert det.longest_s < 0.2


def test_a_missing_sensor_breaks_the_still_stretch():
    t = np.arange(400) / 100.0
    q = _standing(t, 3, math.radians(0.05))
    q[120, 1] = np.nan                                            # one dropped sample at 1.2 s
    w = find_still_window(t, q, 2.0)
    assert w.start_index == 121 and w.start_s == pytest.approx(1.21)


# ------------------------------------------------------------------ stage, sources, config

def test_explicit_heading_and_the_pelvis_fallback_are_final_at_once():
    t, quats = _hinge_leg(30.0, flexes_backwards=True)
    _, report = solve_recording(t, quats, _leg_body(), heading=math.radians(-45.0))
    assert report["heading_source"] == "config" and report["heading_deg"] == pytest.approx(-45.0)
    assert report["final_s"] == pytest.approx(2.0, abs=0.011) and report["evidence"] is None
    # the same from a suit config (degrees there), whose keys are the solver's defaults
    suit = parse_suit({"suit": {"heading": -45, "calibration_s": 1.0},
                       "sensors": {"pelvis": {}, "r_thigh": {}, "r_shank": {}}})
    _, report = solve_recording(t, quats, suit)
    assert report["heading_source"] == "config" and report["heading_deg"] == pytest.approx(-45.0)
    assert report["still_window"]["end_s"] == pytest.approx(1.0)
    # one sensor: no thigh+shank pair, so the pelvis rule (its +x is the performer's right)
    one = Body(template_offsets(), {"pelvis": "p"})
    tilt = rotvec_to_matrix(np.array([0.3, 0.0, 0.0]))          # tilted about +x only: the rule holds
    q = matrix_to_quat(ENU_TO_YUP.T @ rot_y(math.radians(70.0)) @ tilt)
    _, report = solve_recording(t, {"pelvis": np.tile(q, (len(t), 1))}, one)
    assert report["heading_source"] == "pelvis" and report["heading_deg"] == pytest.approx(70.0)
    assert "no thigh+shank pair" in report["note"]


def test_recalibrate_waits_for_a_new_still_period_and_reset_heading_still_works():
    t, quats = _hinge_leg(30.0, flexes_backwards=True, sides="rl")
    body = _leg_body("rl")
    stage = SuitCalibrator(body)
    for k, tk in enumerate(t):
        stage.update(float(tk), _frame(quats, k))
    assert stage.phase == FINAL and stage.status()["heading_deg"] == pytest.approx(30.0, abs=1e-6)
    assert stage.epoch == 2                                          # provisional, then final
    stage.recalibrate()
    assert stage.phase == WAITING and not body.calibrated           # no frames of the old calibration
    assert stage.status()["still_window"] is None
    # the performer turns to face 100°, stands still and bends the knees again
    t2, quats2 = _hinge_leg(100.0, flexes_backwards=True, sides="rl")
    for k, tk in enumerate(t2):
        stage.update(float(tk) + 20.0, _frame(quats2, k))
    st = stage.status()
    assert st["phase"] == FINAL and st["heading_deg"] == pytest.approx(100.0, abs=1e-6)
    assert st["still_window"]["start_s"] == pytest.approx(20.0) and st["epoch"] == 4
    # the same joint centres as a body told the heading outright
    told, _ = solve_recording(t2, quats2, _leg_body("rl"), heading=math.radians(100.0))
    assert np.allclose(body.solve(_frame(quats2, 400)), told.positions[400], atol=1e-9)
    # heading drift (every sensor turned 0.2 rad about up) is removed on demand
    turn = matrix_to_quat(rotvec_to_matrix(np.array([0.0, 0.0, 0.2])))
    drifted = {s: quat_mul(turn, q) for s, q in _frame(quats2, 0).items()}
    assert not np.allclose(body.solve(drifted), told.positions[0], atol=1e-3)
    body.reset_heading(drifted)
    assert np.allclose(body.solve(drifted), told.positions[0], atol=1e-9)


def test_a_missing_sensor_makes_its_joints_invalid_not_the_frame(rec):
    syn = synthesize(rec, mounts=random_mounts(LOWER_BODY_8, 4))
    body = Body(syn.offsets, IDS)
    t = syn.recordings["pelvis"].times
    full, _ = solve_recording(t, _quats(syn), body)
    gappy = _quats(syn)
    gappy["r_shank"] = gappy["r_shank"].copy()
    gappy["r_shank"][600:610] = np.nan
    motion, report = solve_recording(t, gappy, body)
    lost = [body.joints.index(j) for j in ("r_ankle", "r_heel", "r_toe")]
    kept = [k for k in range(len(body.joints)) if k not in lost]
    assert not motion.valid[600:610][:, lost].any() and np.isnan(motion.positions[600:610][:, lost]).all()
    assert motion.valid[600:610][:, kept].all() and motion.valid[:600].all() and motion.valid[610:].all()
    assert np.allclose(motion.positions[:, kept], full.positions[:, kept], atol=1e-12)
    assert report["valid_fraction"] == pytest.approx(1.0 - 30 / motion.valid.size)


def test_suit_keys_for_heading_and_stillness_are_checked():
    base = {"sensors": {"pelvis": {}}}
    suit = parse_suit({"suit": {"heading": 30, "still_rad_s": 0.15}, **base})
    assert suit.heading_rule() == pytest.approx(math.radians(30.0)) and suit.still_rad_s == 0.15
    assert parse_suit({"suit": {"heading": "pelvis"}, **base}).heading_rule() == "pelvis"
    assert parse_suit(base).heading_rule() == "movement"
    with pytest.raises(ConfigError, match="heading 'north'.*'movement' or 'pelvis'"):
        parse_suit({"suit": {"heading": "north"}, **base})
    with pytest.raises(ConfigError, match="heading True"):
        parse_suit({"suit": {"heading": True}, **base})
    with pytest.raises(ConfigError, match="still_rad_s .* positive"):
        parse_suit({"suit": {"still_rad_s": 0}, **base})
    with pytest.raises(ConfigError, match="still_rad_s"):
        parse_suit({"suit": {"still_rad_s": "low"}, **base})
    stage = SuitCalibrator.from_suit(suit, suit.body())
    assert stage.heading_rule == pytest.approx(math.radians(30.0)) and stage.still_rad_s == 0.15


# ------------------------------------------------------------------ live driver = offline solver

def test_xbus_driver_gives_the_offline_solution(rec, tmp_path):
    from _xbus_util import run_chain

    syn = synthesize(rec, mounts=random_mounts(LOWER_BODY_8, 11))
    body = Body(syn.offsets, IDS)
    frames, driver, sims = run_chain([syn.recordings[s] for s in LOWER_BODY_8], body, tmpdir=str(tmp_path),
                                     speed=4.0)
    assert all(s.finished for s in sims) and driver.stats.lost == 0
    live = driver.status()["calibration"]
    offline, report = solve_recording(syn.recordings["pelvis"].times, _quats(syn), Body(syn.offsets, IDS))
    assert live["still_window"] == report["still_window"]
    assert live["heading_source"] == "movement" and live["heading_deg"] == pytest.approx(report["heading_deg"],
                                                                                         abs=1e-3)
    assert live["final_s"] == pytest.approx(report["final_s"], abs=1e-3)    # device clock: 0.1 ms ticks
    k = np.array([int(round(f.time_s * RATE)) for f in frames])
    pos = np.array([f.positions for f in frames])
    after = k > round(live["final_s"] * RATE)
    assert after.sum() > 200
    # float32 on the wire: the same joint centres to a tenth of a millimetre
    assert np.abs(pos[after] - offline.positions[k[after]]).max() < 1e-4
    # before the heading came from the knees, the live frames had the provisional one
    early = (k > 240) & ~after
    assert np.abs(pos[early] - offline.positions[k[early]]).max() > 0.01


def _one_sensor_samples(t: np.ndarray, moving: np.ndarray) -> list:
    from coach_live.model import ImuSample

    q = _turning(t, moving, 1.3, n=1)[:, 0]
    return [ImuSample("imu", float(tk), 0, quat=qk) for tk, qk in zip(t, q)]


def test_hid_suit_frames_wait_for_stillness_and_recalibrate(tmp_path):
    from drivers.hid_imu import SuitFrames

    suit = tmp_path / "one.toml"
    suit.write_text('[suit]\nname = "one"\ncalibration_s = 0.5\n\n[sensors.pelvis]\nid = "imu"\n')
    consumer = SuitFrames(str(suit), "imu", "p1")
    k = np.arange(400)
    samples = _one_sensor_samples(k / 100.0, k <= 100)              # turns for 1 s, then still
    frames = consumer(samples)
    # the still stretch starts at 0.99 s and is long enough at 1.49 s: the first frame
    assert frames[0].time_s == pytest.approx(1.49) and len(frames) == 400 - 149
    st = consumer.calibrator.status()
    assert st["heading_source"] == "pelvis" and "no thigh+shank pair" in st["note"]
    consumer.calibrator.recalibrate()
    more = consumer(_one_sensor_samples(4.0 + k / 100.0, k <= 100))
    assert more[0].time_s == pytest.approx(5.49)                    # a new still period first


def test_xbus_recalibrate_stops_frames_until_a_new_still_period(tmp_path):
    """A pelvis MTi turning for 1 s, still for 1 s, turning, still...: frames start 0.5 s into
    the first still second; after recalibrate() none come until a new 0.5 s still stretch, counted
    from the first sample after the request, has passed."""
    import time

    from drivers.xbus.device import MtiDevice
    from drivers.xbus.driver import XbusDriver
    from simulators.imu_synth import ImuRecording
    from simulators.xbus.virtual import VirtualMti

    k = np.arange(1200)
    t = k / 100.0
    q = _turning(t, (k % 200) <= 100, 1.3, n=1)[:, 0]
    rec = ImuRecording("pelvis", t, np.tile([0.0, 0.0, 9.81], (len(t), 1)), np.zeros((len(t), 3)), None, q)
    sim = VirtualMti(rec, link=str(tmp_path / "mti"), speed=2.0)
    sim.start()
    driver = XbusDriver([MtiDevice(sim.path, "pelvis")], Body(template_offsets(), {"pelvis": "pelvis"}),
                        calibration_s=0.5)
    frames: list = []
    after: list = []
    try:
        driver.connect()
        deadline = time.monotonic() + 30
        while (not frames or frames[-1].time_s < 2.2) and time.monotonic() < deadline:
            frames += driver.read(0.05)
        driver.recalibrate()
        assert driver.status()["calibration"]["phase"] == WAITING
        while (not after or after[-1].time_s < 8.0) and time.monotonic() < deadline:
            after += driver.read(0.05)
    finally:
        driver.close()
        sim.stop()
    assert frames[0].time_s == pytest.approx(1.49, abs=1e-3)
    cut = int(round(frames[-1].time_s * 100)) + 1                    # the first sample after the request
    expected = find_still_window(t[cut:], q[cut:, None], 0.5).end_s
    assert after[0].time_s == pytest.approx(expected, abs=1e-3) and expected >= t[cut] + 0.5 - 1e-9
    assert driver.status()["calibration"]["epoch"] == 2


def test_a_clock_that_restarts_while_waiting_finds_the_still_pose_on_the_new_clock():
    """A reconnected device numbers time from 0 again: the still pose after it is found within
    the still period of the new clock, not once the new clock passes the old one."""
    det = StillDetector(min_still_s=1.0)
    moving = [np.array([[math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)]]) for a in np.arange(1000) * 0.01]
    for k, q in enumerate(moving):                     # 10 s turning at 1 rad/s
        assert det.update(k / 100, q) is None
    still = np.array([[1.0, 0.0, 0.0, 0.0]])
    found = next(k for k in range(500) if det.update(k / 100, still) is not None)
    assert found / 100 == pytest.approx(1.0, abs=0.02)


def test_zero_or_nan_quaternions_are_never_still():
    det = StillDetector(min_still_s=0.2)
    for k in range(100):
        assert det.update(k / 100, np.zeros((1, 4))) is None
    for k in range(100, 200):
        assert det.update(k / 100, np.full((1, 4), np.nan)) is None
    assert det.longest_s == 0.0


def test_a_hid_suit_that_places_other_sensors_is_refused(tmp_path):
    from drivers.hid_imu import SuitFrames

    suit = tmp_path / "two.toml"
    suit.write_text('[suit]\nname = "two"\n\n[sensors.pelvis]\nhid_serial = "S"\nid = "jc"\n\n'
                    '[sensors.r_thigh]\nport = "/dev/ttyUSB1"\n')
    with pytest.raises(ConfigError, match="places sensor\\(s\\) jc, r_thigh but this driver streams one sensor, 'jc'"):
        SuitFrames(str(suit), "jc", "p1")


def test_turning_slowly_just_under_the_speed_limit_is_no_still_pose():
    """0.15 rad/s passes the speed test at every step, but sweeps 17° in 2 s: the mountings would
    be averaged over the sweep.  Such a stretch ends each time it has wandered 5°."""
    det = StillDetector(min_still_s=2.0)
    found = [det.update(k / 100, np.array([[math.cos(0.15 * k / 200), 0.0, 0.0, math.sin(0.15 * k / 200)]]))
             for k in range(600)]
    assert not any(found) and det.longest_s < 0.6


def test_solve_many_in_chunks_equals_frame_by_frame():
    t, quats = _hinge_leg(30.0, flexes_backwards=True, sides="rl")
    body = _leg_body("rl")
    body.calibrate(_frame(quats, 0))
    q = np.stack([quats[s] for s in body.sensor_segments], axis=1)[::37]
    chunked = body.solve_many(q, chunk=7)
    assert chunked.shape == (len(q), len(body.joints), 3)
    np.testing.assert_allclose(chunked, body.solve_many(q, chunk=10_000), atol=1e-12)
    np.testing.assert_allclose(chunked, np.stack([body.solve_array(row) for row in q]), atol=1e-12)
