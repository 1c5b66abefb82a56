"""The engine process against streams that misbehave: clocks that restart or jump, drivers that
restart, glitched sequence numbers, and floods of performer ids.

Each stream is fed to a real :class:`EngineProcess` (its sockets bound on ipc://) through
``handle()``, and its feedback is read back from the engine's output socket.  Where the engine
must start a new stream segment, the live rows equal the offline comparison of each segment on
its own: feedback resumes at once, and nothing is made up for a gap.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from coach_live import wire
from coach_live.engine.expert import Expert
from coach_live.engine.offline import compare_motion
from coach_live.model import Feedback, Frame, Motion
from coach_live.runtime.bus import Subscriber
from coach_live.runtime.engine_proc import EngineProcess
from coach_live.runtime.limits import EngineLimits
from coach_live.runtime.stats import SequenceTracker
from _runtime_util import cmu_expert, cmu_learner, ipc, join

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Expert cmu1 (a file) and learner 1: real CMU 02_05 data bundled with the package."""
    d = tmp_path_factory.mktemp("streams")
    return {"expert": cmu_expert(1, d / "cmu1.npz"), "learner": cmu_learner(1)}


@pytest.fixture
def engine(lab, tmp_path):
    """An engine serving nothing by itself (the test calls ``handle``) and a viewer on its output."""
    proc = EngineProcess(str(lab["expert"]), frames=ipc(tmp_path, "frames"), feedback=ipc(tmp_path, "out"),
                         control=ipc(tmp_path, "control"))
    viewer = Subscriber(proc.pub.endpoint, ("feedback/",), hwm=1_000_000)
    join(proc.pub, viewer, "feedback/")
    yield proc, viewer
    viewer.close()
    proc.close()


def _part(motion: Motion, start: int, stop: int) -> Motion:
    return Motion(motion.times[start:stop], motion.positions[start:stop], motion.valid[start:stop],
                  motion.joints, motion.rate_hz, {**motion.meta, "performer_id": "p1"})


def _offline(expert: Expert, *segments: Motion) -> list[Feedback]:
    """The offline comparison of each segment on its own, one after the other."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return [fb for seg in segments for fb in compare_motion(expert, seg)]


def _frames(motion: Motion, seq0: int = 0, t_offset: float = 0.0) -> list[Frame]:
    frames = list(motion.frames("p1", seq_start=seq0))
    for f in frames:
        f.time_s += t_offset
    return frames


def _run(proc: EngineProcess, viewer: Subscriber, messages: list[bytes]) -> list[Feedback]:
    """Hand ``messages`` to the engine, then an end of stream; the feedback it published."""
    for data in messages:
        proc.handle(data)
    proc.handle(wire.encode_end("p1"))
    segments = proc.performers["p1"].streams        # each closed comparator sent one end
    out, ends = [], 0
    while ends < segments:
        msg = viewer.recv(30.0)
        assert msg is not None, f"{segments - ends} of the engine's feedback segments did not end"
        if msg.kind == "feedback":
            out.append(msg.body)
        ends += msg.kind == "end"
    return out


def _same(live: list[Feedback], offline: list[Feedback]) -> None:
    assert len(live) == len(offline) > 100
    for a, b in zip(live, offline):
        assert (a.frame, a.expert_frame, a.rep_id) == (b.frame, b.expert_frame, b.rep_id)
        assert a.time_s == pytest.approx(b.time_s, abs=1e-9)
        np.testing.assert_allclose(a.diff, b.diff, atol=1e-9, equal_nan=True)


def test_a_looping_clock_starts_a_new_segment_and_feedback_resumes(lab, engine):
    proc, viewer = engine
    m = lab["learner"]
    n = len(m.times)
    first, again = _frames(m), _frames(m, seq0=n)      # the simulator loops: time restarts, seq goes on
    live = _run(proc, viewer, [wire.encode_frame(f) for f in first + again])
    _same(live, _offline(Expert.load(lab["expert"]), m, m))
    st = proc.stats()
    assert st["clock_resets"] == 1 and st["performers"]["p1"]["clock_resets"] == 1
    assert st["time_jumps"] == 0 and st["late"] == st["lost"] == 0


def test_a_forward_time_jump_starts_a_new_segment_without_a_burst(lab, engine):
    proc, viewer = engine
    m = lab["learner"]
    h = len(m.times) // 2
    frames = _frames(_part(m, 0, h)) + _frames(_part(m, h, len(m.times)), seq0=h,
                                                 t_offset=float(m.times[h] - m.times[0]) + 600.0)
    live = _run(proc, viewer, [wire.encode_frame(f) for f in frames])
    expert = Expert.load(lab["expert"])
    _same(live, _offline(expert, _part(m, 0, h), _part(m, h, len(m.times))))
    assert proc.stats()["time_jumps"] == 1
    assert EngineLimits().max_time_gap_s == 2.0                 # the documented default


def test_a_restarted_driver_numbering_from_zero_is_served_at_once(lab, engine):
    proc, viewer = engine
    m = lab["learner"]
    h = 2 * len(m.times) // 3                                   # the old driver got further than the new one will
    old = _frames(_part(m, 0, h))
    new = _frames(_part(m, h, len(m.times)), t_offset=float(m.times[h] - m.times[0]))  # the device clock goes on
    messages = [wire.encode_hello("p1", m.joints, extra={"session": "driver-a"})]
    messages += [wire.encode_frame(f) for f in old]             # ... and the driver dies without an end
    messages.append(wire.encode_hello("p1", m.joints, extra={"session": "driver-b"}))
    messages += [wire.encode_frame(f) for f in new]
    live = _run(proc, viewer, messages)
    _same(live, _offline(Expert.load(lab["expert"]), _part(m, 0, h), _part(m, h, len(m.times))))
    st = proc.stats()
    assert st["driver_restarts"] == 1 and st["late"] == 0


def test_glitched_sequence_numbers_are_counted_and_shadow_nothing(lab, engine):
    proc, viewer = engine
    m = lab["learner"]
    frames = _frames(m)
    glitched = {40: 2**62, 90: 2**62 + 7}                       # one bad number each, the data are fine
    messages = []
    for k, f in enumerate(frames):
        f.seq = glitched.get(k, k)
        messages.append(wire.encode_frame(f))
    live = _run(proc, viewer, messages)
    kept = [k for k in range(len(frames)) if k not in glitched]  # an implausible frame is dropped
    keep = Motion(m.times[kept], m.positions[kept], m.valid[kept], m.joints, m.rate_hz,
                  {**m.meta, "performer_id": "p1"})
    _same(live, _offline(Expert.load(lab["expert"]), keep))
    st = proc.stats()
    assert st["seq_jumps"] == 2 and st["late"] == 0
    assert st["lost"] == 2                                       # the two numbers skipped, not 2**62


def test_sequence_tracker_follows_a_renumbered_sender_and_ignores_a_glitch():
    t = SequenceTracker()
    assert all(t.observe(k) for k in range(5000))
    assert not t.observe(2**62) and t.observe(5000)             # a glitch: dropped, then carry on
    assert not t.observe(0) and t.observe(1) and t.observe(2)  # a restart without a hello: 0 confirms by 1
    assert not t.observe(1)                                     # and reordering is judged afresh
    assert (t.jumps, t.late, t.lost) == (2, 1, 0)


def test_a_flood_of_performer_ids_is_refused_beyond_the_limit(lab, engine):
    proc, _viewer = engine
    m = lab["learner"]
    limit = EngineLimits().max_performers
    assert limit == 64                                          # the documented default
    frame = _frames(m)[0]
    for k in range(1000):
        frame.performer_id = f"id-{k}"
        proc.handle(wire.encode_frame(frame))
        proc.handle(wire.encode_hello(f"id-{k}", m.joints))
    st = proc.stats()
    assert len(proc.performers) == len(st["performers"]) == limit
    assert st["refused"] == 2 * (1000 - limit) and "max_performers = 64" in st["last_error"]
    assert len(wire.encode_status("engine", st)) < 64 * 1024
    reply = proc.control({"cmd": "set_sensitivity", "value": 0.1, "performer": "id-999"})
    assert reply["ok"] is False and "refused" in reply["error"]


def test_the_session_configs_performers_keep_their_place_in_a_flood(lab, engine):
    """A flood of unknown ids fills the places the session config leaves; the performers the
    config maps are still admitted afterwards (before: refused once 64 other ids had arrived)."""
    proc, _viewer = engine
    m = lab["learner"]
    proc.mapping = {"coach": proc.default_expert}
    frame = _frames(m)[0]
    for k in range(200):
        frame.performer_id = f"id-{k}"
        proc.handle(wire.encode_frame(frame))
    assert len(proc.performers) == EngineLimits().max_performers - 1     # one place kept for 'coach'
    frame.performer_id = "coach"
    proc.handle(wire.encode_frame(frame))
    assert "coach" in proc.performers and proc.stats()["refused"] == 200 - (EngineLimits().max_performers - 1)
