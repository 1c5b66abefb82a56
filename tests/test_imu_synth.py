"""IMU synthesis from joint centres: gravity, angular rate, orientation, noise options."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import shared_file
from coach_live.inertial.body import segment_frames
from coach_live.inertial.rotations import ENU_TO_YUP, quat_to_matrix, rotvec_to_matrix
from coach_live.io import load_motion
from simulators.imu_synth import LOWER_BODY_8, GRAVITY, NoiseModel, synthesize


@pytest.fixture(scope="module")
def dj1():
    return load_motion(shared_file("optical/opencap-subject4/DJ1.trc"))


@pytest.fixture(scope="module")
def clean(dj1):
    return synthesize(dj1)


def test_calibration_phase_is_still_and_reads_gravity(clean):
    n = int(round(clean.calibration_s * 100))
    for rec in clean.recordings.values():
        assert np.allclose(np.linalg.norm(rec.acc[2:n - 2], axis=1), GRAVITY, atol=1e-9)
        assert np.allclose(rec.gyr[1:n], 0.0, atol=1e-9)
        # the specific force points up in the world: orientation and accelerometer agree
        r = ENU_TO_YUP @ quat_to_matrix(rec.quat[5])
        assert np.allclose(r @ rec.acc[5], [0.0, GRAVITY, 0.0], atol=1e-9)


def test_reference_follows_dj1_after_the_calibration_phase(dj1, clean):
    n_pre = len(clean.reference.times) - len(dj1.times)
    assert n_pre == 300
    k = [dj1.joints.index(j) for j in clean.reference.joints]
    assert np.allclose(clean.reference.positions[n_pre:], dj1.positions[:, k])
    # the drop: the pelvis markers start near 1.3 m (data README); the hip-centre midpoint lower
    y = dj1.joint("pelvis")[:, 1]
    assert 1.1 < y[0] < 1.4 and 0.45 < y.min() < 0.7 and y[0] - y.min() > 0.45


def test_gyro_integrates_back_to_the_orientation(clean):
    for seg in ("r_thigh", "l_foot", "trunk"):
        rec = clean.recordings[seg]
        r = ENU_TO_YUP @ quat_to_matrix(rec.quat)
        dt = np.diff(rec.times)
        est = r[0]
        for k in range(1, len(rec.times)):
            est = est @ rotvec_to_matrix(rec.gyr[k] * dt[k - 1])
        assert np.allclose(est, r[-1], atol=1e-6), seg


def test_specific_force_is_acceleration_minus_gravity(dj1, clean):
    rec = clean.recordings["pelvis"]
    r = ENU_TO_YUP @ quat_to_matrix(rec.quat)
    f_world = np.einsum("tij,tj->ti", r, rec.acc)
    acc = f_world - [0.0, GRAVITY, 0.0]
    # during the jump the sensor's vertical acceleration integrates to its vertical velocity change
    n_pre = 300
    v = np.cumsum(acc[n_pre:, 1] * 0.01)
    assert np.min(v) < -1.5  # falling off the box at more than 1.5 m/s
    assert abs(acc[n_pre + 10:, 1].mean()) < 3.0


def test_segment_frames_are_rotations(dj1):
    frames = segment_frames({j: dj1.joint(j) for j in dj1.joints})
    assert set(LOWER_BODY_8) <= set(frames)
    for r in frames.values():
        assert np.allclose(np.einsum("tji,tjk->tik", r, r), np.eye(3), atol=1e-9)
        assert np.allclose(np.linalg.det(r), 1.0)


def test_noise_bias_and_drift_options(dj1, clean):
    noisy = synthesize(dj1, noise=NoiseModel(acc_noise=0.1, gyr_noise=0.01, mag_noise=1.0, seed=3))
    d = noisy.recordings["r_shank"].acc - clean.recordings["r_shank"].acc
    assert 0.08 < d.std() < 0.12 and abs(d.mean()) < 0.02
    biased = synthesize(dj1, noise=NoiseModel(gyr_bias=0.02, seed=3))
    g = biased.recordings["r_shank"].gyr - clean.recordings["r_shank"].gyr
    assert np.allclose(np.linalg.norm(g, axis=1), 0.02)
    drift = synthesize(dj1, noise=NoiseModel(gyr_drift=0.01, seed=3))
    w = drift.recordings["r_shank"].gyr - clean.recordings["r_shank"].gyr
    assert np.linalg.norm(w[-1]) > np.linalg.norm(w[1])  # a random walk wanders off
    raw = synthesize(dj1, quaternion=False)
    assert raw.recordings["pelvis"].quat is None


def test_missing_joints_are_reported(dj1):
    upper = dj1.select([j for j in dj1.joints if "knee" not in j])
    with pytest.raises(ValueError, match="r_thigh"):
        synthesize(upper)
