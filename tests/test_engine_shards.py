"""Performers sharded across engine processes (``[[engines]]`` in the session config, issue 13).

The config: which engine serves which performer, each engine's control endpoint, the broker
they need, one-line errors for what cannot work.  Live: a broker and two ``coach-live engine
--engine NAME`` processes over TCP with CurveZMQ keys (the broker's and the engines' ZeroMQ I/O
threads on ``SCHED_BATCH``), four performers streaming real CMU
learner windows through the broker: each engine receives exactly its performers' frames (``a1``
never sees ``a10``'s, whose topic it prefixes), and each performer's feedback equals the offline
comparison bit for bit.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from coach_live.errors import ConfigError
from coach_live.errors import CoachLiveError
from coach_live.runtime.bus import Publisher, Subscriber
from coach_live.runtime.control import ControlClient
from coach_live.runtime.security import generate_keys, load_keys
from coach_live.runtime.session_config import load_session_config
from coach_live.runtime.supervisor import free_ports
from _runtime_util import cmu_expert, cmu_learner, collect_feedback, offline_feedback, same_rows, start, stop, wait_for

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")

TWO = """
[broker]
enabled = true
[[drivers]]
kind = "natnet"
performer = "p1"
[[drivers]]
kind = "natnet"
performer = "p3"
[[engines]]
name = "a"
performers = ["p1", "p2"]
control = "tcp://127.0.0.1:7101"
[[engines]]
name = "b"
performers = ["p3"]
control = "tcp://127.0.0.1:7102"
remote = true
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


def test_engines_name_their_performers_and_control_endpoints(tmp_path):
    cfg = load_session_config(_write(tmp_path, TWO))
    assert [(e.name, e.process, e.performers, e.control, e.remote) for e in cfg.engines] == [
        ("a", "engine-a", ["p1", "p2"], "tcp://127.0.0.1:7101", False),
        ("b", "engine-b", ["p3"], "tcp://127.0.0.1:7102", True)]
    assert cfg.sharded
    assert [cfg.engine_for(p).name for p in ("p1", "p2", "p3")] == ["a", "a", "b"]
    assert cfg.engine_for("p4") is None
    assert cfg.engine_named("b").performers == ["p3"]
    with pytest.raises(ConfigError, match=r"shards the performers across engines a, b; .*--engine NAME"):
        cfg.engine_named(None)
    with pytest.raises(ConfigError, match=r"--engine 'c': .* has no such engine; it has a, b"):
        cfg.engine_named("c")
    plain = load_session_config(_write(tmp_path, '[engine]\nexpert = "x.npz"\n'))
    assert not plain.sharded and plain.engine_named(None).process == "engine"
    assert plain.engine_for("anyone").name == "engine"


def test_the_session_starts_its_own_engines_each_with_its_control_and_name(tmp_path):
    from coach_live.cli.session import plan

    cfg = load_session_config(_write(tmp_path, TWO))
    stages = plan(cfg, None, window=False)
    engines = [spec for stage in stages for spec in stage if spec.role == "engine"]
    assert [spec.name for spec in engines] == ["engine-a"]          # b is remote: started on its host
    argv = engines[0].argv(1)[3:]
    assert argv[argv.index("--control") + 1] == "tcp://127.0.0.1:7101"
    assert argv[argv.index("--engine") + 1] == "a"
    assert "--connect-frames" in argv and "--connect-feedback" in argv


@pytest.mark.parametrize("change, message", [
    (lambda t: t.replace('performers = ["p3"]', 'performers = ["p3", "p1"]'),
     r"performer 'p1' is served by both engine 'a' and 'b'"),
    (lambda t: t.replace('control = "tcp://127.0.0.1:7102"\n', ""), r"engine 'b' .* has no 'control'"),
    (lambda t: t.replace("7102", "7101"), r"control endpoint tcp://127.0.0.1:7101 is given to more than one"),
    (lambda t: t.replace("[broker]\nenabled = true\n", ""), r"several \[\[engines\]\] but no broker"),
    (lambda t: t.replace('performers = ["p3"]', 'performers = ["p4"]'), r"performer p3 is served by no engine"),
    (lambda t: t.replace('name = "b"', 'name = "B 2"'), r"name 'B 2' in \[\[engines\]\] entry 2 .* is invalid"),
    (lambda t: t.replace('name = "b"', 'name = "a"'), r"engine name 'a' is used twice"),
    (lambda t: t.replace('performers = ["p3"]', "performers = []"), r"'performers' in \[\[engines\]\] entry 2"),
    (lambda t: t.replace("remote = true", "remote = 1"), r"'remote' in \[\[engines\]\] entry 2 .* true or false"),
    (lambda t: t.replace("remote = true", "host = 'x'"), r"'host'"),
])
def test_engine_list_mistakes_are_one_line_errors(tmp_path, change, message):
    with pytest.raises(ConfigError, match=message) as err:
        load_session_config(_write(tmp_path, change(TWO)))
    assert "\n" not in str(err.value)


def test_a_control_request_goes_to_the_engine_serving_the_performer(tmp_path):
    from coach_live.cli.control import _control_endpoint

    cfg = load_session_config(_write(tmp_path, TWO))
    assert _control_endpoint(cfg, "p2") == "tcp://127.0.0.1:7101"
    assert _control_endpoint(cfg, "p3") == "tcp://127.0.0.1:7102"
    with pytest.raises(CoachLiveError, match="name the performer: --performer ID"):
        _control_endpoint(cfg, None)
    with pytest.raises(CoachLiveError, match="no engine of .* serves performer 'p9'"):
        _control_endpoint(cfg, "p9")


@pytest.mark.timeout(240)
def test_two_engines_behind_a_broker_over_curve_each_serve_their_own_performers(tmp_path):
    generate_keys(tmp_path / "keys")
    experts = {k: cmu_expert(k, tmp_path / f"cmu{k}.npz") for k in (1, 2, 3)}
    learners = {"a1": 1, "a2": 2, "a3": 3, "a10": 1}          # performer → learner (and expert) k
    front, back, ctl_a, ctl_b = (f"tcp://127.0.0.1:{p}" for p in free_ports(4))
    cfg = _write(tmp_path, f"""
[security]
keys_dir = "keys"
[engine]
stale_after_s = 0
[broker]
enabled = true
[endpoints]
broker_frontend = "{front}"
broker_backend = "{back}"
{"".join(f'[performers.{pid}]{chr(10)}expert = "{experts[k]}"{chr(10)}' for pid, k in learners.items())}
[[engines]]
name = "a"
performers = ["a1", "a2"]
control = "{ctl_a}"
[[engines]]
name = "b"
performers = ["a3", "a10"]
control = "{ctl_b}"
""")
    keys = load_keys(tmp_path / "keys", "client")
    broker = start("broker", "--frontend", front, "--backend", back, "--config", str(cfg))
    # as an engine host runs it (docs/session.md): the config alone says where the broker is
    engines = {name: start("engine", "--config", str(cfg), "--engine", name) for name in ("a", "b")}
    viewer = Subscriber(back, ("feedback/", "status/"), keys=keys, hwm=100_000)
    driver = Publisher(front, keys=keys, hwm=100_000)
    try:
        for name, proc in engines.items():   # each engine has opened its sockets (and warmed its experts)
            wait_for(lambda: proc.poll() is not None or _answers(ctl_a if name == "a" else ctl_b, keys), 90, 0.2)
            assert proc.poll() is None, stop(proc)
        for pid in learners:                 # the engines' subscriptions reached the driver through the broker
            wait_for(lambda: driver.wait_subscribed(f"frame/{pid}\x00", 0.05), 30)
        # the broker's and the engines' I/O threads defer to busy threads (checked where this process,
        # whose policy they would inherit, is not batch itself: under `chrt -b` the check proves nothing)
        if hasattr(os, "SCHED_BATCH") and os.sched_getscheduler(0) != os.SCHED_BATCH:
            for proc in (broker, *engines.values()):
                assert _io_thread_policies(proc.pid) == {os.SCHED_BATCH}
        seen: set[str] = set()
        wait_for(lambda: _statuses(viewer, seen) >= {"engine-a", "engine-b"}, 30)   # the viewer's reached both
        streams = {pid: list(cmu_learner(k).frames(pid)) for pid, k in learners.items()}
        for i in range(max(map(len, streams.values()))):   # interleaved, as four drivers would send them
            for frames in streams.values():
                if i < len(frames):
                    driver.send_frame(frames[i])
            time.sleep(0.0005)   # paced (not a wait): 1200 frames at once would pass the high-water mark
        for pid in learners:
            driver.send_end(pid)
        live = collect_feedback(viewer, set(learners))
        for pid, k in learners.items():
            assert {fb.performer_id for fb in live[pid]} == {pid}
            same_rows(live[pid], offline_feedback(experts[k], cmu_learner(k), pid), tmp_path)
        stats = {name: _ask(ep, keys, {"cmd": "stats"})["stats"] for name, ep in (("a", ctl_a), ("b", ctl_b))}
        assert {n: sorted(s["performers"]) for n, s in stats.items()} == {"a": ["a1", "a2"], "b": ["a10", "a3"]}
        assert {n: s["process"] for n, s in stats.items()} == {"a": "engine-a", "b": "engine-b"}
        # the subscription filter did the routing: a frame of another engine's performer never arrived
        assert [s["refused"] for s in stats.values()] == [0, 0]
        assert stats["a"]["frames"] == len(streams["a1"]) + len(streams["a2"])
        assert stats["b"]["frames"] == len(streams["a3"]) + len(streams["a10"])
        reply = _ask(ctl_a, keys, {"cmd": "set_sensitivity", "value": 0.05, "performer": "a3"})
        assert not reply["ok"] and "not served by engine-a (it serves a1, a2" in reply["error"]
    finally:
        driver.close()
        viewer.close()
        for proc in (*engines.values(), broker):
            stop(proc)


def _io_thread_policies(pid: int) -> set[int]:
    """The scheduling policies of process ``pid``'s ZeroMQ I/O threads (named ``ZMQbg/IO/n``)."""
    policies = set()
    for tid in os.listdir(f"/proc/{pid}/task"):
        if Path(f"/proc/{pid}/task/{tid}/comm").read_text().startswith("ZMQbg/IO"):
            policies.add(os.sched_getscheduler(int(tid)))
    return policies


def _ask(endpoint: str, keys, request: dict, timeout_s: float = 20.0) -> dict:
    """One control request over CurveZMQ."""
    with ControlClient(endpoint, keys=keys) as client:
        return client.request(request, timeout_s)


def _answers(endpoint: str, keys) -> bool:
    try:
        return _ask(endpoint, keys, {"cmd": "stats"}, 0.5)["ok"]
    except CoachLiveError:
        return False


def _statuses(sub: Subscriber, seen: set[str]) -> set[str]:
    """The engine processes whose status ``sub`` has received so far (``seen`` grows)."""
    while (m := sub.recv(0.1)) is not None:
        if m.kind == "status":
            seen.add(m.name)
    return seen


def test_the_status_table_has_a_row_per_engine_and_every_engines_athletes(tmp_path):
    """Real status messages on a real socket from two engines, one of them on another host
    (not a child of this session): each has its own row, the athletes of both are listed."""
    import sys

    from coach_live.cli.session import StatusBoard
    from coach_live.runtime.supervisor import ProcessSpec, Supervisor, fixed, free_port

    endpoint = f"tcp://127.0.0.1:{free_port()}"
    pub = Publisher(endpoint, bind=True)
    sup = Supervisor(tmp_path / "logs", report=lambda _l: None)
    board = StatusBoard(endpoint, None, sup, ["p1", "p3"], tty=False, out=lambda _l: None)
    try:
        waiter = [sys.executable, "-c", "print('up', flush=True); import time; time.sleep(60)"]
        sup.start_all([[ProcessSpec("engine-a", fixed(waiter), role="engine")]])
        assert pub.wait_subscribed("status/", 10)
        pub.send_status("engine-a", {"fps": 240.0, "dropped": 1, "latency_p50_ms": 1.0, "latency_p99_ms": 2.0,
                                     "performers": {"p1": {"expert": "serve"}}})
        pub.send_status("engine-b", {"fps": 480.0, "dropped": 0, "latency_p50_ms": 1.5, "latency_p99_ms": 3.0,
                                     "performers": {"p3": {"expert": "smash"}}})
        wait_for(lambda: board.pump(0.1) or len(board.engines) == 2, 10)
        table = board.table()
    finally:
        board.close()
        pub.close(0)
        sup.stop()
    assert [row.split() for row in table] == [
        ["process", "state", "restarts", "rate/s", "dropped", "latency", "ms"],
        ["engine-a", "ready", "0", "240.0", "1", "1.0/2.0"],
        ["engine-b", "remote", "-", "480.0", "0", "1.5/3.0"],
        [],
        ["performer", "expert", "repetition", "last", "score"],
        ["p1", "serve", "-", "-"],
        ["p3", "smash", "-", "-"]]


def test_with_a_broker_every_command_meets_the_engines_there(tmp_path):
    """A viewer, recorder, tap or driver started on its own with a broker config (a screen or
    capture PC of a multi-host lab) subscribes at the broker's back end and publishes at its
    front end; the viewer's toggles go to the engine of the performer it shows."""
    import argparse

    from drivers.publish import open_frames_publisher

    front, back, frames, feedback = (f"tcp://127.0.0.1:{p}" for p in free_ports(4))
    text = TWO + f'[endpoints]\nbroker_frontend = "{front}"\nbroker_backend = "{back}"\n' \
                 f'frames = "{frames}"\nfeedback = "{feedback}"\n'
    cfg = load_session_config(_write(tmp_path, text))
    assert (cfg.publish_at, cfg.subscribe_at) == (front, back)
    assert [cfg.control_for(p) for p in ("p3", "p1", None, "p9")] == [
        "tcp://127.0.0.1:7102", "tcp://127.0.0.1:7101", "tcp://127.0.0.1:7101", "tcp://127.0.0.1:7101"]
    alone = load_session_config(_write(tmp_path, f'[endpoints]\nframes = "{frames}"\nfeedback = "{feedback}"\n'))
    assert (alone.publish_at, alone.subscribe_at) == (frames, feedback)       # no broker: the engine's own
    path = _write(tmp_path, text)
    for bind, expected_frames in ((False, front), (True, frames)):
        pub = open_frames_publisher(argparse.Namespace(config=str(path), frames=None, bind=bind, commands=None,
                                                       no_commands=False))
        try:
            assert pub.endpoint == expected_frames
            assert pub.commands.endpoint == back
        finally:
            pub.close(0)


def test_a_recorded_team_session_reports_every_engines_counters_and_experts(tmp_path):
    """The session report of a recording with two engines' status: the counters of each one's
    last status summed, every performer's expert known (before: the last engine's only)."""
    from coach_live import wire
    from coach_live.io.session import SessionWriter
    from coach_live.report.session_data import read_session

    path = tmp_path / "team.session"
    statuses = [("engine-a", {"dropped": 1, "lost": 0, "performers": {"p1": {"expert": "serve"}}}),
                ("engine-b", {"dropped": 2, "lost": 4, "performers": {"p3": {"expert": "smash"}}}),
                ("engine-a", {"dropped": 5, "lost": 1, "performers": {"p1": {"expert": "serve"}}})]   # a's latest
    with SessionWriter(path) as w:
        for k, (process, body) in enumerate(statuses):
            w.write(1_000 + k, wire.encode_status(process, body, seq=k))
    data = read_session(path)
    assert (data.engine_status["dropped"], data.engine_status["lost"]) == (5 + 2, 1 + 4)
    assert {pid: p.experts for pid, p in data.performers.items()} == {"p1": ["serve"], "p3": ["smash"]}


def test_the_live_viewer_shows_the_status_of_the_engine_serving_its_performer(tmp_path):
    """Two engines' statuses on one socket (a broker's back end): the viewer of p3 keeps engine
    b's, whichever arrives last."""
    from coach_live.runtime.supervisor import free_port
    from coach_live.viewer.sources import LiveSource

    endpoint = f"tcp://127.0.0.1:{free_port()}"
    pub = Publisher(endpoint, bind=True)
    source = LiveSource(endpoint, "p3")
    try:
        def poll_until(seen: set) -> bool:
            source.poll()
            return source.engine_status.get("mark") in seen
        assert pub.wait_subscribed("status/", 10)
        pub.send_status("engine-b", {"mark": "b1", "performers": {"p3": {"expert": "smash"}}})
        wait_for(lambda: poll_until({"b1"}), 10)
        pub.send_status("engine-a", {"mark": "a1", "performers": {"p1": {"expert": "serve"}}})
        pub.send_status("engine-b", {"mark": "b2", "performers": {"p3": {"expert": "smash"}}})
        wait_for(lambda: poll_until({"b2", "a1"}), 10)
        assert source.engine_status["mark"] == "b2" and source.expert_spec() == "smash"
    finally:
        source.close()
        pub.close(0)
