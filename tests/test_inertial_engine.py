"""Inertial learner through the engine: expert DJ1, learner DJAsym1 synthesised as 8 IMUs and
streamed over ptys through the Xbus driver, gets the same arrows as the optical DJAsym1."""

from __future__ import annotations

import numpy as np
import pytest

from _xbus_util import run_chain
from conftest import shared_file
from coach_live.inertial.body import Body
from coach_live.io import load_motion
from coach_live.model import Frame
from simulators.imu_synth import LOWER_BODY_8, synthesize

engine = pytest.importorskip("coach_live.engine.comparator")


def _arrow_differences(opt, ine):
    by_o, by_i = {f.frame: f for f in opt}, {f.frame: f for f in ine}
    d = []
    for k in sorted(set(by_o) & set(by_i)):
        a = {x.name: x.vector for x in by_o[k].arrows}
        b = {x.name: x.vector for x in by_i[k].arrows}
        d += [np.linalg.norm(a[n] - b[n]) for n in a if n in b]
    return np.array(d)


def test_inertial_learner_gets_the_optical_arrows(tmp_path, record_property):
    from coach_live.engine.comparator import Comparator
    from coach_live.engine.config import EngineConfig
    from coach_live.engine.expert import Expert
    from coach_live.engine.offline import compare_motion

    base = "optical/opencap-subject4/"
    dj1, asym = load_motion(shared_file(base + "DJ1.trc")), load_motion(shared_file(base + "DJAsym1.trc"))
    syn = synthesize(asym)
    body = Body(syn.offsets, {s: s for s in LOWER_BODY_8})
    frames, _, _ = run_chain([syn.recordings[s] for s in LOWER_BODY_8], body, tmpdir=str(tmp_path))
    measured = [j for j, e in zip(body.joints, body.estimated) if not e]
    idx = [body.joints.index(j) for j in measured]
    t_pre = (len(syn.reference.times) - len(asym.times)) / asym.rate_hz
    # inertial sensors do not measure where the body is, only its posture: place every frame
    cfg = EngineConfig(placement="per_frame")
    expert = Expert.build(dj1.select(measured), "dj1", config=cfg)
    optical = compare_motion(expert, asym.select(measured), cfg)
    comp = Comparator(expert, cfg)
    inertial = []
    learner = [f for f in frames if f.time_s >= t_pre - 1e-6]
    for k, f in enumerate(learner):
        inertial += comp.update(Frame("p1", k, f.time_s - t_pre, f.capture_ns, tuple(measured),
                                      f.positions[idx], np.ones(len(idx), bool), source="inertial"))
    inertial += comp.finish()
    assert len(inertial) >= len(optical) - 3
    d = _arrow_differences(optical, inertial)
    record_property("arrow_difference_cm", 100 * d.mean())
    print(f"arrows inertial vs optical: mean {100 * d.mean():.2f} cm, p95 {100 * np.percentile(d, 95):.2f} cm")
    assert len(d) > 100 and d.mean() < 0.03 and np.percentile(d, 95) < 0.03
