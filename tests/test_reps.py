"""Repetitions: SPRING against a brute-force subsequence search, the rest detector, and automatic
cutting of a real stream rest + trial + rest + trial + rest + trial.  The trials: the bundled
CMU dribble-and-shoot played at 1, 0.9 and 1.1 times its speed (on a fresh clone), and OpenCap
DJ1, DJ2 and DJ3 from ../shared; the bundled CMU 02_05 for continuous strikes."""

from __future__ import annotations

import numpy as np
import pytest

from coach_live.engine.align import direct_cost_matrix
from coach_live.engine.reps import RepetitionTracker, RestDetector, Spring


def _brute_force(cost: np.ndarray, weights=(1.0, 1.0, 1.0)) -> tuple[float, int, int]:
    """Best weighted-symmetric1 DTW over every stream subsequence (closed both ends), cell by cell."""
    wh, wd, wv = weights
    t_len, n = cost.shape
    best = (np.inf, -1, -1)
    for ts in range(t_len):
        col = np.empty(n)
        col[0] = wd * cost[ts, 0]
        for i in range(1, n):
            col[i] = col[i - 1] + wv * cost[ts, i]
        if col[-1] < best[0]:
            best = (col[-1], ts, ts)
        for te in range(ts + 1, t_len):
            new = np.empty(n)
            new[0] = col[0] + wh * cost[te, 0]
            for i in range(1, n):
                new[i] = min(new[i - 1] + wv * cost[te, i], col[i] + wh * cost[te, i], col[i - 1] + wd * cost[te, i])
            col = new
            if col[-1] < best[0]:
                best = (col[-1], ts, te)
    return best


def _planted(seed: int):
    rng = np.random.default_rng(seed)
    tpl = np.cumsum(rng.normal(scale=0.05, size=(20, 3, 3)), axis=0)
    noise = [tpl[0] + rng.normal(scale=0.3, size=(3, 3)) for _ in range(35)]
    idx = np.clip((np.arange(26) * 0.8).astype(int), 0, 19)
    seg = [tpl[i] + rng.normal(scale=0.01, size=(3, 3)) for i in idx]
    return tpl, np.array(noise + seg + noise[:25]), (35, 35 + len(seg) - 1)


@pytest.mark.parametrize("weights", [(1.0, 1.0, 1.0), (2.0, 1.0, 2.0)])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_spring_equals_brute_force_subsequence_search(seed, weights):
    tpl, stream, planted = _planted(seed)
    cost = direct_cost_matrix(stream, tpl, truncation_m=0.25)
    dist, ts, te = _brute_force(cost, weights)
    sp = Spring(tpl, threshold=dist * 2, truncation_m=0.25, step_weights=weights)
    found = []
    for x in stream:
        found += sp.update(x)
    found += sp.finish()
    assert len(found) == 1
    assert found[0].distance == pytest.approx(dist, rel=1e-9)
    assert (found[0].start, found[0].end) == (ts, te)
    assert abs(ts - planted[0]) <= 2 and abs(te - planted[1]) <= 2


def test_spring_reports_nothing_above_the_threshold():
    tpl, stream, _ = _planted(4)
    sp = Spring(tpl, threshold=1e-6, truncation_m=0.25)
    assert sum((sp.update(x) for x in stream), []) + sp.finish() == []


def test_spring_disarmed_starts_no_match():
    tpl, stream, _ = _planted(5)
    sp = Spring(tpl, threshold=10.0, truncation_m=0.25)
    assert sum((sp.update((x, False)) for x in stream), []) + sp.finish() == []


def test_rest_detector_needs_stillness_for_rest_s():
    det = RestDetector(100.0, speed_mps=0.1, rest_s=0.2)
    still = [np.zeros((3, 3))] * 30
    moving = [np.full((3, 3), 0.01 * k) for k in range(30)]       # 1 m/s
    flags = [det.update(x)[0] for x in still + moving + still]
    assert not any(flags[:20]) and all(flags[21:30])                # 20 still steps = 0.2 s
    assert not any(flags[31:60])
    assert flags[-1] and not flags[75]


def _trials(source: str) -> list:
    """Three real trials of one movement: the bundled dribble-and-shoot at 1, 0.9 and 1.1 times
    its speed, or (``"DJ"``) the shared OpenCap drop jumps DJ1, DJ2 and DJ3."""
    from _bundled import dribble_shoot
    from _engine_util import time_warp
    from conftest import shared_file
    from coach_live.io import load_motion

    if source == "DJ":
        return [load_motion(shared_file(f"optical/opencap-subject4/DJ{i}.trc")) for i in (1, 2, 3)]
    m = dribble_shoot()
    return [time_warp(m, np.arange(0.0, m.duration, speed / m.rate_hz)) for speed in (1.0, 0.9, 1.1)]


def _rest_and_reps(source: str = "dribble"):
    """The trials of :func:`_trials`, each after 100 still frames of its first pose, with a
    60-frame blend back to the next one's start between them and 160 frames back to rest after."""
    from _engine_util import blend, concat, hold

    ms = _trials(source)
    parts, bounds, n, prev = [], [], 0, None
    for m in ms:
        p = m.positions
        if prev is not None:                      # walk back to the start, then stand still
            parts.append(blend(prev, p[0], 60))
            n += 60
        parts.append(hold(p[0], 100))
        n += 100
        parts.append(p)
        bounds.append((n, n + len(p) - 1))
        n += len(p)
        prev = p[-1]
    parts += [blend(prev, ms[0].positions[0], 60), hold(ms[0].positions[0], 100)]
    return ms, concat(parts, ms[0]), bounds


def _leaves_rest(positions: np.ndarray, rate_hz: float, speed_mps: float) -> int:
    """Ground truth for a trial alone: the first frame whose mean joint speed (horizontal root
    motion removed, as repetition matching sees the body) reaches the rest threshold."""
    feature = positions - positions[:, :1] * np.array([1.0, 0.0, 1.0])
    speed = np.linalg.norm(np.diff(feature, axis=0), axis=2).mean(axis=1) * rate_hz
    assert (speed >= speed_mps).any()
    return int(np.argmax(speed >= speed_mps)) + 1


@pytest.mark.parametrize("source", ["dribble", "DJ"])
def test_three_repetitions_are_found_in_a_stream(source):
    from coach_live.engine.config import EngineConfig
    from coach_live.engine.expert import Expert
    from coach_live.engine.offline import run_compare

    ms, stream, bounds = _rest_and_reps(source)
    expert = Expert.build(ms[0], "first")
    cfg = EngineConfig()
    feedback, comp = run_compare(expert, stream, cfg)
    reps = comp.repetitions
    assert len(reps) == 3
    rate = expert.rate_hz
    got = [(round(r.start_s * rate), round(r.end_s * rate)) for r in reps]
    # a repetition starts where the learner leaves rest and ends where the match ends; the truth
    # comes from each trial alone: where it was planted plus its own still lead-in, and its last frame
    truth = [(ps + _leaves_rest(m.positions, rate, cfg.rest_speed_mps), pe) for m, (ps, pe) in zip(ms, bounds)]
    for (gs, ge), (ts, te) in zip(got, truth):
        assert abs(gs - ts) <= 5 and abs(ge - te) <= 5, (got, truth)
    # the repetition's start event comes at its start
    starts = [round(ev.time_s * rate) for f in feedback for ev in f.events if ev.kind == "start"]
    assert [abs(s - gs) <= 1 for s, (gs, _) in zip(starts, got)] == [True] * 3, (starts, got)
    assert reps[0].score > 90 and all(0 <= r.score <= 100 for r in reps)
    kinds = [(ev.kind, ev.rep_id) for f in feedback for ev in f.events]
    assert kinds == [("start", 0), ("end", 0), ("start", 1), ("end", 1), ("start", 2), ("end", 2)]
    # each repetition restarted the alignment near the expert's start, within a few frames of
    # where it starts (the stream begins between repetitions: its first segment comes at the
    # learner's first start pose)
    starts = [seg.frame for seg in comp.segments]
    ends = [-1] + [ge for _, ge in got]
    for (gs, _), prev_end in zip(got, ends):
        assert any(prev_end < s <= gs + 3 for s in starts), (starts, got)   # at the start pose, before it moves
    # (plus the frames the learner is already into its trial, for a trial that moves from its
    # first frame, without a still lead-in, as the dribble-and-shoot does)
    for seg in comp.segments:
        into = max([seg.frame - ps for ps, pe in bounds if ps <= seg.frame <= pe] + [0])
        assert feedback[seg.frame].expert_frame <= expert.lead_in + 2 + into, (seg.frame, bounds)


def test_rest_only_stream_has_no_repetition():
    from coach_live.engine.config import EngineConfig
    from coach_live.engine.expert import Expert
    from coach_live.engine.offline import run_compare
    from _engine_util import concat, hold

    ms = _trials("dribble")
    expert = Expert.build(ms[0], "first")
    _, comp = run_compare(expert, concat([hold(ms[1].positions[0], 400)], ms[1]), EngineConfig())
    assert comp.repetitions == []


def test_tracker_reset_reproduces():
    params = RepetitionTracker._unit_test_params()[0]
    items = RepetitionTracker._conformance_inputs(params, 200, np.random.default_rng(0))
    tr = RepetitionTracker(**params)
    first = [tr.update(i)[0] for i in items]
    tr.reset()
    second = [tr.update(i)[0] for i in items]
    assert [(u.started, u.rep_id, len(u.ended)) for u in first] == [(u.started, u.rep_id, len(u.ended)) for u in second]
    assert sum(len(u.ended) for u in first) >= 2


def test_repetition_starts_where_the_learner_leaves_rest():
    """A template that begins standing still: SPRING's own start floats inside the stillness, the
    reported start is the first frame whose speed reaches the rest threshold (computed here from
    the stream itself), whatever the length of the still lead-in before it."""
    rng = np.random.default_rng(11)
    moves = np.cumsum(rng.normal(scale=0.02, size=(40, 4, 3)), axis=0)
    tpl = np.concatenate([np.repeat(moves[:1], 15, axis=0), moves])     # 15 still frames, then motion
    for lead in (30, 45, 70):
        stream = np.concatenate([np.repeat(tpl[:1], lead, axis=0), tpl, np.repeat(tpl[-1:], 40, axis=0)])
        tr = RepetitionTracker(tpl, 100.0, speed_mps=0.12, rest_s=0.1)
        ups = [tr.update((x, 0.0))[0] for x in stream]
        ended = [e for u in ups for e in u.ended] + [e for u in tr.finish() for e in u.ended]
        assert len(ended) == 1
        _, start, end, _, score = ended[0]
        speed = np.linalg.norm(np.diff(stream, axis=0), axis=2).mean(axis=1) * 100.0
        truth = int(np.argmax(speed >= 0.12)) + 1
        assert start == truth, (lead, start, truth)
        assert abs(end - (lead + len(tpl) - 1)) <= 2 and score > 90
        assert [k for k, u in enumerate(ups) if u.started] == [truth]


def _strikes(motion) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground truth from the data alone (no detector): each strike is one full extension of the
    right arm (hand–shoulder distance peak above 0.5 m, prominence 0.15 m, peaks ≥ 0.5 s apart);
    returns the extension frames, each strike's fastest right-hand frame (the speed peak between
    the midpoints to its neighbours) and the hand height at full extension."""
    from scipy.signal import find_peaks

    hand, shoulder = motion.joint("r_hand"), motion.joint("r_shoulder")
    reach = np.linalg.norm(hand - shoulder, axis=1)
    ext, _ = find_peaks(reach, height=0.5, prominence=0.15, distance=int(0.5 * motion.rate_hz))
    speed = np.nan_to_num(np.linalg.norm(np.diff(hand, axis=0), axis=1))
    cuts = np.r_[0, (ext[:-1] + ext[1:]) // 2, len(speed)]
    fastest = np.array([a + int(np.argmax(speed[a:b])) for a, b in zip(cuts[:-1], cuts[1:])])
    return ext, fastest, hand[ext, 1]


@pytest.fixture(scope="module")
def cmu_strike():
    """The bundled CMU 02_05 trial and the demo's expert: its first strike, cut as the demo cuts it."""
    from coach_live.cli.demo import first_strike
    from coach_live.engine.expert import Expert
    from coach_live.io import load_motion
    from coach_live.paths import bundled_data_dir

    trial = load_motion(bundled_data_dir() / "cmu_02_05.c3d")
    start, stop = first_strike(trial.times, trial.joint("r_hand"), trial.rate_hz)
    return trial, Expert.build(trial, "strike", start=start, stop=stop), (start, stop)


def test_continuous_strikes_are_counted_without_rest(cmu_strike):
    """The CMU trial never rests (mean joint speed < 0.12 m/s on 5 % of frames, never for 0.2 s
    around a strike): it holds nine strikes, three at each of three heights.  Against its first
    strike as the expert, exactly the strikes at the expert's height count (the lower ones are
    further from it than standing still is), each bracketing its own extension and speed peak,
    with scores; the cut itself brackets the first strike."""
    from coach_live.engine.offline import run_compare

    trial, expert, (cut0, cut1) = cmu_strike
    ext, fastest, height = _strikes(trial)
    assert len(ext) == 9
    rate = trial.rate_hz
    assert cut0 < trial.times[fastest[0]] < cut1 and cut0 < trial.times[ext[0]] < cut1
    assert (trial.times[ext[1]] > cut1)                                   # one strike, not two
    same = np.flatnonzero(np.abs(height - height[0]) < 0.1)               # strikes like the expert's
    assert 1 < len(same) < len(ext)
    _, comp = run_compare(expert, trial)
    reps = comp.repetitions
    got = [(round(r.start_s * rate), round(r.end_s * rate)) for r in reps]
    assert len(reps) == len(same), (got, ext[same])
    for (s, e), k in zip(got, same):
        assert s < fastest[k] < e and s < ext[k] < e, (got, fastest, ext)
    others = np.setdiff1d(np.arange(len(ext)), same)
    assert not any(s < ext[k] < e for s, e in got for k in others)
    assert [r.rep_id for r in reps] == list(range(len(reps)))
    assert reps[0].score > 85 and all(0 < r.score <= 100 for r in reps)
    # a new repetition restarted the alignment: no repetition ends with the expert stuck at its end
    assert len(comp.segments) > len(reps)


def test_a_looping_replay_counts_the_strikes_again(cmu_strike):
    """The demo's learner: the trial replayed twice in a row (as the NatNet simulator loops it)."""
    from coach_live.engine.offline import run_compare
    from _engine_util import concat

    trial, expert, _ = cmu_strike
    ext, _, height = _strikes(trial)
    same = ext[np.abs(height - height[0]) < 0.1]
    looped = concat([trial.positions, trial.positions], trial)
    feedback, comp = run_compare(expert, looped)
    rate, n = trial.rate_hz, trial.n_frames
    got = [(round(r.start_s * rate), round(r.end_s * rate)) for r in comp.repetitions]
    truth = list(same) + list(same + n)
    assert len(got) == len(truth), (got, truth)
    assert all(s < k < e for (s, e), k in zip(got, truth)), (got, truth)
    ends = [ev.rep_id for f in feedback for ev in f.events if ev.kind == "end"]
    assert ends == list(range(len(truth)))


def test_standing_still_in_any_pose_of_a_one_arm_template_is_no_repetition(cmu_strike):
    """ε comes from the template's own scale: the strike moves one arm, so holding its cheapest
    pose matches it within the fixed 0.15 m RMS — a false repetition that ``still_ratio`` rejects."""
    from coach_live.engine.align import direct_cost_matrix
    from coach_live.engine.comparator import Comparator

    _, expert, _ = cmu_strike
    comp = Comparator(expert)
    pos = comp._expert_pos
    tpl = pos - pos[:, :1] * np.array([1.0, 0.0, 1.0])     # the comparator's matching pose: root's horizontal removed
    cost = direct_cost_matrix(tpl, tpl, truncation_m=0.25)       # holding pose k against the template
    best = int(np.argmin(cost.sum(axis=1)))

    def reps_holding(k: int, **kw) -> list:
        tr = RepetitionTracker(tpl, expert.rate_hz, **kw)
        ups = [tr.update((tpl[k], 0.0))[0] for _ in range(2 * len(tpl))] + tr.finish()
        return [e for u in ups for e in u.ended]

    assert np.sqrt(cost[best].sum() / (len(tpl) * tpl.shape[1])) < 0.15   # within the fixed acceptance
    assert len(reps_holding(best, still_ratio=10.0)) == 1           # so without the rule: a "repetition"
    assert reps_holding(best) == [] and reps_holding(0) == []


def test_spring_cost_of_a_frame_with_gaps_is_not_lower():
    """Missing joints are left out and the seen ones scaled to the full weight; with none seen a
    frame costs the maximum, so a stretch of gaps can never pass for a match."""
    from coach_live.engine.align import LocalCost
    from coach_live.engine.reps import seen_cost

    rng = np.random.default_rng(2)
    tpl = rng.normal(size=(10, 4, 3))
    cost = LocalCost(tpl, truncation_m=0.5)
    x = tpl[3] + 0.1
    gap = x.copy()
    gap[1] = np.nan
    full, part = seen_cost(cost, x), seen_cost(cost, gap)
    seen = [0, 2, 3]
    direct = np.minimum(((tpl[:, seen] - x[seen]) ** 2).sum(axis=2), 0.25).sum(axis=1) * 4 / 3
    assert np.allclose(part, direct) and np.allclose(full[3], 4 * 0.03)
    assert np.all(seen_cost(cost, np.full((4, 3), np.nan)) == 4 * 0.25)


def _with_gaps(positions: np.ndarray) -> np.ndarray:
    """A copy with joints missing as dropped markers are: one joint NaN on every 9th frame, a
    second one for a stretch, and one frame with nothing seen."""
    p = positions.copy()
    p[::9, 2] = np.nan
    p[300:340, 7] = np.nan
    p[500] = np.nan
    return p


def test_rest_detector_speed_equals_numpy_on_real_data_with_gaps():
    """Per frame: the mean speed of the joints seen in both frames (numpy), and at rest once it
    has stayed below the threshold for rest_s."""
    _, stream, _ = _rest_and_reps()
    rate = stream.rate_hz
    pos = _with_gaps(stream.positions)
    norms = np.linalg.norm(np.diff(pos, axis=0), axis=2)
    seen = np.isfinite(norms)
    want = np.where(seen.any(axis=1), np.nansum(norms, axis=1) / np.maximum(seen.sum(axis=1), 1), 0.0) * rate
    det = RestDetector(rate, speed_mps=0.12, rest_s=0.2)
    flags, speeds = [], []
    for x in pos:
        flags += det.update(x)
        speeds.append(det.speed)
    assert np.allclose(speeds[1:], want, rtol=1e-12, atol=0)
    still = 0
    for k, v in enumerate(want):                     # the rest rule, from the numpy speeds
        still = still + 1 if v < 0.12 else 0
        assert flags[k + 1] == (still >= det.frames)
    assert not flags[0] and any(flags) and not all(flags)


def test_tracker_root_option_equals_removing_the_root_beforehand():
    """``root`` removes the root's horizontal position inside the kernel: the same updates as
    feeding the tracker poses with it removed (template and stream), also across gaps."""
    ms, stream, _ = _rest_and_reps()
    h = np.array([1.0, 0.0, 1.0])
    tpl = np.nan_to_num(ms[0].positions)
    pos = _with_gaps(stream.positions) + [0.7, 0.0, -1.2]          # somewhere else in the room
    feature = lambda p: p - p[..., :1, :] * h
    raw = RepetitionTracker(tpl, stream.rate_hz, root=0)
    pre = RepetitionTracker(feature(tpl), stream.rate_hz)
    a = [raw.update((x, 0.5))[0] for x in pos] + raw.finish()
    b = [pre.update((x, 0.5))[0] for x in feature(pos)] + pre.finish()
    assert a == b
    assert sum(len(u.ended) for u in a) >= 1


@pytest.mark.parametrize("max_template", [300, 100])
def test_tracker_on_real_data_with_gaps_equals_spring_and_the_rest_detector(max_template):
    """The tracker's one-kernel frame against its parts run on their own, on rest + trial + rest +
    trial + rest + trial (the dribble-and-shoot) with gaps (matched at stride 1 and 3): the same
    at-rest flags and speeds as a RestDetector, and the three repetitions end where SPRING alone
    (fed every stride-th frame) reports its matches, with the same distances."""
    ms, stream, _ = _rest_and_reps()
    tpl = np.nan_to_num(ms[0].positions)
    pos = _with_gaps(stream.positions)
    tr = RepetitionTracker(tpl, stream.rate_hz, max_template=max_template)
    det = RestDetector(stream.rate_hz)
    ended = []
    for t, x in enumerate(pos):
        u = tr.update((x, (t % 400) / 400))[0]
        assert u.at_rest == det.update(x)[0]
        assert tr.rest.speed == pytest.approx(det.speed, rel=1e-12, abs=0)
        ended += u.ended
    sp = Spring(tpl[::tr.stride], threshold=tr.spring.threshold, truncation_m=0.25, step_weights=(2.0, 1.0, 2.0))
    found = sum((sp.update(x) for x in pos[::tr.stride]), []) + sp.finish()
    assert len(ended) == len(found) == 3
    for (_, _, end, dist, _), m in zip(ended, found):
        assert end == m.end * tr.stride
        assert dist == pytest.approx(m.distance, rel=1e-12, abs=1e-12)


def test_tracker_refuses_poses_of_another_skeleton():
    tpl = np.cumsum(np.random.default_rng(4).normal(scale=0.03, size=(25, 3, 3)), axis=0)
    tr = RepetitionTracker(tpl, 100.0)
    with pytest.raises(ValueError, match="poses must be"):
        tr.update((tpl[0, :2], 0.0))
    with pytest.raises(ValueError, match="local costs"):
        tr.spring.step(np.zeros(5))
