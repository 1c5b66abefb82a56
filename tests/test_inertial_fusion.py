"""Orientation fusion: our vectorised Madgwick against ahrs, and accuracy on BROAD trial 02."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from conftest import shared_file
from coach_live.errors import ConfigError
from coach_live.inertial.fusion import (FILTERS, OrientationFilter, SuitMadgwick, filter_recording,
                                        initial_orientation, madgwick_step)
from coach_live.inertial.rotations import quat_conj, quat_mul, quat_to_matrix
from coach_live.model import ImuSample

BROAD = "imu/broad/02_undisturbed_slow_rotation_B.hdf5"
#: 60 s from 20 s before the movement phase (index 11,449) on: rest, then slow rotations.
SLICE = slice(9449, 9449 + 17143)
TARGET_DEG = {"madgwick": 3.0, "mahony": 3.0, "ekf": 3.0}


@pytest.fixture(scope="module")
def broad():
    with h5py.File(shared_file(BROAD), "r") as f:
        d = {k: np.asarray(f[k]) for k in ("imu_acc", "imu_gyr", "imu_mag", "opt_quat", "movement")}
        d["rate"] = float(f.attrs["sampling_rate"])
    d["t"] = np.arange(len(d["imu_acc"])) / d["rate"]
    return d


def heading_aligned_rmse_deg(q_est: np.ndarray, q_ref: np.ndarray, use: np.ndarray) -> float:
    """RMSE of the orientation error after removing the mean heading offset (about ENU up)."""
    use = use & np.isfinite(q_ref).all(1)
    d = quat_mul(q_ref, quat_conj(q_est))
    yaw = 2 * np.arctan2(d[:, 3], d[:, 0])
    m = np.arctan2(np.sin(yaw[use]).mean(), np.cos(yaw[use]).mean())
    qz = np.array([np.cos(m / 2), 0.0, 0.0, np.sin(m / 2)])
    e = quat_mul(quat_conj(q_ref), quat_mul(qz, q_est))
    ang = 2 * np.arccos(np.clip(np.abs(e[:, 0]), 0, 1))
    return float(np.degrees(np.sqrt(np.mean(ang[use] ** 2))))


def test_broad_facts(broad):
    assert broad["rate"] == pytest.approx(2000 / 7)
    assert len(broad["imu_acc"]) == 53240
    assert np.flatnonzero(broad["movement"])[[0, -1]].tolist() == [11449, 43728]


@pytest.mark.parametrize("method", FILTERS)
def test_orientation_rmse_on_broad_trial_02(broad, method, record_property):
    s = SLICE
    q = filter_recording(broad["t"][s], broad["imu_gyr"][s], broad["imu_acc"][s], broad["imu_mag"][s], method)
    rmse = heading_aligned_rmse_deg(q, broad["opt_quat"][s], broad["movement"][s])
    record_property(f"broad02_rmse_deg_{method}", float(rmse))
    print(f"BROAD 02 (60 s) {method}: {rmse:.3f} deg")
    assert rmse <= TARGET_DEG[method]
    # and the metric can fail: a filter without corrections drifts away
    assert heading_aligned_rmse_deg(q[::-1], broad["opt_quat"][s], broad["movement"][s]) > 10


def test_vectorised_madgwick_matches_ahrs(broad):
    from ahrs.filters import Madgwick

    s = slice(20000, 22000)
    gyr, acc, mag = broad["imu_gyr"][s], broad["imu_acc"][s], broad["imu_mag"][s]
    beta = 0.1
    ref = Madgwick(gyr=gyr, acc=acc, mag=mag, frequency=broad["rate"], gain=beta).Q
    q = ref[:1].copy()  # start where ahrs starts (its own acc/mag initialisation)
    dt = np.array([1.0 / broad["rate"]])
    ours = [q[0]]
    for k in range(1, len(gyr)):
        q = madgwick_step(q, gyr[k:k + 1], acc[k:k + 1], mag[k:k + 1], dt, beta)
        ours.append(q[0])
    assert np.abs(np.array(ours) - ref).max() < 1e-9
    # the IMU-only (no magnetometer) step matches ahrs' updateIMU too
    m = Madgwick(gain=beta)
    qa = np.array([1.0, 0.0, 0.0, 0.0])
    q = qa[None]
    for k in range(1, 200):
        qa = m.updateIMU(qa, gyr[k], acc[k], dt=dt[0])
        q = madgwick_step(q, gyr[k:k + 1], acc[k:k + 1], None, dt, beta)
    assert np.abs(q[0] - qa).max() < 1e-9


def test_suit_filter_steps_sensors_independently(broad):
    s = slice(20000, 20300)
    g, a, m = broad["imu_gyr"][s], broad["imu_acc"][s], broad["imu_mag"][s]
    n = 3
    suit = SuitMadgwick(n)
    singles = [SuitMadgwick(1) for _ in range(n)]
    for k in range(len(g)):
        # each sensor sees a rotated copy of the data; times are each sensor's own
        gg = np.stack([np.roll(g[k], i) for i in range(n)])
        aa = np.stack([np.roll(a[k], i) for i in range(n)])
        mm = np.stack([np.roll(m[k], i) for i in range(n)])
        t = broad["t"][s][k] + np.arange(n) * 0.001
        q = suit.update(t, gg, aa, mm)
        for i in range(n):
            qi = singles[i].update(t[i:i + 1], gg[i:i + 1], aa[i:i + 1], mm[i:i + 1])
            assert np.allclose(q[i], qi[0], atol=1e-12)


def test_initial_orientation_points_up_and_north():
    # sensor rotated 90 degrees about up: its x axis points north
    acc = np.array([0.0, 0.0, 9.81])
    mag = np.array([20.0, 0.0, -40.0])  # north along sensor x, dipping down
    r = quat_to_matrix(initial_orientation(acc, mag))
    assert np.allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    assert np.allclose(r @ [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], atol=1e-12)


def test_device_quaternion_is_used_when_present():
    f = OrientationFilter("mahony")
    q = np.array([0.5, 0.5, 0.5, 0.5])
    out = f.update(ImuSample("s", 0.0, 0, acc=np.array([0, 0, 9.8]), gyr=np.zeros(3), quat=q))
    assert np.array_equal(out, q)


def test_unknown_filter_is_a_config_error():
    with pytest.raises(ConfigError, match="madgwick, mahony, ekf"):
        OrientationFilter("kalman")
