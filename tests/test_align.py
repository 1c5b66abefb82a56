"""Frame-level alignment: the online banded DTW against dtw-python (GPL, test-only oracle) and against
our own offline path; robustness of the local cost to one limb that is far off."""

from __future__ import annotations

import numpy as np
import pytest

from coach_live.engine.align import LocalCost, OnlineAligner, direct_cost_matrix, offline_path

dtw = pytest.importorskip("dtw")


def _pair(seed: int = 1, n: int = 90, t: int = 80, joints: int = 5):
    rng = np.random.default_rng(seed)
    expert = np.cumsum(rng.normal(scale=0.03, size=(n, joints, 3)), axis=0)
    warp = np.clip(np.cumsum(rng.uniform(0.6, 1.6, size=t)) - 1, 0, n - 1).astype(int)
    learner = expert[warp] + rng.normal(scale=0.01, size=(t, joints, 3))
    return expert, learner


def _weighted_asymmetric(w0: float, w1: float, w2: float):
    return dtw.StepPattern(np.array([[1, 1, 0, -1], [1, 0, 0, w0], [2, 1, 1, -1], [2, 0, 0, w1],
                                     [3, 1, 2, -1], [3, 0, 0, w2]], dtype=float), "N")


def _stream(aligner: OnlineAligner, poses) -> list:
    out = []
    for x in poses:
        out += aligner.update(x)
    return out + aligner.finish()


@pytest.mark.parametrize("loss", ["truncated", "squared", "euclidean"])
def test_open_end_asymmetric_distance_equals_dtw_python(loss):
    expert, learner = _pair()
    cost = direct_cost_matrix(learner, expert, loss=loss, truncation_m=0.05)
    ref = dtw.dtw(cost, step_pattern=dtw.asymmetric, open_end=True)
    al = OnlineAligner(expert, band=len(expert), loss=loss, truncation_m=0.05)
    out = _stream(al, learner)
    assert al.distance == pytest.approx(ref.distance, rel=1e-9)
    assert out[-1].expert_frame == ref.index2[-1]
    path, dist = offline_path(cost)
    assert np.array_equal(path, ref.index2)
    assert dist == pytest.approx(ref.distance, rel=1e-9)


def test_weighted_steps_equal_dtw_python_with_the_same_step_pattern():
    expert, learner = _pair(seed=4)
    cost = direct_cost_matrix(learner, expert)
    w = (1.5, 1.0, 1.5)
    ref = dtw.dtw(cost, step_pattern=_weighted_asymmetric(*w), open_end=True)
    al = OnlineAligner(expert, band=len(expert), step_weights=w)
    _stream(al, learner)
    assert al.distance == pytest.approx(ref.distance, rel=1e-9)
    path, dist = offline_path(cost, step_weights=w)
    assert dist == pytest.approx(ref.distance, rel=1e-9)
    assert np.array_equal(path, ref.index2)


def test_open_begin_equals_dtw_python():
    expert, learner = _pair(seed=2)
    part = learner[25:]
    cost = direct_cost_matrix(part, expert)
    ref = dtw.dtw(cost, step_pattern=dtw.asymmetric, open_end=True, open_begin=True)
    al = OnlineAligner(expert, band=len(expert))
    al.restart(lead_in=len(expert) - 1)
    _stream(al, part)
    assert al.distance == pytest.approx(ref.distance, rel=1e-9)


def test_symmetric1_prefix_sum_column_equals_dtw_python():
    expert, learner = _pair(seed=3)
    cost = direct_cost_matrix(learner, expert, loss="euclidean")
    ref = dtw.dtw(cost, step_pattern=dtw.symmetric1)
    al = OnlineAligner(expert, band=len(expert), pattern="symmetric1", loss="euclidean")
    _stream(al, learner)
    assert al.final_distance == pytest.approx(ref.distance, rel=1e-9)


def test_band_gives_the_same_answer_while_the_path_stays_inside():
    expert, learner = _pair(seed=5, n=300, t=280)
    full = OnlineAligner(expert, band=300)
    banded = OnlineAligner(expert, band=60)
    a, b = _stream(full, learner), _stream(banded, learner)
    assert [m.expert_frame for m in a] == [m.expert_frame for m in b]
    assert banded.distance == pytest.approx(full.distance, rel=1e-9)


def test_rebasing_keeps_a_long_stream_exact():
    """5,000 frames: the column is rebased every frame, the accumulated distance stays exact."""
    rng = np.random.default_rng(9)
    expert = np.cumsum(rng.normal(scale=0.03, size=(40, 3, 3)), axis=0)
    learner = expert[rng.integers(0, 40, size=5000)] + 0.3
    cost = direct_cost_matrix(learner, expert, loss="squared")
    ref = dtw.dtw(cost, step_pattern=dtw.asymmetric, open_end=True, distance_only=True)
    al = OnlineAligner(expert, band=40, loss="squared")
    for x in learner:
        al.update(x)
    assert al.distance == pytest.approx(ref.distance, rel=1e-9)


def test_fixed_lag_reports_each_frame_once_and_matches_the_offline_path_at_the_end():
    expert, learner = _pair(seed=6)
    lagged = _stream(OnlineAligner(expert, band=len(expert), lag=8), learner)
    assert [m.frame for m in lagged] == list(range(len(learner)))
    path, _ = offline_path(direct_cost_matrix(learner, expert))
    # the last frames are backtracked from the final best cell: the offline path itself
    assert [m.expert_frame for m in lagged[-8:]] == list(path[-8:])
    live = _stream(OnlineAligner(expert, band=len(expert)), learner)
    err_lag = np.mean(np.abs(np.array([m.expert_frame for m in lagged]) - path))
    err_live = np.mean(np.abs(np.array([m.expert_frame for m in live]) - path))
    assert err_lag <= err_live


def test_local_cost_expansion_equals_explicit_differences():
    expert, learner = _pair(seed=7)
    cost = LocalCost(expert, loss="truncated", truncation_m=0.04)
    assert np.allclose(cost.matrix(learner), direct_cost_matrix(learner, expert, truncation_m=0.04),
                       rtol=1e-9, atol=1e-15)


def test_invalid_joints_carry_no_weight():
    expert, learner = _pair(seed=8)
    x = learner[10].copy()
    x[2] = np.nan
    cost = LocalCost(expert, loss="squared")
    keep = [0, 1, 3, 4]
    want = direct_cost_matrix(learner[10:11, keep], expert[:, keep], loss="squared")[0]
    assert np.allclose(cost(x, 0, len(expert)), want, rtol=1e-9, atol=1e-15)


def test_robust_cost_aligns_where_the_rest_of_the_body_matches(shared):
    """OpenCap DJ1 with the right forearm rotated 40° about the elbow (12+ cm at the wrist) over
    frames 100–180: the truncated per-joint cost keeps the exact alignment, the full norm does not."""
    from coach_live.io import load_motion
    from _engine_util import descendants, rotate_limb, rotation

    m = load_motion(shared("optical/opencap-subject4/DJ1.trc"))
    el, wr = m.joints.index("r_elbow"), m.joints.index("r_wrist")
    axis = np.cross(m.positions[100, wr] - m.positions[100, el], [0.0, 1.0, 0.0])
    moved = ["r_wrist"] + descendants(m.joints, "r_wrist")
    learner = rotate_limb(m, "r_elbow", moved, rotation(axis, np.radians(40)), slice(100, 180))
    assert np.linalg.norm(learner.positions[100:180, wr] - m.positions[100:180, wr], axis=1).min() > 0.10

    def aligned(loss: str, weights=(1.5, 1.0, 1.5)) -> np.ndarray:
        al = OnlineAligner(m.positions, band=200, loss=loss, truncation_m=0.08, step_weights=weights)
        return np.array([al.update(x)[0].expert_frame for x in learner.positions])

    frames = np.arange(100, 180)
    assert np.array_equal(aligned("truncated")[frames], frames)
    assert not np.array_equal(aligned("euclidean", (1.0, 1.0, 1.0))[frames], frames)
