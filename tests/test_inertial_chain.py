"""Full inertial chain on real optical data: the bundled CMU basketball dribble-and-shoot (120 Hz)
→ synthesised IMUs (8 segments) → virtual MTis on ptys → Xbus driver → fusion → body model →
joint centres, compared with the recording's own."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from _xbus_util import run_chain
from conftest import shared_file
from coach_live.inertial.body import Body
from coach_live.io import load_motion
from simulators.imu_synth import LOWER_BODY_8, NoiseModel, synthesize

RATE = 120.0                                          # the recording's rate (data README)


@pytest.fixture(scope="module")
def rec():
    return load_motion(shared_file("optical/cmu/cmu_dribble_shoot_basketball.c3d"))


def _errors(frames, body, target, skip_s: float = 0.0):
    """Per-frame, per-measured-joint distance (pelvis-relative) between frames and ``target``."""
    idx = [target.joints.index(j) for j in body.joints]
    k = np.array([int(round(f.time_s * target.rate_hz)) for f in frames])
    keep = (target.times[np.minimum(k, len(target.times) - 1)] >= skip_s) & (k < len(target.times))
    out = np.array([f.positions for f in frames])[keep]
    want = target.positions[k[keep]][:, idx]
    p = body.joints.index("pelvis")
    d = np.linalg.norm((out - out[:, [p]]) - (want - want[:, [p]]), axis=-1)
    return d[:, ~body.estimated], frames[0].estimated


def _floor(syn, body, skip_s: float) -> np.ndarray:
    """What a perfect chain leaves: the rigid body's distance from the recording's joint centres
    (joint centres are not rigid segments), measured without the chain."""
    rj = [syn.rigid.joints.index(j) for j in body.joints if j in syn.rigid.joints]
    fj = [syn.reference.joints.index(j) for j in body.joints if j in syn.rigid.joints]
    meas = [not e for j, e in zip(body.joints, body.estimated) if j in syn.rigid.joints]
    keep = syn.reference.times >= skip_s
    a, b = syn.rigid.positions[keep][:, rj], syn.reference.positions[keep][:, fj]
    p = [j for j in body.joints if j in syn.rigid.joints].index("pelvis")
    return np.linalg.norm((a - a[:, [p]]) - (b - b[:, [p]]), axis=-1)[:, meas]


def _run(rec, tmp_path, noise, raw, heading="movement"):
    syn = synthesize(rec, noise=noise, quaternion=not raw)
    body = Body(syn.offsets, {s: s for s in LOWER_BODY_8})
    frames, driver, sims = run_chain([syn.recordings[s] for s in LOWER_BODY_8], body, raw=raw,
                                     tmpdir=str(tmp_path), speed=4.0, heading=heading)
    assert all(s.finished for s in sims)
    assert driver.stats.malformed == 0 and driver.stats.lost == 0
    # every sample after calibration became a frame
    assert len(frames) >= len(syn.reference.times) - round(syn.calibration_s * RATE) - 5
    return syn, body, frames


def test_noise_free_chain_reproduces_the_recording(rec, tmp_path, record_property):
    """Exact given the true heading: the synthesised pelvis sensor's +x points to the performer's
    right, so the pelvis rule gives it (the heading from knee bends, 1.1° off on this recording,
    is tested in test_inertial_calibration.py)."""
    syn, body, frames = _run(rec, tmp_path, None, raw=False, heading="pelvis")
    n_pre = len(syn.reference.times) - len(rec.times)
    # exact up to float32 on the wire: the rigid body with the recording's segment lengths
    rigid, est = _errors(frames, body, syn.rigid)
    assert rigid.mean() < 1e-4 and rigid.max() < 1e-3
    assert est.tolist() == body.estimated.tolist()
    # no sensor on the arms and head (LOWER_BODY_8): those joints of the CMU set are estimated
    assert set(np.array(body.joints)[body.estimated]) == {"head", "r_shoulder", "l_shoulder", "r_elbow",
                                                          "l_elbow", "r_wrist", "l_wrist", "r_hand", "l_hand"}
    # the recording's own joint centres: the chain is off by exactly what rigid segments leave
    real, _ = _errors(frames, body, syn.reference, skip_s=n_pre / RATE)
    floor = _floor(syn, body, n_pre / RATE)
    record_property("cmu_dribble_chain_error_cm", float(100 * real.mean()))
    print(f"CMU dribble noise-free chain: mean {100 * real.mean():.2f} cm, rigid-segment floor "
          f"{100 * floor.mean():.2f} cm (rigid-body reproduction {1000 * rigid.mean():.3f} mm)")
    assert real.shape[0] >= len(rec.times) - 5
    assert abs(real.mean() - floor.mean()) < 1e-3


def test_noisy_raw_chain_stays_within_3cm(rec, tmp_path, record_property):
    syn, body, frames = _run(rec, tmp_path, NoiseModel.realistic(seed=7), raw=True)
    n_pre = len(syn.reference.times) - len(rec.times)
    # sensor noise and host fusion on top of the floor rigid segments leave (previous test)
    fused, _ = _errors(frames, body, syn.rigid, skip_s=n_pre / RATE)
    real, _ = _errors(frames, body, syn.reference, skip_s=n_pre / RATE)
    record_property("cmu_dribble_noisy_chain_error_cm", float(100 * real.mean()))
    print(f"CMU dribble noisy raw chain (host Madgwick): mean {100 * real.mean():.2f} cm "
          f"({100 * fused.mean():.2f} cm from the rigid body)")
    assert fused.mean() < 0.03 and real.mean() < _floor(syn, body, n_pre / RATE).mean() + 0.03
    # and the comparison can fail: the same frames against the recording half a second later
    later = replace(syn.reference, positions=np.roll(syn.reference.positions, -60, axis=0))
    wrong, _ = _errors([f for f in frames if round(f.time_s * RATE) < len(later.times) - 60], body, later,
                       skip_s=n_pre / RATE)
    assert wrong.mean() > 0.03
