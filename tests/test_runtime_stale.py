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

import time
import warnings
from dataclasses import replace

import pytest

from coach_live.engine.expert import Expert
from coach_live.engine.offline import compare_motion
from coach_live.io import save_motion
from coach_live.runtime.bus import Subscriber
from _runtime_util import cmu_expert, cmu_learner, control, finish, ipc, offline_feedback, start, stop, wait_for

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


class _SlowSends:
    """The engine's publisher with every send taking ``delay_s`` of real time (a congested socket
    or an engine preempted mid-release); it keeps the longest send it saw."""

    def __init__(self, pub, delay_s: float) -> None:
        self.pub, self.delay_ns, self.longest_ns = pub, int(delay_s * 1e9), 0

    def send_raw(self, data: bytes) -> None:
        t0 = time.monotonic_ns()
        self.pub.send_raw(data)
        while time.monotonic_ns() - t0 < self.delay_ns:
            pass  # busy: the send itself is slow (nothing here waits for another thread)
        self.longest_ns = max(self.longest_ns, time.monotonic_ns() - t0)

    def __getattr__(self, name: str):
        return getattr(self.pub, name)


def test_each_output_of_a_release_is_judged_stale_at_its_own_turn(tmp_path):
    """One release of ten outputs captured 20 ms ago, each send taking 100 ms, a 500 ms limit:
    the first few go out, and once the release has taken the rest past the limit they are
    dropped and counted.  Judging the whole release at its start (the old ``_publish``) sent all
    ten and counted latencies up to 1.1 s.  The first output has 480 ms to be judged in time
    (it had 150 ms before), so a test process stalled by a loaded machine still sends it."""
    from coach_live.runtime.engine_proc import EngineProcess

    cmu_expert(1, tmp_path / "dj1.npz")
    outputs = offline_feedback(tmp_path / "dj1.npz", cmu_learner(1))[100:110]
    assert len(outputs) == 10
    engine = EngineProcess(str(tmp_path / "dj1.npz"), frames=ipc(tmp_path, "f"), feedback=ipc(tmp_path, "b"),
                           control=ipc(tmp_path, "c"), stale_after_s=0.5)
    try:
        slow = engine.pub = _SlowSends(engine.pub, 0.1)
        perf = engine._performer("p1")
        perf.warm, perf.clock_offset_ns = True, 0  # a steady-state release, on this host's clock
        captured = time.monotonic_ns() - 20_000_000
        engine._publish(perf, [replace(fb, capture_ns=captured, events=[]) for fb in outputs])
        slowest = slow.longest_ns / 1e6
    finally:
        engine.close()
    assert perf.feedback + perf.stale == 10
    assert 1 <= perf.feedback < 10 and perf.stale >= 1, (perf.feedback, perf.stale)
    # an output counted was at most the limit old when judged; its count is taken after its own
    # send (100 ms, or longer on a loaded machine), plus its encode: 100 ms spare for that
    (oldest_ms,) = engine.latency.percentiles_ms((100,))
    assert oldest_ms <= 500 + slowest + 100, (oldest_ms, slowest)
