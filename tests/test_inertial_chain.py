"""Full inertial chain on real optical data: OpenCap DJ1 → synthesised IMUs (8 segments) → virtual
MTis on ptys → Xbus driver → fusion → body model → joint centres, compared with DJ1's."""

from __future__ import annotations

import numpy as np
import pytest

from _xbus_util import run_chain
from conftest import shared_file
from coach_live.inertial.body import Body
from coach_live.io import load_motion
from simulators.imu_synth import LOWER_BODY_8, NoiseModel, synthesize


@pytest.fixture(scope="module")
def dj1():
    return load_motion(shared_file("optical/opencap-subject4/DJ1.trc"))


def _errors(frames, body, target, skip_s: float = 0.0):
    """Per-frame, per-measured-joint distance (pelvis-relative) between frames and ``target``."""
    idx = [target.joints.index(j) for j in body.joints]
    k = np.array([int(round(f.time_s * target.rate_hz)) for f in frames])
    keep = target.times[k] >= skip_s
    out = np.array([f.positions for f in frames])[keep]
    want = target.positions[k[keep]][:, idx]
    p = body.joints.index("pelvis")
    d = np.linalg.norm((out - out[:, [p]]) - (want - want[:, [p]]), axis=-1)
    return d[:, ~body.estimated], frames[0].estimated


def _run(dj1, tmp_path, noise, raw):
    syn = synthesize(dj1, noise=noise, quaternion=not raw)
    body = Body(syn.offsets, {s: s for s in LOWER_BODY_8})
    frames, driver, sims = run_chain([syn.recordings[s] for s in LOWER_BODY_8], body, raw=raw,
                                     tmpdir=str(tmp_path), speed=4.0)
    assert all(s.finished for s in sims)
    assert driver.stats.malformed == 0 and driver.stats.lost == 0
    # every DJ1 sample after calibration became a frame
    assert len(frames) >= len(syn.reference.times) - round(syn.calibration_s * 100) - 5
    return syn, body, frames


def test_noise_free_chain_reproduces_dj1(dj1, tmp_path, record_property):
    syn, body, frames = _run(dj1, tmp_path, None, raw=False)
    n_pre = len(syn.reference.times) - len(dj1.times)
    # exact up to float32 on the wire: the rigid body with DJ1's segment lengths
    rigid, est = _errors(frames, body, syn.rigid)
    assert rigid.mean() < 1e-4 and rigid.max() < 1e-3
    assert est.tolist() == body.estimated.tolist()
    assert set(np.array(body.joints)[body.estimated]) == {"r_shoulder", "l_shoulder", "r_elbow", "l_elbow",
                                                          "r_wrist", "l_wrist"}
    # DJ1's own joint centres: the floor is their deviation from rigid segments
    real, _ = _errors(frames, body, syn.reference, skip_s=n_pre / 100)
    record_property("dj1_chain_error_cm", 100 * real.mean())
    print(f"DJ1 noise-free chain: mean {100 * real.mean():.2f} cm (rigid-body reproduction "
          f"{1000 * rigid.mean():.3f} mm)")
    assert real.mean() < 0.012


def test_noisy_raw_chain_stays_within_3cm(dj1, tmp_path, record_property):
    syn, body, frames = _run(dj1, tmp_path, NoiseModel.realistic(seed=7), raw=True)
    n_pre = len(syn.reference.times) - len(dj1.times)
    real, _ = _errors(frames, body, syn.reference, skip_s=n_pre / 100)
    record_property("dj1_noisy_chain_error_cm", 100 * real.mean())
    print(f"DJ1 noisy raw chain (host Madgwick): mean {100 * real.mean():.2f} cm")
    assert real.mean() < 0.03
    # and the comparison can fail: the same frames against another drop jump are far off
    other = load_motion(shared_file("optical/opencap-subject4/DJAsym1.trc"))
    syn2 = synthesize(other)
    n2 = len(syn2.reference.times)
    wrong, _ = _errors([f for f in frames if round(f.time_s * 100) < n2], body, syn2.reference,
                       skip_s=n_pre / 100)
    assert wrong.mean() > 0.03
