"""Inertial learner through the engine: expert the package's CMU 02_05, learner the bundled CMU
basketball dribble-and-shoot synthesised as 8 IMUs and streamed over ptys through the Xbus driver,
gets the same arrows as the optical dribble — in a Comparator, and through the engine process over
real ZeroMQ sockets, where the engine itself chooses the per-frame placement for a stream whose
frames say they are inertial."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from _runtime_util import ipc
from _xbus_util import run_chain
from conftest import shared_file
from coach_live.inertial.body import Body
from coach_live.io import load_motion
from coach_live.model import Frame
from coach_live.paths import bundled_data_dir
from simulators.imu_synth import LOWER_BODY_8, synthesize


def _arrow_differences(opt, ine):
    by_o, by_i = {f.frame: f for f in opt}, {f.frame: f for f in ine}
    d = []
    for k in sorted(set(by_o) & set(by_i)):
        a = {x.name: x.vector for x in by_o[k].arrows}
        b = {x.name: x.vector for x in by_i[k].arrows}
        d += [np.linalg.norm(a[n] - b[n]) for n in a if n in b]
    return np.array(d)


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """CMU 02_05 (the expert), the dribble, and the dribble as the Xbus driver delivers it from
    8 virtual MTis on ptys: the learner part of its frames (after the synthesised calibration
    pose), re-timed from 0."""
    expert_motion = load_motion(bundled_data_dir() / "cmu_02_05.c3d")
    learner_motion = load_motion(shared_file("optical/cmu/cmu_dribble_shoot_basketball.c3d"))
    syn = synthesize(learner_motion)
    body = Body(syn.offsets, {s: s for s in LOWER_BODY_8})
    frames, _, _ = run_chain([syn.recordings[s] for s in LOWER_BODY_8], body,
                             tmpdir=str(tmp_path_factory.mktemp("xbus")))
    measured = [j for j, e in zip(body.joints, body.estimated) if not e]
    idx = [body.joints.index(j) for j in measured]
    t_pre = (len(syn.reference.times) - len(learner_motion.times)) / learner_motion.rate_hz
    learner = [Frame("p1", k, f.time_s - t_pre, f.capture_ns, tuple(measured), f.positions[idx],
                     np.ones(len(idx), bool), source=f.source)
               for k, f in enumerate(f for f in frames if f.time_s >= t_pre - 1e-6)]
    return expert_motion, learner_motion, measured, learner


def test_inertial_learner_gets_the_optical_arrows(chain, record_property):
    from coach_live.engine.comparator import Comparator
    from coach_live.engine.config import EngineConfig
    from coach_live.engine.expert import Expert
    from coach_live.engine.offline import compare_motion

    expert_motion, learner_motion, measured, learner = chain
    assert {f.source for f in learner} == {"inertial"}  # what the Xbus driver says its frames are
    # inertial sensors do not measure where the body is, only its posture: place every frame
    cfg = EngineConfig(placement="per_frame")
    expert = Expert.build(expert_motion.select(measured), "cmu_02_05", config=cfg)
    optical = compare_motion(expert, learner_motion.select(measured), cfg)
    comp = Comparator(expert, cfg)
    inertial = []
    for f in learner:
        inertial += comp.update(f)
    inertial += comp.finish()
    assert len(inertial) >= len(optical) - 3
    d = _arrow_differences(optical, inertial)
    record_property("arrow_difference_cm", float(100 * d.mean()))
    print(f"arrows inertial vs optical: mean {100 * d.mean():.2f} cm, p95 {100 * np.percentile(d, 95):.2f} cm")
    assert len(d) > 100 and d.mean() < 0.03 and np.percentile(d, 95) < 0.03


def _through_engine(expert_path, streams, placements, tmp_path):
    """Send each performer's frames through an EngineProcess on real ZeroMQ sockets (ipc), then
    an end of stream; returns (feedback per performer, notices, performer summaries)."""
    from coach_live.runtime.bus import Publisher, Subscriber
    from coach_live.runtime.engine_proc import EngineProcess

    eps = {k: ipc(tmp_path, k) for k in ("frames", "feedback", "control")}
    engine = EngineProcess(str(expert_path), frames=eps["frames"], feedback=eps["feedback"],
                           control=eps["control"], placements=placements, mirror_frames=False,
                           status_period_s=0.1, stale_after_s=None)  # frames captured earlier, sent at once
    halt = threading.Event()
    thread = threading.Thread(target=engine.run, args=(halt,))
    thread.start()
    viewer = Subscriber(eps["feedback"], ("feedback/", "status/engine"))
    driver = Publisher(eps["frames"], hwm=100_000)
    out: dict[str, list] = {pid: [] for pid in streams}
    notices: list[str] = []
    summaries: dict = {}
    try:
        assert driver.wait_subscribed("frame/", 10.0), "the engine never subscribed to frames"
        deadline = time.monotonic() + 10
        while (m := viewer.recv(0.2)) is None or m.kind != "status":  # the viewer is attached
            assert time.monotonic() < deadline, "no status/engine reached the viewer"
        for pid, frames in streams.items():
            for k, f in enumerate(frames):
                f.performer_id, f.seq = pid, k
                driver.send_frame(f)
            driver.send_end(pid)
        open_ = set(streams)
        deadline = time.monotonic() + 60
        while open_ or not summaries:
            assert time.monotonic() < deadline, f"feedback of {sorted(open_)} did not end"
            m = viewer.recv(1.0)
            if m is None:
                continue
            if m.kind == "feedback":
                out[m.name].append(m.body)
            elif m.kind == "end":
                open_.discard(m.name)
            elif m.kind == "status":
                notices += m.body.get("notices", [])
                if not open_:
                    summaries = m.body["performers"]
    finally:
        halt.set()
        thread.join(10)
        driver.close()
        viewer.close()
    return out, notices, summaries


def test_engine_places_an_inertial_learner_every_frame(chain, tmp_path, record_property):
    """Inertial and optical dribble through one engine with its default config (placement "once"):
    the engine sees the inertial source in the first frame and places every frame, and its arrows
    are those of the optical stream placed every frame (pinned so, as a session config may; an
    inertial suit measures posture only, so that is the optical path it can match) within 3 cm.
    The same inertial stream pinned to "once" shows the false arrow the choice avoids."""
    from coach_live.engine.expert import Expert

    expert_motion, learner_motion, measured, learner = chain
    expert_path = Expert.build(expert_motion.select(measured), "cmu_02_05").save(tmp_path / "cmu_02_05.npz")
    optical = list(learner_motion.select(measured).frames())
    for f in optical:
        f.source = "optical"
    pinned = [Frame(f.performer_id, f.seq, f.time_s, f.capture_ns, f.joints, f.positions, f.valid,
                    source=f.source) for f in learner]
    fb, notices, summaries = _through_engine(
        expert_path, {"opt": optical, "ine": learner, "pinned": pinned},
        {"opt": "per_frame", "pinned": "once"}, tmp_path)
    assert {p: summaries[p]["placement"] for p in fb} == {"opt": "per_frame", "ine": "per_frame",
                                                          "pinned": "once"}
    ine_notes = [n for n in notices if "'ine'" in n]
    assert len(ine_notes) == 1 and "placement per_frame" in ine_notes[0] and "inertial" in ine_notes[0]
    assert any("'pinned'" in n and "placement once" in n and "session config" in n for n in notices)
    assert len(fb["ine"]) >= len(fb["opt"]) - 3
    d = _arrow_differences(fb["opt"], fb["ine"])
    wrong = _arrow_differences(fb["opt"], fb["pinned"])
    record_property("engine_arrow_difference_cm", float(100 * d.mean()))
    print(f"engine, inertial vs optical arrows: mean {100 * d.mean():.2f} cm, p95 "
          f"{100 * np.percentile(d, 95):.2f} cm; placed once: mean {100 * wrong.mean():.2f} cm, "
          f"p95 {100 * np.percentile(wrong, 95):.2f} cm")
    assert len(d) > 100 and d.mean() < 0.03 and np.percentile(d, 95) < 0.03
    assert np.percentile(wrong, 95) > 0.05
