"""Body model: calibration (N-pose, T-pose), forward kinematics, estimated segments, heading reset,
and suit configs.  Lengths measured from real recordings use the bundled CMU files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coach_live.errors import ConfigError
from coach_live.inertial.body import SEGMENTS, Body, forward_kinematics, template_offsets
from coach_live.inertial.rotations import ENU_TO_YUP, matrix_to_quat, rot_y, rotvec_to_matrix
from coach_live.inertial.suit import load_suit, parse_suit

SUITS = Path(__file__).resolve().parents[1] / "configs" / "suits"
ALL = {s: s for s in SEGMENTS}


def _mounts(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {s: rotvec_to_matrix(rng.normal(0, 1.0, 3)) for s in SEGMENTS}
    out["pelvis"] = rotvec_to_matrix(np.array([0.4, 0.0, 0.0]))  # +x stays to the right
    return out


def _quats(seg_rots: dict[str, np.ndarray], mounts: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Sensor quaternions (ENU) for given segment rotations (Y up)."""
    return {s: matrix_to_quat(ENU_TO_YUP.T @ r @ mounts[s]) for s, r in seg_rots.items()}


def _npose(heading: float = 0.0) -> dict[str, np.ndarray]:
    return {s: rot_y(heading) for s in SEGMENTS}


def test_npose_calibration_then_solve_reproduces_the_template():
    offs = template_offsets(1.75)
    body = Body(offs, ALL, root_position=(0.0, 1.0, 0.0))
    mounts = _mounts()
    h = np.radians(40)
    body.calibrate(_quats(_npose(h), mounts))
    pos = body.solve(_quats(_npose(h), mounts))
    want = forward_kinematics(_npose(h), offs, np.array([0.0, 1.0, 0.0]))
    for j, p in want.items():
        assert np.allclose(pos[body.joints.index(j)], p, atol=1e-12), j
    knee, ankle = pos[body.joints.index("r_knee")], pos[body.joints.index("r_ankle")]
    assert knee[1] - ankle[1] == pytest.approx(0.42)
    assert not body.estimated.any()


def test_hip_flexion_moves_the_knee_forward():
    offs = template_offsets()
    body = Body(offs, ALL)
    mounts = _mounts(1)
    body.calibrate(_quats(_npose(), mounts))
    rots = _npose()
    flex = rotvec_to_matrix(np.array([np.pi / 2, 0.0, 0.0]))  # thigh forward (−z is forward)
    rots["r_thigh"] = flex
    rots["r_shank"] = flex
    rots["r_foot"] = flex
    pos = body.solve(_quats(rots, mounts))
    hip, knee = pos[body.joints.index("r_hip")], pos[body.joints.index("r_knee")]
    assert np.allclose(knee - hip, [0.0, 0.0, -0.43], atol=1e-12)


def test_tpose_calibration_puts_arms_horizontal():
    offs = template_offsets()
    body = Body(offs, ALL)
    mounts = _mounts(2)
    from coach_live.inertial.body import pose_rotations
    tpose = pose_rotations("tpose")
    body.calibrate(_quats(tpose, mounts), pose="tpose")
    pos = body.solve(_quats(tpose, mounts))
    sh, wr = pos[body.joints.index("r_shoulder")], pos[body.joints.index("r_wrist")]
    assert np.allclose(wr - sh, [0.29 + 0.26, 0.0, 0.0], atol=1e-12)
    lsh, lwr = pos[body.joints.index("l_shoulder")], pos[body.joints.index("l_wrist")]
    assert np.allclose(lwr - lsh, [-(0.29 + 0.26), 0.0, 0.0], atol=1e-12)


def test_segments_without_a_sensor_follow_their_parent_and_are_estimated():
    sensors = {s: s for s in ("pelvis", "r_thigh", "l_thigh")}
    body = Body(template_offsets(), sensors)
    mounts = _mounts(3)
    body.calibrate(_quats({s: np.eye(3) for s in sensors}, mounts))
    bend = rotvec_to_matrix(np.array([-0.5, 0.0, 0.0]))
    pos = body.solve(_quats({"pelvis": np.eye(3), "r_thigh": bend, "l_thigh": np.eye(3)}, mounts))
    est = dict(zip(body.joints, body.estimated))
    assert not est["r_knee"] and est["r_ankle"] and est["chest"] and est["r_wrist"]
    knee, ankle = pos[body.joints.index("r_knee")], pos[body.joints.index("r_ankle")]
    assert np.allclose((ankle - knee) / np.linalg.norm(ankle - knee), bend @ [0, -1.0, 0])


def test_heading_reset_whole_body_and_per_segment():
    body = Body(template_offsets(), ALL)
    mounts = _mounts(4)
    body.calibrate(_quats(_npose(), mounts))
    ref = body.solve(_quats(_npose(), mounts))
    drift = {s: rot_y(0.3) @ r for s, r in _npose().items()}  # the whole world frame turned
    assert not np.allclose(body.solve(_quats(drift, mounts)), ref, atol=1e-3)
    body.reset_heading(_quats(drift, mounts))
    assert np.allclose(body.solve(_quats(drift, mounts)), ref, atol=1e-9)
    # one sensor's heading drifts: reset that segment only, the others are untouched
    body.reset_heading(_quats(_npose(), mounts))
    one = _npose()
    one["l_foot"] = rot_y(-0.4)
    before = body.solve(_quats(one, mounts))
    assert not np.allclose(before, ref, atol=1e-3)
    body.reset_heading(_quats(one, mounts), ["l_foot"])
    assert np.allclose(body.solve(_quats(one, mounts)), ref, atol=1e-9)
    with pytest.raises(ConfigError, match="carry no sensor"):
        Body(template_offsets(), {"pelvis": "p"}).reset_heading({}, ["r_thigh"])


def test_uncalibrated_solve_and_missing_sensor_are_clear_errors():
    body = Body(template_offsets(), {"pelvis": "p", "trunk": "t"})
    with pytest.raises(ConfigError, match="not calibrated"):
        body.solve({"p": np.array([1.0, 0, 0, 0]), "t": np.array([1.0, 0, 0, 0])})
    with pytest.raises(ConfigError, match="trunk"):
        body.calibrate({"p": np.array([1.0, 0, 0, 0])})
    with pytest.raises(ConfigError, match="unknown segment"):
        Body(template_offsets(), {"tail": "x"})


def test_bundled_suit_configs_load():
    lower = load_suit(SUITS / "lower_body_8.toml")
    assert len(lower.sensors) == 8 and lower.sensors["r_foot"].port == "/dev/ttyUSB6"
    body = lower.body()
    assert body.calibrated is False and len(body.sensors) == 8
    full = load_suit(SUITS / "full_body_17.toml")
    assert len(full.sensors) == 17 and full.pose == "tpose"
    assert not full.body().estimated.any()


def test_suit_keys_are_strict():
    good = {"suit": {"name": "x"}, "sensors": {"pelvis": {"port": "/dev/a"}}}
    assert parse_suit(good).sensors["pelvis"].port == "/dev/a"
    with pytest.raises(ConfigError, match="did you mean 'filter'"):
        parse_suit({"suit": {"filtre": "madgwick"}, "sensors": {"pelvis": {}}})
    with pytest.raises(ConfigError, match="unknown key 'r_tigh'"):
        parse_suit({"sensors": {"r_tigh": {"port": "/dev/a"}}})
    with pytest.raises(ConfigError, match="choose one of madgwick"):
        parse_suit({"suit": {"filter": "kalman"}, "sensors": {"pelvis": {}}})
    with pytest.raises(ConfigError, match="names no sensors"):
        parse_suit({"suit": {}})
    given = parse_suit({"lengths": {"r_thigh": 0.5}, "sensors": {"pelvis": {}}})
    offs = given.offsets()
    assert np.linalg.norm(offs["r_thigh"]["r_knee"]) == pytest.approx(0.5)


def test_suit_lengths_measured_from_a_motion_file():
    from coach_live.paths import bundled_data_dir
    c3d = bundled_data_dir() / "cmu_02_05.c3d"
    suit = parse_suit({"suit": {"lengths": f"measured:{c3d}"}, "lengths": {"l_shank": 0.4},
                       "sensors": {"pelvis": {}, "r_thigh": {}}})
    offs = suit.offsets()
    thigh = np.linalg.norm(offs["r_thigh"]["r_knee"])
    assert 0.3 < thigh < 0.5 and thigh != pytest.approx(0.43)
    assert np.linalg.norm(offs["l_shank"]["l_ankle"]) == pytest.approx(0.4)
    with pytest.raises(ConfigError, match="not understood"):
        parse_suit({"suit": {"lengths": "guess"}, "sensors": {"pelvis": {}}}).offsets()


def test_suit_lengths_from_a_stored_expert(tmp_path):
    from conftest import shared_file
    from coach_live.engine.expert import Expert
    from coach_live.io import load_motion
    from coach_live.inertial.body import measure_offsets
    motion = load_motion(shared_file("optical/cmu/cmu_dribble_shoot_basketball.c3d"))
    expert = Expert.build(motion, "dribble")
    path = expert.save(tmp_path / "dribble.npz")
    suit = parse_suit({"suit": {"lengths": f"expert:{path}"}, "sensors": {"pelvis": {}}})
    got = suit.offsets()["r_thigh"]["r_knee"]
    want = measure_offsets(Expert.load(path).motion)["r_thigh"]["r_knee"]
    assert np.allclose(got, want) and 0.3 < np.linalg.norm(got) < 0.5
