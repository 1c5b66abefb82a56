"""Scores, against hand-computed values: a repetition's 0–100 score (``rep_score`` of its SPRING
match) and the comparator's running score of the repetition in progress.

Both are ``100 × (1 − RMS joint distance / truncation)`` clipped to 0..100, truncation 0.25 m
in the engine: 5 cm RMS off is 80, 12.5 cm is 50, 25 cm or more is 0.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from coach_live.engine.reps import RepetitionTracker, rep_score
from conftest import shared_file
from _bundled import cmu_02_05
from _raised_util import raise_wrist


@pytest.mark.parametrize("distance,frames,weight_sum,truncation,score", [
    (0.0, 10, 2.0, 0.2, 100.0),
    (0.2, 10, 2.0, 0.2, 50.0),            # RMS √(0.2 / 20) = 0.1 m, half the truncation
    (0.05, 10, 2.0, 0.2, 75.0),           # RMS 0.05 m
    (0.0125, 5, 1.0, 0.25, 80.0),         # RMS 0.05 m of 0.25 m
    (1.0, 10, 2.0, 0.2, 0.0),             # RMS 0.224 m, beyond the truncation: clipped
    (math.inf, 10, 2.0, 0.2, 0.0),
    (math.nan, 10, 2.0, 0.2, 0.0),
    (0.2, 0, 2.0, 0.2, 0.0),
])
def test_rep_score_by_hand(distance, frames, weight_sum, truncation, score):
    assert rep_score(distance, frames, weight_sum, truncation) == pytest.approx(score, abs=1e-12)


def test_a_repetition_held_5_cm_off_scores_80():
    """A 3-joint template sweeping 0.6 m along X in 40 frames (100 Hz); the learner rests in its
    start pose, performs it, rests in its end pose — always 5 cm above it.  The best match is
    the template's own 40 frames, each joint 5 cm off: SPRING distance 40 × 3 × 0.05² = 0.3
    (diagonal steps weigh 1), RMS 0.05 m, score 100 × (1 − 0.05 / 0.25) = 80."""
    n, offset = 40, np.array([0.0, 0.05, 0.0])
    s = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, n))
    base = np.array([[0.0, 1.4, 0.0], [0.2, 1.0, 0.0], [-0.2, 1.0, 0.0]])
    template = base[None] + 0.6 * s[:, None, None] * np.array([1.0, 0.0, 0.0])
    stream = [template[0] + offset] * 30 + list(template + offset) + [template[-1] + offset] * 30
    tracker = RepetitionTracker(template, 100.0)
    ended = [e for pose in stream for u in tracker.update((pose, 0.0)) for e in u.ended]
    ended += [e for u in tracker.finish() for e in u.ended]
    assert len(ended) == 1
    rep, start, end, distance, score = ended[0]
    assert end == 30 + n - 1
    assert distance == pytest.approx(n * 3 * 0.05 ** 2, rel=1e-9)
    assert score == pytest.approx(80.0, abs=1e-9)


#: recording, raised learner frames, joints carried with the wrist: the bundled CMU 02_05 from
#: 9.5 s to 12.0 s (its hand carried along), and OpenCap DJ1 from ``../shared``
RAISED = {"cmu": (lambda: cmu_02_05().slice_time(9.5, 12.0), 60, 140, ("r_hand",)),
          "dj1": (lambda: _load_shared("optical/opencap-subject4/DJ1.trc"), 100, 180, ())}


def _load_shared(relative: str):
    from coach_live.io import load_motion

    return load_motion(shared_file(relative))


@pytest.mark.parametrize("case", list(RAISED))
def test_the_running_score_is_the_rms_of_the_repetition_so_far(case):
    """The comparator on real data (the recording as expert, the recording with the right wrist
    raised 10 cm over a run of frames as learner): each frame's score is 100 × (1 − √(mean over
    the frames of the repetition so far and all joints of the squared joint distance) / 0.25),
    from the feedback's own distances; 100 until the wrist is raised.  Up to the expert's last
    frame: the repetition is over there."""
    from coach_live.engine.expert import Expert
    from coach_live.engine.offline import run_compare

    load, raise_from, raise_to, carried = RAISED[case]
    motion = load()
    expert = Expert.build(motion, case)
    learner, _ = raise_wrist(motion, expert, slice(raise_from, raise_to), 0.10)
    wr = motion.joints.index("r_wrist")
    for name in carried:
        learner.positions[:, motion.joints.index(name)] += learner.positions[:, wr] - motion.positions[:, wr]
    fbs, comp = run_compare(expert, learner)
    assert comp.reps.truncation_m == 0.25
    starts = [seg[0] for seg in comp.segments]                  # output frames where alignments restart
    first = max([s for s in starts if s < raise_from], default=0)   # the repetition holding the raise
    last = min([s for s in starts if s >= raise_from] + [len(fbs)])
    last = min([k for k in range(first, last) if fbs[k].expert_frame == expert.n_frames - 1] + [last])
    assert last > raise_to
    sq = np.array([np.sum(np.asarray(f.distance) ** 2) for f in fbs[first:last]])
    rms = np.sqrt(np.cumsum(sq) / (len(motion.joints) * np.arange(1, len(sq) + 1)))
    want = np.clip(100.0 * (1.0 - rms / 0.25), 0.0, 100.0)
    got = np.array([f.score for f in fbs[first:last]])
    assert np.allclose(got, want, atol=1e-9)
    assert np.allclose(got[:raise_from - 1 - first], 100.0, atol=1e-9)
    assert 85.0 < got[raise_to - first] < 99.0                    # the raise costs points, for good
