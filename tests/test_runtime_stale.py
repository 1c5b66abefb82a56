"""The engine drops feedback that would already be stale and keeps the warm-up out of latency.

A new comparator holds the normaliser's calibration window (0.5 s) and then releases it in one
burst, so at start-up the first half second of feedback used to arrive half a second late.
Here a real-time replay (speed 1, fresh capture stamps) of a 2.5 s window of the bundled CMU
02_05 trial (against one 1.5 s cycle of the same trial as the expert) goes through a real
engine process over ZeroMQ: the outputs older than the stale limit when published are counted,
not sent; every output is either received or counted; the warm-up is reported per performer and
the steady-state latency percentiles never include an output the limit would have dropped.
"""

from __future__ import annotations

import warnings

import pytest

from coach_live.engine.expert import Expert
from coach_live.engine.offline import compare_motion
from coach_live.io import save_motion
from coach_live.runtime.bus import Subscriber
from _runtime_util import cmu_expert, cmu_learner, control, finish, ipc, start, stop, wait_for

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")


def _alive(endpoint: str) -> bool:
    try:
        return control(endpoint, {"cmd": "stats"}, timeout_s=0.5)["ok"]
    except TimeoutError:
        return False


def test_the_calibration_burst_is_dropped_as_stale_and_kept_out_of_latency(tmp_path):
    cmu_expert(1, tmp_path / "dj1.npz")
    learner = cmu_learner(1)
    save_motion(learner, tmp_path / "learner.session")
    learner.meta["performer_id"] = "p1"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        offline = compare_motion(Expert.load(tmp_path / "dj1.npz"), learner)
    eps = {k: ipc(tmp_path, k) for k in ("frames", "feedback", "control")}
    engine = start("engine", "--expert", str(tmp_path / "dj1.npz"), "--frames", eps["frames"],
                   "--feedback", eps["feedback"], "--control", eps["control"])
    viewer = Subscriber(eps["feedback"], ("feedback/", "status/"))
    replay = None
    try:
        wait_for(lambda: engine.poll() is not None or _alive(eps["control"]), 60)
        assert engine.poll() is None, engine.communicate()
        # a status message proves the engine has this subscriber's subscriptions (sent together)
        assert wait_for(lambda: (m := viewer.recv(1)) is not None and m.kind == "status", 20)
        replay = start("replay", str(tmp_path / "learner.session"), "--speed", "1", "--frames", eps["frames"])
        received = []
        while True:
            m = viewer.recv(30)
            assert m is not None, "no end of the feedback stream within 30 s"
            if m.kind == "end":
                break
            if m.kind == "feedback":
                received.append(m.body)
        finish(replay)
        st = control(eps["control"], {"cmd": "stats"})["stats"]
    finally:
        viewer.close()
        stop(engine)
        if replay is not None and replay.poll() is None:
            stop(replay)
    limit_ms = st["stale_after_ms"]
    assert limit_ms == 250
    perf = st["performers"]["p1"]
    # the burst: calibration_s = 0.5 s of frames released at once, at speed 1 at least 0.5 s old
    assert perf["warmup_ms"] > 0.5 * 1000 - 20 > limit_ms
    assert st["stale"] == perf["stale"] > 0
    assert len(received) == st["feedback"] and len(received) + st["stale"] == len(offline)
    assert {fb.frame for fb in received} <= {fb.frame for fb in offline}
    assert min(fb.frame for fb in received) > 0  # the oldest outputs are the ones dropped
    # each output is judged at its own turn, so none counted is older than the limit (plus the
    # sender's clock offset, a transport delay on one host, and its own encode and send)
    assert st["latency_p99_ms"] is not None and st["latency_p99_ms"] <= limit_ms
