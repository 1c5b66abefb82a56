"""IMU synthesis from joint centres: gravity, angular rate, orientation, noise options.

On the bundled CMU basketball dribble-and-shoot (120 Hz, 494 frames, the subject travels about
4.3 m); the fall off the box of the shared OpenCap drop jump DJ1 skips without ``../shared``."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import shared_file
from coach_live.inertial.body import segment_frames
from coach_live.inertial.rotations import ENU_TO_YUP, quat_to_matrix, rotvec_to_matrix
from coach_live.io import load_motion
from simulators.imu_synth import LOWER_BODY_8, GRAVITY, NoiseModel, synthesize

#: the calibration phase synthesize prepends by default: 2 s still + 1 s blend
PRE_S = 3.0


@pytest.fixture(scope="module")
def rec():
    return load_motion(shared_file("optical/cmu/cmu_dribble_shoot_basketball.c3d"))


@pytest.fixture(scope="module")
def clean(rec):
    return synthesize(rec)


def _world_acceleration(r) -> np.ndarray:
    """A sensor's specific force turned into the world by its orientation, gravity removed."""
    rot = ENU_TO_YUP @ quat_to_matrix(r.quat)
    return np.einsum("tij,tj->ti", rot, r.acc) - [0.0, GRAVITY, 0.0]


def test_calibration_phase_is_still_and_reads_gravity(rec, clean):
    n = int(round(clean.calibration_s * rec.rate_hz))
    assert n == 240                                       # 2 s at 120 Hz
    for r in clean.recordings.values():
        assert np.allclose(np.linalg.norm(r.acc[2:n - 2], axis=1), GRAVITY, atol=1e-9)
        assert np.allclose(r.gyr[1:n], 0.0, atol=1e-9)
        # the specific force points up in the world: orientation and accelerometer agree
        rot = ENU_TO_YUP @ quat_to_matrix(r.quat[5])
        assert np.allclose(rot @ r.acc[5], [0.0, GRAVITY, 0.0], atol=1e-9)


def test_reference_follows_the_recording_after_the_calibration_phase(rec, clean):
    n_pre = len(clean.reference.times) - len(rec.times)
    assert n_pre == PRE_S * 120
    k = [rec.joints.index(j) for j in clean.reference.joints]
    assert np.allclose(clean.reference.positions[n_pre:], rec.positions[:, k])
    # the subject travels about 4.3 m (data README), in the horizontal plane
    travel = rec.joint("pelvis")[-1] - rec.joint("pelvis")[0]
    assert np.linalg.norm(travel[[0, 2]]) == pytest.approx(4.3, abs=0.4) and abs(travel[1]) < 0.2


def test_gyro_integrates_back_to_the_orientation(clean):
    for seg in ("r_thigh", "l_foot", "trunk"):
        r = clean.recordings[seg]
        rot = ENU_TO_YUP @ quat_to_matrix(r.quat)
        dt = np.diff(r.times)
        est = rot[0]
        for k in range(1, len(r.times)):
            est = est @ rotvec_to_matrix(r.gyr[k] * dt[k - 1])
        assert np.allclose(est, rot[-1], atol=1e-6), seg


def test_specific_force_is_acceleration_minus_gravity(rec, clean):
    """From rest in the still phase, the pelvis sensor's world acceleration integrated twice
    carries it along the subject's ≈4.3 m path, at more than the mean 4.3 m / 4.12 s ≈ 1 m/s."""
    r = clean.recordings["pelvis"]
    acc = _world_acceleration(r)
    dt = 1.0 / 120
    v = np.cumsum(acc * dt, axis=0)
    x = np.cumsum(v * dt, axis=0)
    n_pre = int(PRE_S * 120)
    moved = x[-1] - x[n_pre - 1]
    assert np.linalg.norm(moved[[0, 2]]) == pytest.approx(4.3, abs=0.4) and abs(moved[1]) < 0.2
    pelvis = rec.joint("pelvis")
    assert np.abs(moved - (pelvis[-1] - pelvis[0])).max() < 0.05      # the sensor rides on the pelvis
    assert np.linalg.norm(v[n_pre:, [0, 2]], axis=1).max() > 1.0
    assert abs(acc[n_pre + 10:, 1].mean()) < 3.0


def test_specific_force_during_the_drop_jump():
    """Shared OpenCap DJ1 (100 Hz): off the box, the sensor falls at more than 1.5 m/s."""
    dj1 = load_motion(shared_file("optical/opencap-subject4/DJ1.trc"))
    # the drop: the pelvis markers start near 1.3 m (data README); the hip-centre midpoint lower
    y = dj1.joint("pelvis")[:, 1]
    assert 1.1 < y[0] < 1.4 and 0.45 < y.min() < 0.7 and y[0] - y.min() > 0.45
    acc = _world_acceleration(synthesize(dj1, LOWER_BODY_8[:1]).recordings["pelvis"])
    n_pre = int(PRE_S * 100)
    v = np.cumsum(acc[n_pre:, 1] * 0.01)
    assert np.min(v) < -1.5  # falling off the box at more than 1.5 m/s
    assert abs(acc[n_pre + 10:, 1].mean()) < 3.0


def test_segment_frames_are_rotations(rec):
    frames = segment_frames({j: rec.joint(j) for j in rec.joints})
    assert set(LOWER_BODY_8) <= set(frames)
    for r in frames.values():
        assert np.allclose(np.einsum("tji,tjk->tik", r, r), np.eye(3), atol=1e-9)
        assert np.allclose(np.linalg.det(r), 1.0)


def test_noise_bias_and_drift_options(rec):
    short = {"still_s": 0.5, "blend_s": 0.25}            # a shorter calibration phase: 5 syntheses
    clean = synthesize(rec, **short)
    noisy = synthesize(rec, noise=NoiseModel(acc_noise=0.1, gyr_noise=0.01, mag_noise=1.0, seed=3), **short)
    d = noisy.recordings["r_shank"].acc - clean.recordings["r_shank"].acc
    assert 0.08 < d.std() < 0.12 and abs(d.mean()) < 0.02
    biased = synthesize(rec, noise=NoiseModel(gyr_bias=0.02, seed=3), **short)
    g = biased.recordings["r_shank"].gyr - clean.recordings["r_shank"].gyr
    assert np.allclose(np.linalg.norm(g, axis=1), 0.02)
    drift = synthesize(rec, noise=NoiseModel(gyr_drift=0.01, seed=3), **short)
    w = drift.recordings["r_shank"].gyr - clean.recordings["r_shank"].gyr
    assert np.linalg.norm(w[-1]) > np.linalg.norm(w[1])  # a random walk wanders off
    raw = synthesize(rec, quaternion=False, **short)
    assert raw.recordings["pelvis"].quat is None


def test_missing_joints_are_reported(rec):
    upper = rec.select([j for j in rec.joints if "knee" not in j])
    with pytest.raises(ValueError, match="r_thigh"):
        synthesize(upper)
