"""The end of a repetition whose expert ends near where it began.

A learner near the expert's end is also near its start pose; the repetition tracker then sees a
new attempt begin.  While the alignment explains the learner far better than the start pose
would, the learner is still finishing this repetition: it must not be cut short (the last frames
would otherwise be compared with the expert's start, 0.3-0.6 m off, or hidden).  Data: the
bundled CMU dribble-and-shoot (it ends near its start pose) and CMU 02_05 cuts, identical and
with 5 % of the joint samples missing (occlusions made the tracker fire early there).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from _bundled import cmu_02_05, dribble_shoot
from coach_live.engine.expert import Expert
from coach_live.engine.offline import run_compare


def _from_zero(m):
    return replace(m, times=m.times - m.times[0])


def _occluded(m, fraction: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    gone = rng.uniform(size=m.valid.shape) < fraction
    pos, valid = m.positions.copy(), m.valid.copy()
    pos[gone], valid[gone] = np.nan, False
    return replace(m, positions=pos, valid=valid)


CASES = {
    "dribble-shoot": lambda: _from_zero(dribble_shoot()),
    "cmu 2-5 s": lambda: _from_zero(cmu_02_05().slice_time(2.0, 5.0)),
    "cmu 1-6 s, 5 % missing": lambda: _from_zero(cmu_02_05().slice_time(1.0, 6.0)),
}


@pytest.mark.parametrize("case", CASES)
def test_the_same_motion_is_followed_to_its_end(case):
    rec = CASES[case]()
    expert = Expert.build(rec, "self")
    learner = _occluded(rec, 0.05) if "missing" in case else rec
    feedback, comp = run_compare(expert, learner)
    assert len(feedback) == rec.n_frames and len(comp.segments) == 1
    inside = feedback[1:-1]                                  # the first and last frames are between repetitions
    assert not any(f.cue for f in inside)
    off = [(f.frame, f.expert_frame) for f in inside if abs(f.expert_frame - f.frame) > 4]
    assert not off, off[:5]
    if "missing" not in case:
        assert max(float(np.nanmax(f.distance)) for f in feedback) < 0.01
