"""The sign of the spatial difference, end to end: diff = expert − learner, the way the learner
should move (eq. 4.7 of the source design), pinned where a user meets it.

One real learner: OpenCap DJ1 with its right forearm turned up about the elbow over frames
100–179 so that, on the expert's (DJ1's own) bone lengths, the right wrist is 10 cm higher
(``_raised_util.raise_wrist``; no bone changes length).  The learner is higher, so every output
must say *down*: ``dy = −0.10`` (to 1 mm) in the compare CLI's CSV, the same in the live
engine's feedback over ZeroMQ with the directive "right wrist: 10 cm lower", and an arrow drawn
from the learner's wrist to the expert's, its head at the expert's.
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
from _raised_util import raise_wrist
from _runtime_util import control, ipc, join, start, stop, wait_for

DJ1 = "optical/opencap-subject4/DJ1.trc"
RAISE_M = 0.10
FIRST, STOP = 100, 180                 # learner frames with the raised wrist
INSIDE = range(FIRST + 1, STOP - 1)    # output frames the B-spline does not mix with unraised ones


@pytest.fixture(scope="module")
def raised(tmp_path_factory):
    """DJ1, its expert and the raised-wrist learner (also as files), see :func:`raise_wrist`."""
    motion = load_motion(shared_file(DJ1))
    expert = Expert.build(motion, "dj1")
    learner, want = raise_wrist(motion, expert, slice(FIRST, STOP), RAISE_M)
    d = tmp_path_factory.mktemp("sign")
    expert.save(d / "dj1.npz")
    save_motion(learner, d / "raised.npz")
    return {"dir": d, "expert": expert, "learner": learner, "want": want, "wrist": motion.joints.index("r_wrist")}


def test_the_learner_was_raised_as_described(raised):
    """The construction itself: forearm length kept, wrist higher, nothing else moved."""
    motion = load_motion(shared_file(DJ1))
    j, pos = motion.joints, raised["learner"].positions
    el, wr = j.index("r_elbow"), raised["wrist"]
    assert np.allclose(np.linalg.norm(pos[:, wr] - pos[:, el], axis=1),
                       np.linalg.norm(motion.positions[:, wr] - motion.positions[:, el], axis=1))
    assert (pos[FIRST:STOP, wr, 1] - motion.positions[FIRST:STOP, wr, 1] > 0.09).all()
    assert np.array_equal(np.delete(pos, wr, axis=1), np.delete(motion.positions, wr, axis=1))
    assert (raised["want"][FIRST:STOP, 1] == pytest.approx(-RAISE_M))


def _aligned(expert_frames: dict[int, int]) -> list[int]:
    """The frames of ``INSIDE`` matched to the same expert frame, where the expected difference
    is known (elsewhere the alignment stalls a frame and the whole body differs a little); at
    least half of them, else the test says nothing."""
    same = [k for k in INSIDE if expert_frames[k] == k]
    assert len(same) >= len(INSIDE) // 2, same
    return same


def test_compare_csv_says_minus_ten_centimetres_in_y(raised, tmp_path):
    out = tmp_path / "diff.csv"
    d = raised["dir"]
    assert main(["compare", str(d / "dj1.npz"), str(d / "raised.npz"), "-o", str(out)]) == 0
    with out.open() as fh:
        rows = [r for r in csv.DictReader(fh)]
    wrist = {int(r["frame"]): r for r in rows if r["joint"] == "r_wrist"}
    want = raised["want"]
    frames = _aligned({k: int(r["expert_frame"]) for k, r in wrist.items()})
    for k in frames:
        r = wrist[k]
        assert float(r["dy"]) == pytest.approx(-RAISE_M, abs=1e-3), k
        assert abs(float(r["dx"]) - want[k, 0]) < 0.003 and abs(float(r["dz"]) - want[k, 2]) < 0.003, k
        assert float(r["distance"]) == pytest.approx(np.linalg.norm([float(r[c]) for c in ("dx", "dy", "dz")]))
    others = [r for r in rows if r["joint"] != "r_wrist" and int(r["frame"]) in set(frames) | set(range(FIRST - 1))]
    assert max(abs(float(r[c])) for r in others for c in ("dx", "dy", "dz")) < 1e-3
    assert all(abs(float(wrist[k]["dy"])) < 1e-3 for k in range(FIRST - 1))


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


def test_live_engine_feedback_points_down(raised, tmp_path):
    """A real engine process (expert file), frames in and feedback out over ZeroMQ."""
    eps = {k: ipc(tmp_path, k) for k in ("frames", "feedback", "control")}
    engine = start("engine", "--expert", str(raised["dir"] / "dj1.npz"), "--frames", eps["frames"],
                   "--feedback", eps["feedback"], "--control", eps["control"])
    try:
        wait_for(lambda: engine.poll() is not None or _answers(eps["control"]), 60)
        assert engine.poll() is None, engine.communicate()
        got = _live(eps, raised["learner"], set(INSIDE))
    finally:
        stop(engine)
    wr, want = raised["wrist"], raised["want"]
    for k in _aligned({k: fb.expert_frame for k, fb in got.items()}):
        fb = got[k]
        assert fb.diff[wr, 1] == pytest.approx(-RAISE_M, abs=1e-3), k
        assert np.abs(fb.diff[wr, [0, 2]] - want[k, [0, 2]]).max() < 0.003, k
        assert np.allclose(fb.diff, fb.expert - fb.learner, atol=1e-12)
        arrow = {a.name: a for a in fb.arrows}["r_wrist"]
        assert arrow.visible and np.allclose(arrow.vector, fb.diff[wr]) and np.allclose(arrow.origin, fb.learner[wr])
        assert fb.directive.startswith("right wrist: 10 cm lower"), (k, fb.directive)


def _answers(endpoint: str) -> bool:
    try:
        return control(endpoint, {"cmd": "stats"}, timeout_s=0.5)["ok"]
    except TimeoutError:
        return False


def test_viewer_arrow_runs_from_the_learner_wrist_to_the_expert_wrist(raised):
    """What the renderer is given for the engine's feedback: the shaft starts at the learner's
    wrist and the arrow head's tip (the cone's apex, instance end ``b``) is the expert's wrist,
    10 cm below it."""
    from coach_live.viewer.renderer import arrow_instances
    from coach_live.viewer.scene import LEARNER_ARROW_RGBA, ViewState, build_scene

    fb = compare_motion(raised["expert"], raised["learner"])[140]
    wr = raised["wrist"]
    arrows = build_scene(fb, ViewState(sensitivity=0.05)).learner_arrows
    assert [a.name for a in arrows] == ["r_wrist"]
    a = arrows[0]
    assert np.allclose(a.origin, fb.learner[wr]) and np.allclose(a.origin + a.vector, fb.expert[wr])
    assert a.vector[1] == pytest.approx(-RAISE_M, abs=1e-3)
    shafts, heads = arrow_instances(arrows, LEARNER_ARROW_RGBA)
    tail, neck, tip = shafts[0, 0:3], heads[0, 0:3], heads[0, 3:6]
    assert np.allclose(tail, fb.learner[wr], atol=1e-6) and np.allclose(shafts[0, 3:6], neck)
    assert np.allclose(tip, fb.expert[wr], atol=1e-6)
    assert tip[1] == pytest.approx(tail[1] - RAISE_M, abs=1e-6)
    assert np.linalg.norm(tip - neck) < np.linalg.norm(neck - tail)            # the head is the far end


@pytest.mark.parametrize("settings,said", [
    ({}, "right wrist: 10 cm lower"),
    ({"level": "segment"}, "right hand: 10 cm lower"),     # OpenCap has no hand: the wrist alone
    ({"level": "limb"}, "right arm: 3 cm lower"),          # shoulder, elbow, wrist: 10 cm / 3
    ({"sensitivity_m": 0.5}, ""),                          # above every arrow
    ({"enabled": {"r_wrist": False}}, ""),                 # hidden: nothing else is off
])
def test_the_engine_directive_obeys_level_sensitivity_and_hidden_joints(raised, settings, said):
    """The same learner through the engine with other settings: the directive names the group
    at the level, says nothing when no arrow is drawn, and never a hidden joint."""
    from coach_live.engine.config import EngineConfig

    fbs = compare_motion(raised["expert"], raised["learner"], EngineConfig(**settings))
    frames = _aligned({f.frame: f.expert_frame for f in fbs})
    assert all(fbs[k].directive.startswith(said) if said else fbs[k].directive == "" for k in frames)
    if "enabled" in settings:
        assert not any("right wrist" in f.directive for f in fbs)
