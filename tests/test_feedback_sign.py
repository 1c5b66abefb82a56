"""The sign of the spatial difference, end to end: diff = expert − learner, the way the learner
should move (eq. 4.7 of the source design), pinned where a user meets it.

A real learner with its right forearm turned up about the elbow over a known run of frames so
that, on the expert's (the recording's own) bone lengths, the right wrist is 10 cm higher
(``_raised_util.raise_wrist``; no bone changes length):

- ``cmu``: the bundled CMU 02_05 from 9.5 s to 12.0 s (three strikes with the forearm near
  horizontal), raised over frames 60–139; its right hand is carried along with the wrist (the
  same shift), so wrist and hand are both 10 cm higher and the hand bone keeps its length.
- ``dj1`` (``../shared``, for breadth): OpenCap DJ1, raised over frames 100–179; OpenCap's arm
  ends at the wrist.

The learner is higher, so every output must say *down*: ``dy = −0.10`` (to 1 mm) in the compare
CLI's CSV, the same in the live engine's feedback over ZeroMQ with the directive "right wrist:
10 cm lower", and an arrow drawn from the learner's wrist to the expert's, its head at the
expert's.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

from coach_live.cli import main
from coach_live.engine.expert import Expert
from coach_live.engine.offline import compare_motion
from coach_live.io import load_motion, save_motion
from coach_live.model import Feedback
from coach_live.runtime.bus import Publisher, Subscriber
from conftest import shared_file
from _bundled import cmu_02_05
from _raised_util import raise_wrist
from _runtime_util import control, ipc, join, start, stop, wait_for

RAISE_M = 0.10
#: recording loader, first and stop learner frame of the raise, joints carried with the wrist
CASES = {"cmu": (lambda: cmu_02_05().slice_time(9.5, 12.0), 60, 140, ("r_hand",)),
         "dj1": (lambda: load_motion(shared_file("optical/opencap-subject4/DJ1.trc")), 100, 180, ())}


@pytest.fixture(scope="module")
def raised(request, tmp_path_factory):
    """The recording, its expert and the raised-wrist learner (also as files), see
    :func:`raise_wrist`; ``moved``: the wrist and the joints carried with it."""
    load, first, stop_, carried = CASES[request.param]
    motion = load()
    expert = Expert.build(motion, request.param)
    learner, want = raise_wrist(motion, expert, slice(first, stop_), RAISE_M)
    wr = motion.joints.index("r_wrist")
    for name in carried:                       # the same shift as the wrist: bone lengths kept
        learner.positions[:, motion.joints.index(name)] += learner.positions[:, wr] - motion.positions[:, wr]
    d = tmp_path_factory.mktemp("sign")
    expert.save(d / "expert.npz")
    save_motion(learner, d / "raised.npz")
    return {"dir": d, "motion": motion, "expert": expert, "learner": learner, "want": want, "wrist": wr,
            "moved": [wr] + [motion.joints.index(n) for n in carried], "first": first, "stop": stop_,
            "inside": range(first + 1, stop_ - 1)}   # output frames the B-spline does not mix with unraised ones


BOTH = pytest.mark.parametrize("raised", list(CASES), indirect=True)
BUNDLED = pytest.mark.parametrize("raised", ["cmu"], indirect=True)


@BOTH
def test_the_learner_was_raised_as_described(raised):
    """The construction itself: bone lengths kept, wrist higher, nothing else moved but the
    joints carried with the wrist, by the wrist's shift."""
    motion, pos = raised["motion"], raised["learner"].positions
    j, wr, first, stop_ = motion.joints, raised["wrist"], raised["first"], raised["stop"]
    bones = [(j.index(p), j.index(c)) for p, c in motion.skeleton.bones()]
    for p, c in bones:
        assert np.allclose(np.linalg.norm(pos[:, c] - pos[:, p], axis=1),
                           np.linalg.norm(motion.positions[:, c] - motion.positions[:, p], axis=1)), (j[p], j[c])
    assert (pos[first:stop_, wr, 1] - motion.positions[first:stop_, wr, 1] > 0.09).all()
    for m in raised["moved"]:
        assert np.allclose(pos[:, m] - motion.positions[:, m], pos[:, wr] - motion.positions[:, wr])
    assert np.array_equal(np.delete(pos, raised["moved"], axis=1), np.delete(motion.positions, raised["moved"], axis=1))
    assert (raised["want"][first:stop_, 1] == pytest.approx(-RAISE_M))


def _aligned(raised, expert_frames: dict[int, int]) -> list[int]:
    """The raised frames (``inside``) matched to the same expert frame, where the expected
    difference is known (elsewhere the alignment stalls a frame and the whole body differs a
    little); at least half of them, else the test says nothing."""
    inside = raised["inside"]
    same = [k for k in inside if expert_frames[k] == k]
    assert len(same) >= len(inside) // 2, same
    return same


@BOTH
def test_compare_csv_says_minus_ten_centimetres_in_y(raised, tmp_path):
    out = tmp_path / "diff.csv"
    d = raised["dir"]
    assert main(["compare", str(d / "expert.npz"), str(d / "raised.npz"), "-o", str(out)]) == 0
    with out.open() as fh:
        rows = [r for r in csv.DictReader(fh)]
    want, joints = raised["want"], raised["motion"].joints
    moved = {joints[m] for m in raised["moved"]}
    wrist = {int(r["frame"]): r for r in rows if r["joint"] == "r_wrist"}
    frames = _aligned(raised, {k: int(r["expert_frame"]) for k, r in wrist.items()})
    for r in rows:
        if r["joint"] in moved and int(r["frame"]) in frames:
            k = int(r["frame"])
            assert float(r["dy"]) == pytest.approx(-RAISE_M, abs=1e-3), (k, r["joint"])
            assert abs(float(r["dx"]) - want[k, 0]) < 0.003 and abs(float(r["dz"]) - want[k, 2]) < 0.003, k
            assert float(r["distance"]) == pytest.approx(np.linalg.norm([float(r[c]) for c in ("dx", "dy", "dz")]))
    assert len([r for r in rows if r["joint"] in moved and int(r["frame"]) in frames]) == len(moved) * len(frames)
    before = set(range(raised["first"] - 1))
    others = [r for r in rows if r["joint"] not in moved and int(r["frame"]) in set(frames) | before]
    assert max(abs(float(r[c])) for r in others for c in ("dx", "dy", "dz")) < 1e-3
    assert all(abs(float(r["dy"])) < 1e-3 for r in rows if r["joint"] in moved and int(r["frame"]) in before)


def _live(eps: dict, learner, needed: set[int], tries: int = 3) -> dict[int, Feedback]:
    """The engine's feedback for ``learner`` streamed as a driver does, by output frame.  A new
    subscription may miss the first messages, so until ``needed`` frames all came back the
    stream is sent again as a new performer."""
    viewer = Subscriber(eps["feedback"], ("feedback/",))
    driver = Publisher(eps["frames"])
    try:
        join(driver, viewer, "frame/")
        for attempt in range(tries):
            pid = f"p{attempt + 1}"
            for f in learner.frames(pid):
                driver.send_frame(f)
            driver.send_end(pid)
            got: dict[int, Feedback] = {}
            while (m := viewer.recv(30.0)) is not None and not (m.kind == "end" and m.name == pid):
                if m.kind == "feedback" and m.name == pid:
                    got[m.body.frame] = m.body
            if needed <= got.keys():
                return got
        raise AssertionError(f"the engine's feedback for frames {min(needed)}–{max(needed)} never all came")
    finally:
        driver.close()
        viewer.close()


@BUNDLED
def test_live_engine_feedback_points_down(raised, tmp_path):
    """A real engine process (expert file), frames in and feedback out over ZeroMQ."""
    eps = {k: ipc(tmp_path, k) for k in ("frames", "feedback", "control")}
    engine = start("engine", "--expert", str(raised["dir"] / "expert.npz"), "--frames", eps["frames"],
                   "--feedback", eps["feedback"], "--control", eps["control"])
    try:
        wait_for(lambda: engine.poll() is not None or _answers(eps["control"]), 60)
        assert engine.poll() is None, engine.communicate()
        got = _live(eps, raised["learner"], set(raised["inside"]))
    finally:
        stop(engine)
    wr, want = raised["wrist"], raised["want"]
    for k in _aligned(raised, {k: fb.expert_frame for k, fb in got.items()}):
        fb = got[k]
        for m in raised["moved"]:
            assert fb.diff[m, 1] == pytest.approx(-RAISE_M, abs=1e-3), k
            assert np.abs(fb.diff[m, [0, 2]] - want[k, [0, 2]]).max() < 0.003, k
        assert np.allclose(fb.diff, fb.expert - fb.learner, atol=1e-12)
        arrow = {a.name: a for a in fb.arrows}["r_wrist"]
        assert arrow.visible and np.allclose(arrow.vector, fb.diff[wr]) and np.allclose(arrow.origin, fb.learner[wr])
        assert fb.directive.startswith("right wrist: 10 cm lower"), (k, fb.directive)


def _answers(endpoint: str) -> bool:
    try:
        return control(endpoint, {"cmd": "stats"}, timeout_s=0.5)["ok"]
    except TimeoutError:
        return False


@BUNDLED
def test_viewer_arrow_runs_from_the_learner_wrist_to_the_expert_wrist(raised):
    """What the renderer is given for the engine's feedback: the shaft starts at the learner's
    wrist and the arrow head's tip (the cone's apex, instance end ``b``) is the expert's wrist,
    10 cm below it."""
    from coach_live.viewer.renderer import arrow_instances
    from coach_live.viewer.scene import LEARNER_ARROW_RGBA, ViewState, build_scene

    fbs = compare_motion(raised["expert"], raised["learner"])
    same = _aligned(raised, {f.frame: f.expert_frame for f in fbs})
    fb = fbs[same[len(same) // 2]]                                            # mid-raise
    wr = raised["wrist"]
    arrows = build_scene(fb, ViewState(sensitivity=0.05)).learner_arrows
    assert [a.name for a in arrows] == [raised["motion"].joints[m] for m in raised["moved"]]   # the wrist first
    a = arrows[0]
    assert np.allclose(a.origin, fb.learner[wr]) and np.allclose(a.origin + a.vector, fb.expert[wr])
    assert a.vector[1] == pytest.approx(-RAISE_M, abs=1e-3)
    shafts, heads = arrow_instances(arrows, LEARNER_ARROW_RGBA)
    tail, neck, tip = shafts[0, 0:3], heads[0, 0:3], heads[0, 3:6]
    assert np.allclose(tail, fb.learner[wr], atol=1e-6) and np.allclose(shafts[0, 3:6], neck)
    assert np.allclose(tip, fb.expert[wr], atol=1e-6)
    assert tip[1] - tail[1] == pytest.approx(a.vector[1], abs=1e-6)          # the drawn arrow: 10 cm down
    assert np.linalg.norm(tip - neck) < np.linalg.norm(neck - tail)            # the head is the far end


@pytest.mark.parametrize("raised,settings,said", [
    ("cmu", {}, "right wrist: 10 cm lower"),              # the hand too, but it hangs a bone further out
    ("cmu", {"level": "segment"}, "right hand: 10 cm lower"),   # wrist and hand, both 10 cm
    ("dj1", {"level": "segment"}, "right hand: 10 cm lower"),   # OpenCap has no hand: the wrist alone
    ("cmu", {"level": "limb"}, "right arm: 5 cm lower"),  # shoulder, elbow, wrist, hand: 20 cm / 4
    ("dj1", {"level": "limb"}, "right arm: 3 cm lower"),  # shoulder, elbow, wrist: 10 cm / 3
    ("cmu", {"sensitivity_m": 0.5}, ""),                  # above every arrow
    ("cmu", {"enabled": {"r_wrist": False, "r_hand": False}}, ""),   # hidden: nothing else is off
], indirect=["raised"])
def test_the_engine_directive_obeys_level_sensitivity_and_hidden_joints(raised, settings, said):
    """The same learner through the engine with other settings: the directive names the group
    at the level, says nothing when no arrow is drawn, and never a hidden joint."""
    from coach_live.engine.config import EngineConfig

    fbs = compare_motion(raised["expert"], raised["learner"], EngineConfig(**settings))
    frames = _aligned(raised, {f.frame: f.expert_frame for f in fbs})
    assert all(fbs[k].directive.startswith(said) if said else fbs[k].directive == "" for k in frames)
    for name in settings.get("enabled", {}):
        assert not any(name.replace("r_", "right ") in f.directive for f in fbs)
