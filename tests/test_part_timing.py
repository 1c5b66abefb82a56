"""Too fast / too slow per body part: one limb time-warped relative to its parent joint.

The learners are real recordings in which only one limb's motion relative to the joint it hangs
from is replayed on another clock: slower (0.7x) for a second, then faster for 0.6 s until it has
caught up (1.5x), then in time again; every other joint is untouched.  The warped limb must read
slow then fast, every other moving joint ok.  Truth per learner frame comes from the warp itself:
``slow`` where the limb's clock runs at 0.7, ``fast`` where it runs at 1.5, counted on the
joint-frames where the expert's joint moves and the limb's bone moves relative to its parent
(where it does not, no clock can be seen).

Recordings: the bundled CMU 02_05 (right-arm strikes) and CMU dribble-and-shoot (walking legs)
run on a fresh clone; OpenCap DJ1, squats1/squatsAsym1 and a 360 Hz golf swing from
``../shared`` add breadth where present.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from coach_live.engine.config import EngineConfig
from coach_live.engine.expert import Expert
from coach_live.errors import ConfigError
from coach_live.io import load_motion
from coach_live.model import TIMING_FAST, TIMING_OK, TIMING_SLOW, Motion
from conftest import shared_file
from _bundled import cmu_02_05, dribble_shoot

SLOW, FAST = 0.7, 1.5          # the limb's clock: 1 s at 0.7x loses 0.3 s, 0.6 s at 1.5x wins it back
SUBJECT4 = "optical/opencap-subject4/{}.trc"
ARM = ("r_shoulder", ("r_elbow", "r_wrist", "r_hand"))
LEG = ("l_hip", ("l_knee", "l_ankle", "l_heel", "l_toe"))
FOREARM = ("r_elbow", ("r_wrist", "r_hand"))
#: recording, warp starts (s), limb: DJ1 (a drop jump's arm swing and landing), squats1 (five
#: squats) and the bundled CMU 02_05 (right-arm strikes) and dribble-and-shoot (its legs walk)
CASES = {"DJ1-arm": ("DJ1", (0.6,), ARM), "DJ1-leg": ("DJ1", (0.6,), LEG),
         "squats1-arm": ("squats1", (1.0, 4.0, 7.0, 10.0), ARM),
         "cmu-arm": ("cmu", (1.0, 4.0, 7.0, 10.0, 13.0), ARM),
         "cmu-forearm": ("cmu", (1.0, 4.0, 7.0, 10.0, 13.0), FOREARM),
         "dribble-leg": ("dribble", (0.5, 2.3), LEG)}
_BUILT: dict = {}


def _recording(name: str) -> Motion:
    if name == "cmu":
        return cmu_02_05()
    if name == "dribble":
        return dribble_shoot()
    return load_motion(shared_file(SUBJECT4.format(name)))


def _expert(name: str) -> Expert:
    if name not in _BUILT:
        _BUILT[name] = Expert.build(_recording(name), name)
    return _BUILT[name]


def limb_clock(n: int, rate_hz: float, starts: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The limb's clock: (source frame, clock rate) per learner frame, 1:1 except from each start
    1 s at ``SLOW`` and then 0.6 s at ``FAST``, after which it is back in time."""
    t = np.arange(n) / rate_hz
    rate = np.ones(n)
    for t0 in starts:
        rate[(t >= t0) & (t < t0 + 1.0)] = SLOW
        rate[(t >= t0 + 1.0) & (t < t0 + 1.6)] = FAST
    return np.concatenate([[0.0], np.cumsum(rate[:-1])]), rate


def limb_warp(positions: np.ndarray, joints: tuple[str, ...], pivot: str, moved: list[str],
              source: np.ndarray) -> np.ndarray:
    """``positions`` with each ``moved`` joint's offset from ``pivot`` taken at frame ``source[k]``
    (linear interpolation over the valid samples); the pivot and every other joint unchanged."""
    out = positions.copy()
    frames = np.arange(len(positions))
    p = joints.index(pivot)
    for name in moved:
        j = joints.index(name)
        rel = positions[:, j] - positions[:, p]
        for c in range(3):
            ok = np.isfinite(rel[:, c])
            out[:, j, c] = positions[:, p, c] + np.interp(source, frames[ok], rel[ok, c])
    return out


def _truth(rate: np.ndarray) -> np.ndarray:
    return np.where(rate == SLOW, TIMING_SLOW, np.where(rate == FAST, TIMING_FAST, TIMING_OK))


def _shares(timing, truth, moving, seen, warped):
    """(warped limb right where its clock is off, slow phase, fast phase, rest ok) over moving joint-frames."""
    off = moving[:, warped] & seen[:, warped] & (truth[:, None] != TIMING_OK)
    right = timing[:, warped] == truth[:, None]
    slow = off & (truth[:, None] == TIMING_SLOW)
    fast = off & (truth[:, None] == TIMING_FAST)
    rest = moving[:, ~warped]
    return (right[off].mean(), right[slow].mean(), right[fast].mean(),
            (timing[:, ~warped] == TIMING_OK)[rest].mean())


def _analyse(case: str, part_timing: bool = True):
    """The warped learner through a TemporalAnalyzer fed the true body alignment (frame k = k)."""
    from coach_live.engine.temporal import TemporalAnalyzer
    name, starts, (pivot, moved) = CASES[case]
    ex = _expert(name)
    expert = np.nan_to_num(ex.positions)
    moved = [j for j in moved if j in ex.joints]
    source, rate = limb_clock(len(expert), ex.rate_hz, starts)
    learner = limb_warp(expert, ex.joints, pivot, moved, source)
    ta = TemporalAnalyzer(expert, ex.rate_hz, ex.joints, profile=ex.profile, part_timing=part_timing)
    timing = np.array([ta.update((k, learner[k], k))[0][1] for k in range(len(learner))])
    warped = np.isin(ex.joints, moved)
    seen = ta._local_moving[np.clip(np.rint(source).astype(int), 0, len(expert) - 1)]
    return _shares(timing, _truth(rate), ta._moving, seen, warped)


@pytest.mark.parametrize("case", list(CASES))
def test_the_warped_limb_reads_slow_then_fast_and_the_rest_ok(case):
    warped, slow, fast, rest = _analyse(case)
    # measured: warped 0.86–0.90 (the misses are the ~0.1 s after each change of clock), rest 1.0
    assert warped >= 0.8 and slow >= 0.75 and fast >= 0.7, (warped, slow, fast)
    assert rest >= 0.98, rest


@pytest.mark.parametrize("case", ["DJ1-arm", "cmu-arm", "dribble-leg"])
def test_one_whole_body_path_does_not_single_the_limb_out(case):
    warped, _, _, _ = _analyse(case, part_timing=False)
    assert warped <= 0.05


def _compare(case: str, part_timing: bool = True):
    """The warped recording (not its canonical form) through the whole comparator."""
    from coach_live.engine.offline import run_compare
    name, starts, (pivot, moved) = CASES[case]
    rec = _recording(name)
    moved = [j for j in moved if j in rec.joints]
    source, rate = limb_clock(rec.n_frames, rec.rate_hz, starts)
    pos = limb_warp(rec.positions, rec.joints, pivot, moved, source)
    learner = replace(rec, positions=pos, valid=rec.valid & np.isfinite(pos).all(axis=2))
    cfg = EngineConfig(part_timing=part_timing)
    feedback, comp = run_compare(_expert(name), learner, cfg)
    inside = [f for f in feedback if not f.cue]                # frames inside a repetition
    k = np.clip([f.frame for f in inside], 0, len(rate) - 1)
    ef = np.array([f.expert_frame for f in inside])
    timing = np.array([f.timing for f in inside])
    ta = comp.temporal
    seen = ta._local_moving[np.clip(np.rint(source[k]).astype(int), 0, len(ta._moving) - 1)]
    warped = np.isin(comp.joints, moved)
    tempo = np.array([f.tempo for f in feedback])
    return _shares(timing, _truth(rate[k]), ta._moving[ef], seen, warped), tempo


@pytest.mark.parametrize("case", ["DJ1-arm", "squats1-arm", "cmu-arm"])
def test_through_the_comparator(case):
    (warped, slow, fast, rest), tempo = _compare(case)
    # measured: warped 0.87–0.91, rest 0.966–0.999 (a late arm still pulls the body's match a little)
    assert warped >= 0.75 and slow >= 0.7 and fast >= 0.6, (warped, slow, fast)
    assert rest >= 0.95, rest
    assert np.isfinite(tempo).all() and (tempo > 0).all()


#: expert (recording, cut in s) and learner of a real pair: squatsAsym1 against squats1 (whole,
#: and its first squat); CMU 02_05's first two strikes (1.0–4.0 s) against the whole recording
PAIRS = {"squats1": (("squats1", None), "squatsAsym1"), "squats1-first": (("squats1", (0.0, 2.6)), "squatsAsym1"),
         "cmu-two-strikes": (("cmu", (1.0, 4.0)), "cmu")}


@pytest.mark.parametrize("pair", list(PAIRS))
def test_every_tempo_of_a_real_pair_is_a_positive_ratio(pair):
    """Another performance against the expert: live matches that go back used to give negative
    tempos (the slope of a retreating path)."""
    from coach_live.engine.offline import run_compare
    (name, cut), learner = PAIRS[pair]
    start, stop = cut or (None, None)
    expert = Expert.build(_recording(name), name, start=start, stop=stop)
    feedback, _ = run_compare(expert, _recording(learner))
    tempo = np.array([f.tempo for f in feedback])
    assert len(feedback) > 1000 and np.isfinite(tempo).all() and tempo.min() > 0


def _at_100_hz(motion: Motion) -> Motion:
    """The same samples labelled 100 Hz (a capture rate where 5 samples are 0.05 s)."""
    return replace(motion, times=np.arange(motion.n_frames) / 100.0, rate_hz=100.0)


#: recording (bundled CMU 02_05, also relabelled 100 Hz; a shared 360 Hz golf swing),
#: its rate, the run length 0.05 s is there, and whether the stored 5-sample events are reused
OLD_FILES = {"cmu-at-100hz": (lambda: _at_100_hz(_recording("cmu")), 100.0, 5, True),
             "cmu": (lambda: _recording("cmu"), 120.0, 6, False),
             "golf-360hz": (lambda: load_motion(shared_file("optical/golf-gears/C3D_TA_Driver.c3d")), 360.0, 18, False)}


@pytest.mark.parametrize("case", list(OLD_FILES))
def test_an_old_expert_file_with_a_threshold_in_samples(case, tmp_path):
    """Files written before the threshold was a duration store it in samples (5) and no
    ``threshold_s``.  At 100 Hz 5 samples are the default 0.05 s, so the stored events are used
    as they are; at 120 Hz (360 Hz) they are 42 ms (14 ms), so the events are found again at 6
    (18) samples."""
    from coach_live.engine.comparator import Comparator
    from coach_live.engine.temporal import expert_timing_profile
    load, rate, threshold, reused = OLD_FILES[case]
    ex = Expert.build(load(), "old")
    path = ex.save(tmp_path / "old.npz")
    with np.load(path) as z:
        data = {k: z[k] for k in z.files if k != "profile_threshold_s"}
    data["profile_threshold"] = np.array(5)
    data["profile_event_value"] = data["profile_event_value"] + 1.0       # marks the stored events
    data["profile_activity"] = np.zeros((ex.n_frames, len(ex.joints)))    # an old key, unused now
    settings = json.loads(str(data["settings_json"]))
    settings.pop("extremum_threshold_s")
    data["settings_json"] = np.array(json.dumps({**settings, "extremum_threshold": 5}))
    np.savez(path, **data)
    old = Expert.load(path)
    ta = Comparator(old).temporal
    assert ta.rate_hz == rate and ta.threshold == threshold
    if reused:
        assert np.array_equal(ta._values, data["profile_event_value"])
    else:
        fresh = expert_timing_profile(np.nan_to_num(old.positions), rate, threshold_s=0.05)
        assert int(fresh["threshold"]) == threshold
        assert np.array_equal(ta._index, fresh["event_index"]) and np.array_equal(ta._values, fresh["event_value"])


def test_config_fields_are_checked_in_one_line():
    cfg = EngineConfig()
    assert cfg.extremum_threshold_s == 0.05 and cfg.part_timing is True
    assert cfg.event_weights == ((1, 5, 1, 1), (5, 1, 1, 1), (1, 1, 0, 8), (1, 1, 8, 0))
    table = [[1, 5, 1, 1], [5, 1, 1, 1], [1, 1, 0, 8], [1, 1, 8, 0.5]]
    assert EngineConfig.from_dict({"event_weights": table}).event_weights[3] == (1.0, 1.0, 8.0, 0.5)
    assert EngineConfig().to_dict()["event_weights"][0] == [1.0, 5.0, 1.0, 1.0]
    for bad, name in (({"extremum_threshold_s": 0}, "extremum_threshold_s"),
                      ({"extremum_threshold_s": float("inf")}, "extremum_threshold_s"),
                      ({"event_weights": [[1, 2], [3, 4]]}, "event_weights"),
                      ({"event_weights": np.full((4, 4), -1.0).tolist()}, "event_weights"),
                      ({"extremum_threshold": 5}, "extremum_threshold_s")):
        with pytest.raises(ConfigError, match=name) as err:
            EngineConfig.from_dict(bad)
        assert "\n" not in str(err.value)


def _cmu_learner():
    """CMU 02_05 with the right arm on the ``cmu-arm`` clock."""
    name, starts, _ = CASES["cmu-arm"]
    rec = _recording(name)
    source, _ = limb_clock(rec.n_frames, rec.rate_hz, starts)
    pos = limb_warp(rec.positions, rec.joints, *ARM[:1], [j for j in ARM[1] if j in rec.joints], source)
    return replace(rec, positions=pos, valid=rec.valid & np.isfinite(pos).all(axis=2))


def test_comparator_controls_weights_and_threshold():
    """Swapping the valley/peak weights (a valley then pairs best with a peak) leaves more
    matches of unlike type, which are no segment boundaries; a coarser threshold finds fewer
    expert extrema.  Both reach the running analysis through the comparator's controls."""
    from coach_live.engine.comparator import Comparator
    from coach_live.engine.events import TABLE_4_1
    from coach_live.engine.extrema import PEAK, VALLEY
    swapped = TABLE_4_1.copy()
    swapped[[VALLEY, PEAK]] = swapped[[PEAK, VALLEY]]
    frames = list(_cmu_learner().frames())
    counts = {}
    for name, table in (("table 4.1", TABLE_4_1), ("swapped", swapped)):
        comp = Comparator(_expert("cmu"))
        comp.set_event_weights(table.tolist())
        for f in frames:
            comp.update(f)
        counts[name] = (comp.temporal.anchors, comp.temporal.rejected)
        assert np.array_equal(comp.temporal.weights, table)
    assert counts["swapped"][0] < counts["table 4.1"][0] and counts["swapped"][1] > counts["table 4.1"][1], counts
    comp = Comparator(_expert("cmu"))
    events = len(comp.temporal._kinds)
    comp.set_extremum_threshold(0.2)
    assert comp.temporal.threshold == 24 and len(comp.temporal._kinds) < events
    out = [fb for f in frames for fb in comp.update(f)]
    assert out and all((fb.tempo > 0).all() for fb in out)
    for bad in (0.0, -1.0, float("nan"), "fast"):
        with pytest.raises(ValueError):
            comp.set_extremum_threshold(bad)
    with pytest.raises(ValueError, match="4x4"):
        comp.set_event_weights([[1.0]])


def test_engine_control_commands(tmp_path):
    from coach_live import wire
    from coach_live.runtime.engine_proc import EngineProcess
    from _runtime_util import ipc
    path = _expert("cmu").save(tmp_path / "cmu.npz")
    engine = EngineProcess(str(path), frames=ipc(tmp_path, "frames"), feedback=ipc(tmp_path, "feedback"),
                           control=ipc(tmp_path, "control"))
    try:
        frames = list(_cmu_learner().frames("p1"))
        for f in frames[:80]:
            engine.handle(wire.encode_frame(f))
        table = [[1, 1, 1, 1], [1, 1, 1, 1], [1, 1, 0, 8], [1, 1, 8, 0]]
        assert engine.control({"cmd": "set_event_weights", "value": table}) == {"ok": True, "event_weights": table}
        assert engine.control({"cmd": "set_extremum_threshold", "value": 0.08}) == \
            {"ok": True, "extremum_threshold_s": 0.08}
        ta = engine.performers["p1"].comparator.temporal
        assert ta.threshold == 10 and np.array_equal(ta.weights, table)
        for req, why in (({"cmd": "set_event_weights", "value": [[1, 2]]}, "4x4"),
                         ({"cmd": "set_event_weights", "value": "heavy"}, "4x4"),
                         ({"cmd": "set_extremum_threshold", "value": 0}, "positive number of seconds"),
                         ({"cmd": "set_extremum_threshold", "value": "x"}, "float")):
            reply = engine.control(req)
            assert reply["ok"] is False and why in reply["error"] and "\n" not in reply["error"]
        assert engine.settings == {"event_weights": table, "extremum_threshold_s": 0.08}
    finally:
        engine.close()
