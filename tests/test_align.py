"""Frame-level alignment: the online banded DTW against dtw-python (GPL, test-only oracle) and against
our own offline path; robustness of the local cost to one limb that is far off.

Real data: the bundled CMU 02_05 (two of its strikes as a pair); OpenCap DJ1/DJ2 from
``../shared`` for breadth where present."""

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


def _cmu(start: float, stop: float):
    from _bundled import cmu_02_05

    return cmu_02_05().slice_time(start, stop)


def _shared_motion(name: str):
    from conftest import shared_file
    from coach_live.io import load_motion

    return load_motion(shared_file(f"optical/opencap-subject4/{name}.trc"))


#: a real recording and the learner frames whose right forearm is turned: the bundled CMU 02_05
#: from 9.5 s to 12.0 s (three strikes; frames 40–119) and OpenCap DJ1 (``../shared``; 100–179)
TURNED = {"cmu": (lambda: _cmu(9.5, 12.0), 40, 120), "DJ1": (lambda: _shared_motion("DJ1"), 100, 180)}


@pytest.mark.parametrize("case", list(TURNED))
def test_robust_cost_aligns_where_the_rest_of_the_body_matches(case):
    """A real recording with the right forearm (and what hangs from it) rotated 40° about the
    elbow (12+ cm at the wrist) over 80 frames: the truncated per-joint cost keeps the exact
    alignment, the full norm does not."""
    from _engine_util import descendants, rotate_limb, rotation

    load, first, stop = TURNED[case]
    m = load()
    el, wr = m.joints.index("r_elbow"), m.joints.index("r_wrist")
    axis = np.cross(m.positions[first, wr] - m.positions[first, el], [0.0, 1.0, 0.0])
    moved = ["r_wrist"] + descendants(m.joints, "r_wrist")
    learner = rotate_limb(m, "r_elbow", moved, rotation(axis, np.radians(40)), slice(first, stop))
    assert np.linalg.norm(learner.positions[first:stop, wr] - m.positions[first:stop, wr], axis=1).min() > 0.10

    def aligned(loss: str, weights=(1.5, 1.0, 1.5)) -> np.ndarray:
        al = OnlineAligner(m.positions, band=200, loss=loss, truncation_m=0.08, step_weights=weights)
        return np.array([al.update(x)[0].expert_frame for x in learner.positions])

    frames = np.arange(first, stop)
    assert np.array_equal(aligned("truncated")[frames], frames)
    assert not np.array_equal(aligned("euclidean", (1.0, 1.0, 1.0))[frames], frames)


#: real pairs, (expert, learner): OpenCap DJ2 against DJ1 (``../shared``); in the bundled CMU 02_05
#: the strike from 2.5 s to 4.1 s against the one from 1.0 s to 2.6 s
PAIRS = {"DJ2-DJ1": (lambda: _shared_motion("DJ1"), lambda: _shared_motion("DJ2")),
         "cmu-strikes": (lambda: _cmu(1.0, 2.6), lambda: _cmu(2.5, 4.1))}


@pytest.fixture(params=list(PAIRS))
def engine_case(request):
    """A real pair, the learner with joints missing: every 5th frame one joint flagged invalid,
    every 7th frame one joint NaN (as a dropped marker arrives)."""
    expert_of, learner_of = PAIRS[request.param]
    expert = np.nan_to_num(expert_of().positions)
    learner = learner_of().positions.copy()
    t_len, j = learner.shape[:2]
    valid = np.ones((t_len, j), dtype=bool)
    valid[::5, 3] = False
    learner[::7, 11] = np.nan
    seen = valid & np.isfinite(learner).all(axis=2)
    # the reference cost, row by row from explicit differences with the missing joints' weight 0
    cost = np.vstack([direct_cost_matrix(np.nan_to_num(learner[t:t + 1]), expert, weights=seen[t] * 1.0)
                      for t in range(t_len)])
    return expert, learner, valid, cost


def test_engine_config_on_real_data_equals_the_offline_path(engine_case):
    """The engine's default step weights and lag, full band (exact): the live match of every
    frame is the argmin of the offline open-end column, the final distance the offline one, and
    the lagged path ends on the offline path."""
    expert, learner, valid, cost = engine_case
    w, lag = (1.5, 1.0, 1.5), 3
    live = OnlineAligner(expert, band=len(expert), step_weights=w)
    lagged = OnlineAligner(expert, band=len(expert), step_weights=w, lag=lag)
    got_live, got_lag = [], []
    for x, v in zip(learner, valid):
        got_live += live.update((x, v))
        got_lag += lagged.update((x, v))
    got_lag += lagged.finish()
    path, dist = offline_path(cost, step_weights=w)
    assert lagged.distance == pytest.approx(dist, rel=1e-12)
    assert [m.frame for m in got_lag] == list(range(len(learner)))
    assert [m.expert_frame for m in got_lag[-lag:]] == list(path[-lag:])
    for t in range(0, len(learner), 9):
        p, d = offline_path(cost[:t + 1], step_weights=w)
        assert got_live[t].expert_frame == p[-1]
        assert got_live[t].distance == pytest.approx(d, rel=1e-12)


def test_band_and_lag_on_real_data_keep_the_full_band_path(engine_case):
    """The default band (a quarter behind, three quarters ahead) with a lag gives the same
    frames as the full band while the path stays inside it."""
    expert, learner, valid, _ = engine_case
    kw = dict(step_weights=(1.5, 1.0, 1.5), lag=3)
    full = _stream(OnlineAligner(expert, band=len(expert), **kw), list(zip(learner, valid)))
    banded = _stream(OnlineAligner(expert, band=120, **kw), list(zip(learner, valid)))
    assert [m.expert_frame for m in banded] == [m.expert_frame for m in full]


def test_symmetric1_column_equals_the_cell_by_cell_recurrence():
    from coach_live.engine.align import symmetric1_column

    rng = np.random.default_rng(11)
    prev, c = rng.uniform(0, 5, size=50), rng.uniform(0, 1, size=50)
    out = np.empty(50)
    symmetric1_column(prev, c, 0.7, out)
    want = np.empty(50)
    want[0] = c[0] + 0.7
    for i in range(1, 50):
        want[i] = c[i] + min(want[i - 1], prev[i], prev[i - 1])
    assert np.allclose(out, want, rtol=1e-12, atol=0)


def test_weights_and_missing_joints_together():
    """Per-joint weights, a joint flagged invalid and another NaN: both carry no weight."""
    expert, learner = _pair(seed=12, joints=6)
    w = np.array([1.0, 0.5, 2.0, 1.5, 0.0, 1.0])
    x = learner[20].copy()
    x[1] = np.nan
    valid = np.ones(6, dtype=bool)
    valid[3] = False
    for loss in ("truncated", "squared", "euclidean"):
        cost = LocalCost(expert, loss=loss, truncation_m=0.05, weights=w)
        want = direct_cost_matrix(np.nan_to_num(x)[None], expert, loss=loss, truncation_m=0.05,
                                  weights=w * [1, 0, 1, 0, 1, 1])[0]
        assert np.allclose(cost(x, 0, len(expert), valid), want, rtol=1e-12, atol=1e-15)
        assert np.allclose(cost(x, 7, 30, valid), want[7:30], rtol=1e-12, atol=1e-15)


def test_joint_sq_equals_explicit_differences():
    expert, learner = _pair(seed=13)
    got = LocalCost(expert).joint_sq(learner[4], 10, 40)
    assert np.allclose(got, ((expert[10:40] - learner[4]) ** 2).sum(axis=2), rtol=1e-12, atol=0)


def test_mismatched_poses_are_refused():
    """The kernels index without bounds checks, so a pose of another skeleton must not reach them."""
    expert, learner = _pair(seed=14, joints=5)
    al = OnlineAligner(expert, band=30)
    with pytest.raises(ValueError, match="poses must be"):
        al.update(learner[0, :4])
    with pytest.raises(ValueError, match="valid flags"):
        al.update((learner[0], np.ones(4, dtype=bool)))
    with pytest.raises(ValueError, match="outside"):
        LocalCost(expert)(learner[0], 10, len(expert) + 1)
